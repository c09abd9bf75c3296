"""Graders for notebook 10 (ablations: schedules, T, inference, reverse steps).

* 10.1 :func:`check_respaced_betas`: the ``betas`` of a schedule respaced to fewer steps.
* 10.2 :func:`check_step_fractions`: how far along the way to ``H_0`` the deterministic reverse
  process is after each step when the surrogate is perfect.
"""

import torch

from .. import lie
from ..diffusion import reverse_step
from ..schedules import NoiseSchedule
from . import call_student, check, check_close, grader, random_betas

# "without running any pose through reverse_step": nor through the steps it is made of
_REVERSE = ("minireg.diffusion.reverse_step", "minireg.diffusion.register",
            "minireg.diffusion.posterior_mean", "minireg.diffusion.posterior_twist",
            "minireg.diffusion.posterior_sample")


def _respace_cases(g):
    """``(name, alphas_cumprod, steps)``: random schedules, respaced to times that are whole
    numbers and to times that need rounding (odd ``steps``: never exactly halfway, so any rule
    to the nearest integer agrees)."""
    cases = []
    for kind, whole in (("cosine", True), ("cosine", False), ("linear", False), ("random", False),
                        ("cosine", False)):
        steps = int(torch.randint(2, 9, (), generator=g)) * 2 - 1  # odd, 3..15
        T = steps * int(torch.randint(2, 30, (), generator=g))     # a multiple of steps
        if not whole:
            T += int(torch.randint(1, steps, (), generator=g))     # ... and then not
        abar = NoiseSchedule(random_betas(g, T, kind)).alphas_cumprod
        times = "whole-number times" if whole else "times rounded"
        cases.append((f"{kind}-like T = {T} -> {steps} steps ({times})", abar, steps))
    abar = NoiseSchedule(random_betas(g, 10, "cosine")).alphas_cumprod
    return cases + [("T = 10 -> 10 steps (nothing to drop)", abar, 10)]


def _respaced(alphas_cumprod):
    """A schedule with these ``alpha_bar`` (betas from their ratios), for ``respace``."""
    return NoiseSchedule(torch.cat([alphas_cumprod.new_zeros(1),
                                    1 - alphas_cumprod[1:] / alphas_cumprod[:-1]]))


@grader("10.1 respaced_betas", forbid=("minireg.schedules.NoiseSchedule.respace",))
def check_respaced_betas(student_fn, label, seed):
    """Grade ``student_fn(alphas_cumprod (T + 1,), steps) -> betas (steps + 1,)``, float64.

    The reference is :meth:`minireg.schedules.NoiseSchedule.respace`: keep ``alpha_bar`` at the
    times ``tau_i = round(i T / steps)``, ``i = 0..steps``, and take ``beta_0 = 0``,
    ``beta_i = 1 - alpha_bar_{tau_i} / alpha_bar_{tau_(i-1)}``.
    """
    for case, alphas_cumprod, steps in _respace_cases(torch.Generator().manual_seed(seed)):
        got = call_student(student_fn, alphas_cumprod, steps)
        ref = _respaced(alphas_cumprod).respace(steps)
        name = f"{label} {case}"
        check_close(name, got, ref.betas,
                    "keep alpha_bar at evenly spaced times (rounded to whole steps, both ends "
                    "included) and turn the ratio of consecutive kept values into beta; "
                    "beta_0 = 0", atol=1e-10, rtol=1e-8)
        ours = NoiseSchedule(got)
        check_close(f"{name}: lambda_0 of the result", ours.posterior_mean_coef1,
                    ref.posterior_mean_coef1, "the posterior coefficients follow from the betas",
                    atol=1e-10, rtol=1e-8)
        del ref


def _oracle_fractions(schedule):
    """Run ``reverse_step`` with a perfect surrogate from the identity; read off ``s_t``."""
    xi = torch.tensor([[0.04, -0.03, 0.05, 0.5, -0.4, 0.6]], dtype=torch.float64)  # (rho, phi)
    H0 = lie.se3_exp(xi)
    H = torch.eye(4, dtype=torch.float64)[None]
    s = torch.zeros(schedule.T + 1, dtype=torch.float64)  # s_T = 0: H_T is the identity
    for t in range(schedule.T, 0, -1):
        H = reverse_step(H0 @ lie.se3_inverse(H), H, t, schedule)  # f = H_{t->0} exactly
        s[t - 1] = (lie.se3_log(H) * xi).sum() / (xi * xi).sum()  # H_{t-1} = Exp(s xi)
    return s


@grader("10.2 step_fractions", forbid=_REVERSE)
def check_step_fractions(student_fn, label, seed):
    """Grade ``student_fn(schedule) -> s (T + 1,)``: ``H_t = Exp(s_t Log H_0)`` along Alg. 2.

    With a perfect surrogate and deterministic steps from ``H_T = I``, every pose stays on the
    screw path ``Exp(s Log H_0)`` from the identity to ``H_0``; ``s_t`` is the fraction of the way covered at time
    ``t`` (``s_T = 0``, ``s_0 = 1``). The reference runs :func:`minireg.diffusion.reverse_step`.
    """
    g = torch.Generator().manual_seed(seed)
    T = [int(torch.randint(lo, hi, (), generator=g)) for lo, hi in ((3, 9), (3, 9), (100, 301),
                                                                    (20, 61))]
    cases = ((f"a fresh {T[0]}-step cosine-like schedule",
              NoiseSchedule(random_betas(g, T[0], "cosine"))),
             (f"a fresh {T[1]}-step linear-like schedule (alpha_bar_T far from 0)",
              NoiseSchedule(random_betas(g, T[1], "linear"))),
             (f"linear-like {T[2]} respaced to 5",
              NoiseSchedule(random_betas(g, T[2], "linear")).respace(5)),
             (f"random betas, T = {T[3]}", NoiseSchedule(random_betas(g, T[3], "random"))))
    for name, schedule in cases:
        got = call_student(student_fn, schedule)
        ref = _oracle_fractions(schedule)
        check_close(f"{label} {name}", got, ref,
                    "start from s_T = 0 and apply Eq. 12 with H_0 known: Log is linear along "
                    "one screw path, so each step mixes the two fractions with lambda_0 and "
                    "lambda_1; do not assume the pose starts on the forward chain's path",
                    atol=1e-9, rtol=1e-7)
    T = int(torch.randint(2, 50, (), generator=g))
    got = call_student(student_fn, NoiseSchedule(random_betas(g, T, "cosine")))
    check(f"{label} the last step lands on H_0 (s_0 = 1)",
          isinstance(got, torch.Tensor) and abs(float(got[0]) - 1.0) < 1e-9,
          "at t = 1, lambda_0 = 1 and lambda_1 = 0")
