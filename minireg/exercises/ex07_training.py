"""Graders for notebook 07 (training a surrogate with Alg. 1).

* 7.1 :func:`check_sample_training_pair`: Alg. 1's diffused input ``X_t`` and target ``H_{t->0}``
  from given ``t`` and unit noise ``eps`` (Eq. 5, 6 and 11).
* 7.2 :func:`check_plain_task_draw`: the ``(t, eps)`` for which Alg. 1 hands the network the plain
  registration task.
"""

import math

import torch

from .. import lie
from ..diffusion import q_sample
from ..schedules import NoiseSchedule, cosine_schedule, linear_schedule
from . import call_student, check, check_close, fresh_seed, grader, random_betas


def _pairs(g, B, N, dtype, max_deg=60.0, trans_scale=0.05):
    """Centred source clouds ``(B, N, 3)`` (metres) and poses ``H0`` ``(B, 4, 4)`` below ``max_deg``."""
    source = 0.05 * torch.randn(B, N, 3, generator=g, dtype=dtype)
    source = source - source.mean(dim=1, keepdim=True)
    axis = torch.nn.functional.normalize(torch.randn(B, 3, generator=g, dtype=dtype), dim=-1)
    angle = math.radians(max_deg) * torch.rand(B, 1, generator=g, dtype=dtype)
    rho = trans_scale * torch.randn(B, 3, generator=g, dtype=dtype)
    return source, lie.se3_exp(torch.cat([rho, angle * axis], dim=-1))


def _reference(source, H0, t, schedule, eps, gamma):
    """``(X_t, H_{t->0})`` as :func:`minireg.train.training_inputs` builds them."""
    H_t = q_sample(H0, t, schedule, gamma, noise=eps)
    return lie.transform_points(H_t, source), H0 @ lie.se3_inverse(H_t)


@grader("7.1 sample_training_pair",
        forbid=("minireg.diffusion.q_sample", "minireg.train.training_inputs"))
def check_sample_training_pair(student_fn, label, seed):
    """Grade ``student_fn(source, H0, t, schedule, eps, gamma) -> (X_t, H_t_to_0)``.

    Shapes: ``source (B, N, 3)`` metres, ``H0 (B, 4, 4)``, ``t (B,)`` integers in ``1..T``,
    ``eps (B, 6)`` unit noise ordered ``(rho, phi)``, ``gamma`` a float; returns
    ``X_t = T(source, H_t)`` ``(B, N, 3)`` and ``H_0 H_t^-1`` ``(B, 4, 4)``, with
    ``H_t = Exp(gamma sqrt(1 - alpha_bar_t) eps) F(sqrt(alpha_bar_t); H_0, I)`` (Eq. 5-6).
    """
    g = torch.Generator().manual_seed(seed)
    cases = (("cosine schedule, T = 200", cosine_schedule(200), 0.1, torch.float64),
             ("linear schedule, T = 50, gamma = 0.05", linear_schedule(50), 0.05, torch.float64),
             ("float32 inputs", cosine_schedule(200), 0.1, torch.float32))
    for name, schedule, gamma, dtype in cases:
        B = 16
        source, H0 = _pairs(g, B, 30, dtype)
        t = torch.randint(1, schedule.T + 1, (B,), generator=g)
        t[:2] = torch.tensor([1, schedule.T])
        eps = torch.randn(B, 6, generator=g, dtype=dtype)
        got = call_student(student_fn, source, H0, t, schedule, eps, gamma)
        check(f"{label} {name}: returns 2 values",
              isinstance(got, (tuple, list)) and len(got) == 2, "return the pair (X_t, H_t_to_0)")
        ref_X, ref_target = _reference(source, H0, t, schedule, eps, gamma)
        tol = {"atol": 1e-9, "rtol": 1e-7} if dtype == torch.float64 else {"atol": 2e-5, "rtol": 0}
        check_close(f"{label} {name}: X_t", got[0], ref_X,
                    "Eq. 5: H_t = Exp(gamma sqrt(1 - alpha_bar_t) eps) F, the perturbation on the "
                    "left; Eq. 6: F = Exp((1 - sqrt(alpha_bar_t)) Log(H0^-1)) H0, with alpha_bar_t "
                    "the cumulative product (schedule.alphas_cumprod); then move the source by H_t",
                    **tol)
        check_close(f"{label} {name}: H_t_to_0", got[1], ref_target,
                    "Eq. 11: H_0 = H_(t->0) H_t, so the target is H_0 times the inverse of H_t "
                    "(in that order)", **tol)
        del ref_X, ref_target


def _plain_task_schedules(g):
    """Cosine-like schedules of many, some and few steps and a long linear-like one (random)."""
    T = [int(torch.randint(lo, hi, (), generator=g))
         for lo, hi in ((150, 401), (20, 81), (3, 11), (500, 1501))]
    kinds = ("cosine", "cosine", "cosine", "linear")
    return [NoiseSchedule(random_betas(g, n, kind), name=f"{kind}-like, T = {n}")
            for n, kind in zip(T, kinds)]


@grader("7.2 plain_task_draw")
def check_plain_task_draw(student_fn, label, seed):
    """Grade ``student_fn(schedule) -> (t, eps)``: ``t`` an int in ``1..T``, ``eps`` a ``(6,)`` tensor.

    Passes when Alg. 1's inputs for that draw, ``X_t`` and ``H_{t->0}``, come as close to the plain
    task's ``(X, H_0)`` as any draw can (up to a relative ``1e-6``), for every pair of a batch.
    """
    for schedule in _plain_task_schedules(torch.Generator().manual_seed(seed)):
        got = call_student(student_fn, schedule)
        check(f"{label} {schedule.name}: returns 2 values",
              isinstance(got, (tuple, list)) and len(got) == 2, "return the pair (t, eps)")
        t, eps = got
        t = int(t.item() if isinstance(t, torch.Tensor) else t)
        check(f"{label} {schedule.name}: t in 1..T", 1 <= t <= schedule.T,
              "Alg. 1 draws t from {1, ..., T}; t = 0 would hand over the solved task")
        eps = torch.as_tensor(eps, dtype=torch.float64)
        check(f"{label} {schedule.name}: eps of shape (6,)", tuple(eps.shape) == (6,),
              f"eps is one unit twist (rho, phi) of shape (6,), got {tuple(eps.shape)}")
        # a batch of pairs drawn after the call: what the draw does to them
        source, H0 = _pairs(torch.Generator().manual_seed(fresh_seed()), 32, 40, torch.float64,
                            max_deg=45.0)
        X_t, _ = _reference(source, H0, t, schedule, eps.expand(32, 6), 0.1)
        no_noise = torch.zeros(32, 6, dtype=torch.float64)
        best_X, _ = _reference(source, H0, schedule.T, schedule, no_noise, 0.1)
        gap = (X_t - source).norm(dim=-1).amax(dim=-1)        # (B,) metres from the plain input
        best = (best_X - source).norm(dim=-1).amax(dim=-1)
        check(f"{label} {schedule.name}: X_t is as close to X as Alg. 1 allows",
              (gap <= best * (1 + 1e-6) + 1e-12).all(),
              "the plain task is X_t = X and H_(t->0) = H_0, i.e. H_t = I: which t leaves the least "
              "of H_0 in the interpolation of Eq. 6, and which eps adds no perturbation in Eq. 5?")
