"""A ``torch.utils.data.Dataset`` over registration pairs, with optional training augmentation.

Augmentation (only when ``augment`` is set) never breaks the pose labels:

* re-sampling: a random subset of ``n_source`` of the stored source points and ``n_model`` of the
  model points (build the pairs with more points, e.g. ``n_source=1024``, to get fresh draws each
  epoch). A subset of the same points needs no change of ``H0``.
* jitter: Gaussian noise of std ``jitter_std`` metres (clipped at ``3 * jitter_std``) on the source
  points: extra sensor noise, which leaves ``H0`` unchanged.
* re-centring (``recentre=True``): the re-sampled source is shifted to zero mean by ``delta``; then
  ``source_centroid += delta`` and ``H0 <- H0 @ T(delta)``, so ``H0 . source`` and ``cam_T_m2c``
  are exactly what they were.

Without augmentation the first ``n_source`` / ``n_model`` points are taken (the stored points are
already a random draw), so evaluation is deterministic. Randomness comes from a per-item
``torch.Generator`` seeded by ``(seed, epoch, index)``; call :meth:`PairDataset.set_epoch`.
"""

from dataclasses import dataclass

import torch
from torch.utils.data import Dataset

from ..lie import se3_from_rt


@dataclass(frozen=True)
class Augment:
    """Training augmentation settings (see the module docstring). ``jitter_std`` in metres."""

    resample: bool = True
    jitter_std: float = 0.0
    recentre: bool = False


def _translation(delta):
    """The pure translation ``[[I, delta], [0, 1]]``, ``(4, 4)``."""
    return se3_from_rt(torch.eye(3, dtype=delta.dtype), delta)


class PairDataset(Dataset):
    """Samples of :func:`minireg.data.pairs.build_pairs` as a map-style dataset.

    Args:
        pairs: a ``PairSet`` or a list of sample dicts.
        n_source, n_model: points per item (default: all stored points); must not exceed them.
        augment: an :class:`Augment`, or ``None`` for deterministic items.
        seed: base seed of the per-item generators.
    Returns (``__getitem__``):
        a sample dict (``source (n_source, 3)``, ``model (n_model, 3)``, ``H0 (4, 4)``, ... float32);
        the stored samples are never modified.
    """

    def __init__(self, pairs, n_source=None, n_model=None, augment=None, seed=0):
        self.samples = list(getattr(pairs, "samples", pairs))
        if not self.samples:
            raise ValueError("PairDataset: no samples (see the PairSet report for why)")
        have_n, have_m = self.samples[0]["source"].shape[0], self.samples[0]["model"].shape[0]
        self.n_source, self.n_model = n_source or have_n, n_model or have_m
        if self.n_source > have_n or self.n_model > have_m:
            raise ValueError(f"PairDataset: asked for {self.n_source}/{self.n_model} points, "
                             f"samples hold {have_n}/{have_m}")
        self.augment, self.seed, self.epoch = augment, seed, 0

    def set_epoch(self, epoch):
        """Use a different random draw for each epoch."""
        self.epoch = int(epoch)

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, i):
        s = dict(self.samples[i])
        aug = self.augment
        if aug is None or not aug.resample:
            s["source"], s["model"] = s["source"][:self.n_source], s["model"][:self.n_model]
        if aug is None:
            return s
        g = torch.Generator().manual_seed(((self.seed * 100_003 + self.epoch) * 1_000_003 + i) % 2**63)
        if aug.resample:
            s["source"] = s["source"][torch.randperm(len(s["source"]), generator=g)[:self.n_source]]
            s["model"] = s["model"][torch.randperm(len(s["model"]), generator=g)[:self.n_model]]
        if aug.jitter_std > 0:
            noise = torch.randn(s["source"].shape, generator=g) * aug.jitter_std
            s["source"] = s["source"] + noise.clamp(-3 * aug.jitter_std, 3 * aug.jitter_std)
        if aug.recentre:
            delta = s["source"].mean(0)
            s["source"] = s["source"] - delta
            s["source_centroid"] = s["source_centroid"] + delta
            s["H0"] = s["H0"] @ _translation(delta)
        return s
