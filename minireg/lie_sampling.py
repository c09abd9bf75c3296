"""Random rotations and rigid transforms: Haar-uniform rotations, Gaussian translations.

Drawn in float64 from a ``torch.Generator`` (seeded draws repeat exactly) and cast to ``dtype``;
the maps they are built with are in :mod:`minireg.lie`.
"""

import torch

from .lie import quat_to_rotmat, se3_from_rt


def random_so3(n, generator=None, dtype=torch.float32, device=None):
    """``n`` Haar-uniform rotations, ``(n, 3, 3)``: normalised 4-D Gaussians as quaternions."""
    q = torch.randn(n, 4, generator=generator, dtype=torch.float64, device=device)
    return quat_to_rotmat(q).to(dtype)


def random_se3(n, trans_scale=1.0, generator=None, dtype=torch.float32, device=None):
    """``n`` transforms with uniform rotations and Gaussian translations of std ``trans_scale``."""
    R = random_so3(n, generator, torch.float64, device)
    t = trans_scale * torch.randn(n, 3, generator=generator, dtype=torch.float64, device=device)
    return se3_from_rt(R, t).to(dtype)
