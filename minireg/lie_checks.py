"""Validation of rotations and rigid transforms at a library boundary.

:func:`is_rotation` says which matrices are rotations; :func:`check_so3` and :func:`check_se3`
raise a ``ValueError`` naming the argument. Meant for inputs from users and files, not for the hot
paths of :mod:`minireg.lie`, which do not validate.
"""

import torch

from .lie import check_trailing


def check_se3(H, name="H", atol=1e-4):
    """Validate transforms at a library boundary; raises ``ValueError`` naming ``name``.

    Checks the shape ``(..., 4, 4)``, finiteness, ``R^T R = I`` and ``det R = 1`` within ``atol`` and
    the bottom row ``[0, 0, 0, 1]``. Meant for inputs from users and files, not inner loops.
    """
    check_trailing(H, name, (4, 4), "check_se3")
    bad = ~torch.isfinite(H).reshape(*H.shape[:-2], 16).all(-1)
    if bad.any():
        idx = bad.nonzero()[0].tolist()
        raise ValueError(f"'{name}' has non-finite entries (first at batch index {idx})")
    check_so3(H[..., :3, :3], name=f"{name}[..., :3, :3]", atol=atol)
    bottom = H.new_tensor([0, 0, 0, 1])
    if not torch.allclose(H[..., 3, :], bottom.expand_as(H[..., 3, :]), atol=atol):
        raise ValueError(f"'{name}' has a bottom row other than [0, 0, 0, 1]")
    return H


def _rotation_defects(R):
    """``max |R^T R - I|`` and ``det R``, ``(...)`` each; in float32 at least (no half det)."""
    R = R.to(torch.promote_types(R.dtype, torch.float32))
    eye = torch.eye(3, dtype=R.dtype, device=R.device)
    return (R.transpose(-1, -2) @ R - eye).abs().amax(dim=(-1, -2)), torch.linalg.det(R)


def is_rotation(R, atol=1e-4):
    """Which of ``R`` are rotations: finite, ``|R^T R - I| <= atol`` entry-wise and ``det R > 0``.

    Args:
        R: ``(..., 3, 3)`` matrices.
        atol: orthonormality tolerance (the default passes float32 rotations rounded from float64).
    Returns:
        ``(...)`` bool tensor; False for non-finite matrices, scalings (``2 I``) and reflections.
    """
    check_trailing(R, "R", (3, 3), "is_rotation")
    err, det = _rotation_defects(R)
    return (err <= atol) & (det > 0)  # NaN compares False


def check_so3(R, name="R", atol=1e-4):
    """Validate rotation matrices: shape ``(..., 3, 3)``, finite, orthonormal, ``det = +1``."""
    check_trailing(R, name, (3, 3), "check_so3")
    if not torch.isfinite(R).all():
        raise ValueError(f"'{name}' has non-finite entries")
    err, det = _rotation_defects(R)
    bad = (err > atol) | ((det - 1).abs() > atol)
    if bad.any():
        i = bad.reshape(-1).nonzero()[0].item()
        raise ValueError(
            f"'{name}' is not a rotation at flat batch index {i}: |R^T R - I| = "
            f"{err.reshape(-1)[i].item():.2e}, det = {det.reshape(-1)[i].item():.6f}")
    return R
