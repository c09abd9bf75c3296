"""Graders for notebook 02 (SO(3), SE(3), Exp and Log).

* 2.1 :func:`check_se3_inverse`: the closed-form inverse of a rigid transform.
* 2.2 :func:`check_rotation_angle`: the geodesic angle between two rotations, robust in float32.
"""

import math

import torch

from .. import lie
from ..lie_sampling import random_se3, random_so3
from . import call_student, check, check_close, grader


@grader("2.1 se3_inverse", forbid=("minireg.lie.se3_inverse", "torch.linalg.inv",
                                   "torch.linalg.inv_ex", "torch.inverse", "torch.Tensor.inverse"))
def check_se3_inverse(student_fn, label):
    """Grade ``student_fn(H (B, 4, 4)) -> H^-1 (B, 4, 4)``."""
    for dtype in (torch.float64, torch.float32):
        H = random_se3(32, trans_scale=0.5, generator=torch.Generator().manual_seed(30),
                       dtype=dtype)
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


def _rotation_pairs():
    """Float32 pairs: random, identical (angle 0), near pi and at pi.

    The identical and at-pi pairs are picked, on this machine, among those whose float32 cosine
    ``(tr(R_a^T R_b) - 1) / 2`` rounds outside ``[-1, 1]``: the case an unguarded arccos gets wrong.
    """
    g = torch.Generator().manual_seed(31)
    pool = random_so3(4000, generator=g, dtype=torch.float64)
    axis = torch.nn.functional.normalize(torch.randn(4000, 3, generator=g, dtype=torch.float64), dim=-1)
    R_pi = pool @ lie.so3_exp(math.pi * axis)
    P32, Pi32 = pool.float(), R_pi.float()
    same = (_cos_angle(P32, P32) > 1).nonzero().squeeze(-1)[:6]
    at_pi = (_cos_angle(P32, Pi32) < -1).nonzero().squeeze(-1)[:6]
    n = 40
    Ra = random_so3(n, generator=g, dtype=torch.float64)
    axis = torch.nn.functional.normalize(torch.randn(n, 3, generator=g, dtype=torch.float64), dim=-1)
    angle = math.pi * torch.rand(n, generator=g, dtype=torch.float64)
    angle[:4] = torch.tensor([0.0, 1e-4, 1e-3, 1e-2], dtype=torch.float64)
    angle[4:12] = math.pi - torch.logspace(-6, -2, 8, dtype=torch.float64)
    Rb = Ra @ lie.so3_exp(angle[:, None] * axis)
    Ra32 = torch.cat([Ra.float(), P32[same], P32[at_pi]])
    Rb32 = torch.cat([Rb.float(), P32[same], Pi32[at_pi]])
    angle = torch.cat([angle, torch.zeros(len(same), dtype=torch.float64),
                       torch.full((len(at_pi),), math.pi, dtype=torch.float64)])
    return Ra32, Rb32, angle.float()


@grader("2.2 rotation_angle", forbid=("minireg.lie.so3_log", "minireg.lie.se3_log",
                                      "minireg.lie.se3_distance",
                                      "minireg.metrics.rotation_error_deg"))
def check_rotation_angle(student_fn, label):
    """Grade ``student_fn(R_a (B, 3, 3), R_b (B, 3, 3)) -> angle (B,)`` radians in ``[0, pi]``."""
    Ra, Rb, angle = _rotation_pairs()
    got = call_student(student_fn, Ra, Rb)
    check_close(f"{label} float32, angles 0 .. pi", got, angle,
                "the angle of the relative rotation R_a^T R_b; in float32 its cosine can land "
                "just outside [-1, 1]", atol=2e-3, rtol=0)
    swapped = call_student(student_fn, Rb, Ra)
    check_close(f"{label} symmetric", swapped, angle, "angle(R_a, R_b) should equal angle(R_b, R_a)",
                atol=2e-3, rtol=0)
