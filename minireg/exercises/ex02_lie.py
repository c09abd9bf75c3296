"""Graders for notebook 02 (SO(3), SE(3), Exp and Log).

* 2.1 :func:`check_se3_inverse`: the closed-form inverse of a rigid transform.
* 2.2 :func:`check_rotation_angle`: the geodesic angle between two rotations, robust in float32.
"""

import math

import torch

from .. import lie
from ..lie_sampling import random_se3, random_so3
from . import call_student, check, check_close, grader

# the inverse by any other route: Exp(-Log H), a general solver or Procrustes on moved points
_INVERSE = ("minireg.lie.se3_inverse", "minireg.lie.se3_exp", "minireg.lie.se3_log",
            "minireg.lie.so3_exp", "minireg.lie.so3_log", "minireg.lie.se3_interpolate",
            "minireg.geometry.weighted_procrustes",
            "torch.linalg.inv", "torch.linalg.inv_ex", "torch.inverse", "torch.Tensor.inverse",
            "torch.linalg.solve", "torch.linalg.solve_ex", "torch.linalg.pinv", "torch.pinverse",
            "torch.Tensor.pinverse", "torch.linalg.lstsq", "torch.linalg.tensorinv",
            "torch.linalg.tensorsolve", "torch.linalg.lu_solve", "torch.lu_solve",
            "torch.cholesky_inverse", "numpy.linalg.inv", "numpy.linalg.pinv",
            "numpy.linalg.solve", "numpy.linalg.lstsq", "numpy.linalg.tensorinv")


@grader("2.1 se3_inverse", forbid=_INVERSE)
def check_se3_inverse(student_fn, label, seed):
    """Grade ``student_fn(H (B, 4, 4)) -> H^-1 (B, 4, 4)``."""
    g = torch.Generator().manual_seed(seed)
    for dtype in (torch.float64, torch.float32):
        H = random_se3(32, trans_scale=0.5, generator=g, dtype=dtype)
        got = call_student(student_fn, H)
        tol = 1e-10 if dtype == torch.float64 else 1e-5
        name = str(dtype).replace("torch.", "")
        check_close(f"{label} {name}", got, lie.se3_inverse(H),
                    "the inverse rotates back with R^T and must undo the translation too",
                    atol=tol, rtol=tol)
        eye = torch.eye(4, dtype=dtype).expand(32, 4, 4)
        check(f"{label} {name} H @ inverse = I", torch.allclose(H @ got.to(dtype), eye, atol=10 * tol),
              "multiplying H by your inverse should give the identity")


def _cos_angle(Ra, Rb):
    return ((Ra.transpose(-1, -2) @ Rb).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2


def _rotation_pairs(g):
    """Float32 pairs: random, identical (angle 0), near pi and at pi.

    The identical and at-pi pairs are picked among those whose float32 cosine
    ``(tr(R_a^T R_b) - 1) / 2`` rounds outside ``[-1, 1]``: the case an unguarded arccos gets wrong.
    """
    same, at_pi_a, at_pi_b = [], [], []
    while len(same) < 6 or len(at_pi_a) < 6:  # a few hundred rotations are usually enough
        pool = random_so3(1000, generator=g, dtype=torch.float64)
        axis = torch.nn.functional.normalize(torch.randn(1000, 3, generator=g, dtype=torch.float64),
                                             dim=-1)
        P32, Pi32 = pool.float(), (pool @ lie.so3_exp(math.pi * axis)).float()
        same += P32[_cos_angle(P32, P32) > 1].unbind()
        outside = _cos_angle(P32, Pi32) < -1
        at_pi_a += P32[outside].unbind()
        at_pi_b += Pi32[outside].unbind()
    n = 40
    Ra = random_so3(n, generator=g, dtype=torch.float64)
    axis = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=torch.float64), dim=-1)
    angle = math.pi * torch.rand(n, generator=g, dtype=torch.float64)
    angle[:4] = torch.tensor([0.0, 1e-4, 1e-3, 1e-2], dtype=torch.float64)
    angle[4:12] = math.pi - torch.logspace(-6, -2, 8, dtype=torch.float64)
    Rb = Ra @ lie.so3_exp(angle[:, None] * axis)
    Ra32 = torch.cat([Ra.float(), torch.stack(same[:6]), torch.stack(at_pi_a[:6])])
    Rb32 = torch.cat([Rb.float(), torch.stack(same[:6]), torch.stack(at_pi_b[:6])])
    return Ra32, Rb32


def _angles(Ra, Rb):
    """The angle of ``R_a^T R_b`` for the float32 matrices given, in float64:
    ``atan2(|M - M^T| / (2 sqrt 2), (tr M - 1) / 2)``, accurate at 0 and at pi alike."""
    M = Ra.double().transpose(-1, -2) @ Rb.double()
    sin = (M - M.transpose(-1, -2)).norm(dim=(-1, -2)) / (2 * math.sqrt(2))
    cos = (M.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.atan2(sin, cos).float()


@grader("2.2 rotation_angle", forbid=("minireg.lie.so3_log", "minireg.lie.se3_log",
                                      "minireg.lie.se3_distance", "minireg.lie.rotmat_to_quat",
                                      "minireg.lie._quat_rows", "minireg.lie._log_rows",
                                      "minireg.metrics.rotation_error_deg",
                                      "minireg.metrics.rotation_error_axis"))
def check_rotation_angle(student_fn, label, seed):
    """Grade ``student_fn(R_a (B, 3, 3), R_b (B, 3, 3)) -> angle (B,)`` radians in ``[0, pi]``."""
    Ra, Rb = _rotation_pairs(torch.Generator().manual_seed(seed))
    got = call_student(student_fn, Ra, Rb)
    swapped = call_student(student_fn, Rb, Ra)
    angle = _angles(Ra, Rb)
    check_close(f"{label} float32, angles 0 .. pi", got, angle,
                "the angle of the relative rotation R_a^T R_b; in float32 its cosine can land "
                "just outside [-1, 1]", atol=2e-3, rtol=0)
    check_close(f"{label} symmetric", swapped, angle, "angle(R_a, R_b) should equal angle(R_b, R_a)",
                atol=2e-3, rtol=0)
