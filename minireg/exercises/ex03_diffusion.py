"""Graders for notebook 03 (the SE(3) diffusion process, Eq. 5-6).

* 3.1 :func:`check_interpolate_between`: the screw path between two poses (Eq. 6 generalised).
* 3.2 :func:`check_interpolated_angle`: the rotation angle left in ``F(sqrt(alpha_bar_t); H_0, I)``.
"""

import math

import torch

from .. import lie
from ..lie_sampling import random_se3
from ..schedules import cosine_schedule, linear_schedule
from . import call_student, check_close, grader


def _pose_pairs(g, B=32):
    """Pairs whose relative rotation stays below 0.9 pi, so the path between them is unique."""
    Ha = random_se3(B, trans_scale=0.3, generator=g, dtype=torch.float64)
    xi = torch.randn(B, 6, generator=g, dtype=torch.float64)
    angle = 0.9 * math.pi * torch.rand(B, 1, generator=g, dtype=torch.float64)
    xi[:, 3:] = angle * torch.nn.functional.normalize(xi[:, 3:], dim=-1)
    Hb = lie.se3_exp(xi) @ Ha
    w = torch.rand(B, generator=g, dtype=torch.float64)
    w[:2] = torch.tensor([0.0, 1.0], dtype=torch.float64)
    return Ha, Hb, w


def _screw_path(Ha, Hb, w):
    return lie.se3_interpolate(Hb @ lie.se3_inverse(Ha), w) @ Ha


@grader("3.1 interpolate_between")
def check_interpolate_between(student_fn, label, seed):
    """Grade ``student_fn(H_a (B, 4, 4), H_b (B, 4, 4), w (B,)) -> (B, 4, 4)``.

    ``w = 0`` gives ``H_a``, ``w = 1`` gives ``H_b``, and the path in between is the screw path ``Exp(w Log(H_b H_a^-1)) H_a``.
    """
    Ha, Hb, w = _pose_pairs(torch.Generator().manual_seed(seed))
    got = call_student(student_fn, Ha, Hb, w)
    expected = _screw_path(Ha, Hb, w)
    check_close(f"{label} endpoints", got[:2], expected[:2],
                "w = 0 must give H_a and w = 1 must give H_b", atol=1e-8, rtol=1e-6)
    check_close(f"{label} screw path", got, expected,
                "blend in the Lie algebra, and blend the transform that takes H_a to H_b (not "
                "Log H_a and Log H_b separately: rotations do not commute)", atol=1e-8, rtol=1e-6)


def _interpolated_angle(H0, t, s):
    return lie.se3_log(lie.se3_interpolate(H0, s.alphas_cumprod[t].sqrt()))[:, 3:].norm(dim=-1)


@grader("3.2 interpolated_angle",
        forbid=("minireg.lie.se3_interpolate", "minireg.diffusion.q_sample"))
def check_interpolated_angle(student_fn, label, seed):
    """Grade ``student_fn(H0 (B, 4, 4), t (B,), schedule) -> angle (B,)`` radians.

    The rotation angle of ``F(sqrt(alpha_bar_t); H_0, I)`` (Eq. 6), for rotations of ``H_0`` below pi.
    """
    g = torch.Generator().manual_seed(seed)
    T = torch.randint(20, 301, (2,), generator=g).tolist()
    for name, s in {"cosine schedule": cosine_schedule(T[0]),
                    "linear schedule": linear_schedule(T[1])}.items():
        H0 = random_se3(32, trans_scale=0.1, generator=g, dtype=torch.float64)
        t = torch.randint(0, s.T + 1, (32,), generator=g)
        got = call_student(student_fn, H0, t, s)
        check_close(f"{label} {name}", got, _interpolated_angle(H0, t, s),
                    "how does F scale the twist of H_0, and what does that do to its rotation part?",
                    atol=1e-8, rtol=1e-6)
