"""Graders for notebook 04 (the reverse process and the registration VLB, Eq. 7-13).

* 4.1 :func:`check_posterior_coefficients`: ``lambda_0, lambda_1, beta_tilde`` of Eq. 8 from ``betas``.
* 4.2 :func:`check_l1_point_loss`: the surrogate's L1 point loss (Eq. 13).
"""

import torch

from ..lie_sampling import random_se3
from ..losses import surrogate_l1_loss
from ..schedules import NoiseSchedule
from . import call_student, check, check_close, grader, random_betas


def _betas_cases(g):
    """``(name, betas)``: random schedules of a few steps, of many and of an arbitrary shape."""
    T = [int(torch.randint(lo, hi, (), generator=g)) for lo, hi in ((3, 9), (100, 301), (30, 80))]
    return ((f"cosine-like, T = {T[0]}", random_betas(g, T[0], "cosine")),
            (f"cosine-like, T = {T[1]}", random_betas(g, T[1], "cosine")),
            (f"linear-like, T = {T[2]}", random_betas(g, T[2], "linear")),
            (f"increasing random betas, T = {T[2]}", random_betas(g, T[2], "random")))


def _coefficients(betas):
    s = NoiseSchedule(betas)
    return s.posterior_mean_coef1, s.posterior_mean_coef2, s.posterior_variance


@grader("4.1 posterior_coefficients",  # "from betas alone": no NoiseSchedule(betas)
        forbid=(("minireg.schedules.NoiseSchedule.__post_init__",
                 "minireg.schedules.NoiseSchedule"),))
def check_posterior_coefficients(student_fn, label, seed):
    """Grade ``student_fn(betas (T + 1,)) -> (lambda0, lambda1, beta_tilde)``, each ``(T + 1,)``.

    ``betas[0] = 0`` (the clean sample); only ``t = 1..T`` is graded.
    """
    for name, betas in _betas_cases(torch.Generator().manual_seed(seed)):
        got = call_student(student_fn, betas)
        check(f"{label} {name} returns 3 values", isinstance(got, (tuple, list)) and len(got) == 3,
              "return the tuple (lambda0, lambda1, beta_tilde)")
        for sym, value, ref in zip(("lambda0", "lambda1", "beta_tilde"), got, _coefficients(betas)):
            if isinstance(value, torch.Tensor) and value.shape == ref.shape:
                value = value[1:]
            check_close(f"{label} {name} {sym}", value, ref[1:],
                        f"{sym} (Eq. 8, as in Eq. 3) needs alpha_t, alpha_bar_t and alpha_bar_(t-1)",
                        atol=1e-10, rtol=1e-8)


@grader("4.2 l1_point_loss", forbid=("minireg.losses.surrogate_l1_loss",))
def check_l1_point_loss(student_fn, label, seed):
    """Grade ``student_fn(H_pred (B, 4, 4), H_true (B, 4, 4), points (B, N, 3)) -> scalar`` metres."""
    g = torch.Generator().manual_seed(seed)
    for B, N in ((4, 100), (1, 7)):
        H_pred = random_se3(B, trans_scale=0.05, generator=g)
        H_true = random_se3(B, trans_scale=0.05, generator=g)
        points = 0.1 * torch.randn(B, N, 3, generator=g)
        got = call_student(student_fn, H_pred, H_true, points)
        check_close(f"{label} B={B}, N={N}", got, surrogate_l1_loss(H_pred, H_true, points),
                    "re-read Eq. 13: which norm is taken per point, and over what is it averaged?",
                    atol=1e-6, rtol=1e-5)
        zero = call_student(student_fn, H_true, H_true, points)
        check_close(f"{label} perfect prediction", zero, torch.zeros(()),
                    "the loss of a perfect prediction is 0", atol=1e-6, rtol=0)
