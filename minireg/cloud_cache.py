"""A small cache of what a method computes from a model cloud alone, kept between calls.

A known object's model is the same cloud for every scan of it, so whatever a registration method
derives from the model alone (a network's encoding, a baseline's normals and FPFH) needs computing
once per object. :class:`CloudCache` finds an entry by the tensor (its storage and shape) and
reuses it only if the cloud still has the values it had (checked against a stored copy, so an
in-place change is seen) and the caller's ``version`` matches (e.g. the network's weights).
"""

from collections import OrderedDict

import torch


class CloudCache:
    """The values computed for the last ``size`` clouds (least recently used dropped first)."""

    def __init__(self, size):
        self.size = size
        self._entries = OrderedDict()  # lookup key -> (copy of the cloud, version, value)

    def __len__(self):
        return len(self._entries)

    def get(self, cloud, compute, version=None):
        """``compute(cloud)``, or the value stored for an equal ``cloud`` at the same ``version``."""
        key = (cloud.data_ptr(), tuple(cloud.shape), cloud.dtype, cloud.device)
        hit = self._entries.get(key)
        if hit is not None and hit[1] == version and torch.equal(hit[0], cloud):
            self._entries.move_to_end(key)
            return hit[2]
        value = compute(cloud)
        if self.size:
            self._entries[key] = (cloud.detach().clone(), version, value)
            while len(self._entries) > self.size:
                self._entries.popitem(last=False)
        return value
