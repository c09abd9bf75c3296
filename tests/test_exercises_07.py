"""The graders of notebook 07 accept correct answers, refuse the library's own functions and
reject wrong ones."""

import torch

from minireg import diffusion, lie
from minireg.exercises import ex07_training
from minireg.exercises.selftest import refuses as _refuses
from minireg.exercises.selftest import rejects as _rejects
from minireg.lie_sampling import random_se3
from minireg.schedules import cosine_schedule
from minireg.train import TrainConfig, training_inputs


def _pair_eq56(source, H0, t, schedule, eps, gamma, left=True, weight="sqrt", target="right"):
    """Eq. 5-6 written out; the keyword arguments introduce the mistakes the grader must catch."""
    abar = schedule.alphas_cumprod[t].to(H0.dtype)[:, None]          # (B, 1)
    w = abar.sqrt() if weight == "sqrt" else abar
    F = lie.se3_exp((1 - w) * lie.se3_log(lie.se3_inverse(H0))) @ H0  # Eq. 6
    P = lie.se3_exp(gamma * (1 - abar).sqrt() * eps)                 # Eq. 5's perturbation
    H_t = P @ F if left else F @ P
    X_t = lie.transform_points(H_t, source)
    tgt = H0 @ lie.se3_inverse(H_t) if target == "right" else lie.se3_inverse(H_t) @ H0
    return X_t, tgt


def _pair_interpolate(source, H0, t, schedule, eps, gamma):  # Exp(w Log H0): the same screw path
    abar = schedule.alphas_cumprod[t].to(H0.dtype)[:, None]
    H_t = lie.se3_exp(gamma * (1 - abar).sqrt() * eps) @ lie.se3_interpolate(H0, abar[:, 0].sqrt())
    return lie.transform_points(H_t, source), H0 @ lie.se3_inverse(H_t)


def test_ex07_1_accepts_correct_training_pairs(capsys):
    assert ex07_training.check_sample_training_pair(_pair_eq56)
    assert ex07_training.check_sample_training_pair(_pair_interpolate)
    assert "all checks PASSED" in capsys.readouterr().out


def test_ex07_1_refuses_the_library(capsys):
    def via_q_sample(source, H0, t, schedule, eps, gamma):
        H_t = diffusion.q_sample(H0, t, schedule, gamma, noise=eps)
        return lie.transform_points(H_t, source), H0 @ lie.se3_inverse(H_t)

    def via_training_inputs(source, H0, t, schedule, eps, gamma):  # t and eps are ignored here
        config = TrainConfig(mode="diffusion")
        return training_inputs({"source": source, "H0": H0}, config, schedule,
                               torch.Generator().manual_seed(0))

    _refuses(ex07_training.check_sample_training_pair, via_q_sample, "minireg.diffusion.q_sample",
             capsys)
    _refuses(ex07_training.check_sample_training_pair, via_training_inputs,
             "minireg.train.training_inputs", capsys)


def test_ex07_1_reference_is_what_training_inputs_draws():
    """The graded formula, fed training_inputs' own draws of t and eps, gives its outputs."""
    g = torch.Generator().manual_seed(5)
    B = 6
    source = 0.05 * torch.randn(B, 40, 3, generator=g)
    H0 = random_se3(B, trans_scale=0.05, generator=g)
    config = TrainConfig(mode="diffusion")
    schedule = config.diffusion.train_schedule()
    X_ref, target_ref = training_inputs({"source": source, "H0": H0}, config, schedule,
                                        torch.Generator().manual_seed(9))
    g = torch.Generator().manual_seed(9)
    t = torch.randint(1, schedule.T + 1, (B,), generator=g)
    eps = torch.randn(B, 6, generator=g)
    X_t, target = _pair_eq56(source, H0, t, schedule, eps, config.diffusion.gamma)
    torch.testing.assert_close(X_t, X_ref, atol=2e-5, rtol=0)
    torch.testing.assert_close(target, target_ref, atol=2e-5, rtol=0)


def test_ex07_1_rejects_wrong_training_pairs(capsys):
    def right_perturbation(*args):
        return _pair_eq56(*args, left=False)

    def alpha_bar_weight(*args):
        return _pair_eq56(*args, weight="abar")

    def target_left(*args):
        return _pair_eq56(*args, target="left")

    def fixed_gamma(source, H0, t, schedule, eps, gamma):
        return _pair_eq56(source, H0, t, schedule, eps, 0.1)

    def alphas_not_cumprod(source, H0, t, schedule, eps, gamma):
        w = schedule.alphas[t].to(H0.dtype).sqrt()[:, None]
        H_t = lie.se3_exp(gamma * (1 - w**2).sqrt() * eps) @ lie.se3_interpolate(H0, w[:, 0])
        return lie.transform_points(H_t, source), H0 @ lie.se3_inverse(H_t)

    def target_only(source, H0, t, schedule, eps, gamma):
        return _pair_eq56(source, H0, t, schedule, eps, gamma)[1]

    out = _rejects(ex07_training.check_sample_training_pair, fixed_gamma, capsys)
    assert "cosine schedule, T = 200: X_t: PASSED" in out and "gamma = 0.05" in out
    out = _rejects(ex07_training.check_sample_training_pair, target_left, capsys)
    assert "X_t: PASSED" in out and "H_t_to_0: FAILED" in out
    for wrong in (right_perturbation, alpha_bar_weight, alphas_not_cumprod, target_only):
        _rejects(ex07_training.check_sample_training_pair, wrong, capsys)


def test_ex07_2_accepts_the_plain_task_draw(capsys):
    assert ex07_training.check_plain_task_draw(lambda s: (s.T, torch.zeros(6)))
    assert ex07_training.check_plain_task_draw(
        lambda s: (torch.tensor(s.T), torch.zeros(6, dtype=torch.float64)))
    assert "all checks PASSED" in capsys.readouterr().out


def test_ex07_2_rejects_other_draws(capsys):
    out = _rejects(ex07_training.check_plain_task_draw, lambda s: (0, torch.zeros(6)), capsys)
    assert "1..T" in out
    _rejects(ex07_training.check_plain_task_draw, lambda s: (1, torch.zeros(6)), capsys)
    _rejects(ex07_training.check_plain_task_draw, lambda s: (s.T, 0.1 * torch.ones(6)), capsys)
    _rejects(ex07_training.check_plain_task_draw, lambda s: (200, torch.zeros(6)), capsys)
    _rejects(ex07_training.check_plain_task_draw, lambda s: (s.T // 2, torch.zeros(6)), capsys)
    out = _rejects(ex07_training.check_plain_task_draw, lambda s: (s.T, torch.zeros(1, 6)),
                   capsys)
    assert "shape (6,)" in out


def test_ex07_2_plain_draw_is_the_plain_task_up_to_alpha_bar_T():
    """With (T, 0) the input is X moved by Exp(sqrt(alpha_bar_T) Log H0): almost X for cosine."""
    s = cosine_schedule(200)
    H0 = random_se3(4, trans_scale=0.05, generator=torch.Generator().manual_seed(3),
                    dtype=torch.float64)
    H_T = lie.se3_interpolate(H0, s.alphas_cumprod[s.T].sqrt().expand(4))
    assert lie.se3_log(H_T).norm(dim=-1).max() < 1e-3 * lie.se3_log(H0).norm(dim=-1).max()
