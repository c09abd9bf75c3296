"""Graders for notebook 01 (the Euclidean DDPM).

* 1.1 :func:`check_predict_x0`: invert the closed-form forward process (Eq. 1).
* 1.2 :func:`check_posterior_mean_from_eps`: the posterior mean (Eq. 3) written with the noise.
"""

import torch

from .. import ddpm
from ..schedules import cosine_schedule, linear_schedule
from . import call_student, check_close, grader


def _inputs(schedule, g, B=64, D=3):
    xt = torch.randn(B, D, generator=g, dtype=torch.float64)
    eps = torch.randn(B, D, generator=g, dtype=torch.float64)
    t = torch.randint(1, schedule.T + 1, (B,), generator=g)
    t[:2] = torch.tensor([1, schedule.T])  # both ends of the chain
    return xt, t, eps


def _schedules(g):
    """A linear and a cosine schedule, each with a random number of steps."""
    T = torch.randint(20, 201, (2,), generator=g).tolist()
    return {"linear schedule": linear_schedule(T[0]), "cosine schedule": cosine_schedule(T[1])}


def _posterior_mean(xt, t, eps, s):
    x0 = ddpm.predict_x0_from_eps(xt, t, eps, s)
    return ddpm.q_posterior(x0, xt, t, s)[0]


# Eq. 1 run forwards from x_0 = 0 or 1 gives sqrt(1 - alpha_bar) eps and sqrt(alpha_bar) back
_X0 = ("minireg.ddpm.predict_x0_from_eps", "minireg.ddpm.q_sample")


@grader("1.1 predict_x0", forbid=_X0)
def check_predict_x0(student_fn, label, seed):
    """Grade ``student_fn(x_t (B, D), t (B,), eps (B, D), schedule) -> x0_hat (B, D)``."""
    g = torch.Generator().manual_seed(seed)
    for name, s in _schedules(g).items():
        xt, t, eps = _inputs(s, g)
        got = call_student(student_fn, xt, t, eps, s)
        check_close(f"{label} {name}", got, ddpm.predict_x0_from_eps(xt, t, eps, s),
                    "solve Eq. 1 for x_0, with alpha_bar taken at each sample's own t",
                    atol=1e-8, rtol=1e-6)


@grader("1.2 posterior mean from eps",
        forbid=(*_X0, "minireg.ddpm.q_posterior", "minireg.ddpm.p_sample",
                "minireg.diffusion.posterior_twist", "minireg.diffusion.posterior_mean"))
def check_posterior_mean_from_eps(student_fn, label, seed):
    """Grade ``student_fn(x_t (B, D), t (B,), eps (B, D), schedule) -> mean (B, D)``.

    The mean of ``q(x_{t-1} | x_t, x_0)`` when ``x_0`` is the one implied by ``(x_t, eps)``.
    """
    g = torch.Generator().manual_seed(seed)
    for name, s in _schedules(g).items():
        xt, t, eps = _inputs(s, g)
        got = call_student(student_fn, xt, t, eps, s)
        check_close(f"{label} {name}", got, _posterior_mean(xt, t, eps, s),
                    "substitute x_0 from Eq. 1 into the mean of Eq. 3 and simplify; the result "
                    "uses alpha_t, beta_t and alpha_bar_t only",
                    atol=1e-8, rtol=1e-6)
