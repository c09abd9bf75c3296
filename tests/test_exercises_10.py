"""The graders of notebook 10 accept correct answers, refuse the library's own functions and
reject wrong ones."""

import itertools

import torch

from minireg import diffusion, lie
from minireg.exercises import ex10_ablations
from minireg.exercises.selftest import refuses as _refuses
from minireg.exercises.selftest import rejects as _rejects
from minireg.schedules import NoiseSchedule, cosine_schedule, linear_schedule


def _respaced_betas(alphas_cumprod, steps, rounding=torch.round):
    T = alphas_cumprod.numel() - 1
    tau = rounding(torch.linspace(0, T, steps + 1, dtype=torch.float64)).long()
    abar = alphas_cumprod[tau]
    return torch.cat([abar.new_zeros(1), 1 - abar[1:] / abar[:-1]])


def _respaced_betas_loop(alphas_cumprod, steps):  # plain Python, round half up
    T = alphas_cumprod.numel() - 1
    tau = [int(i * T / steps + 0.5) for i in range(steps + 1)]
    betas = [0.0] + [1 - (alphas_cumprod[b] / alphas_cumprod[a]).item()
                     for a, b in itertools.pairwise(tau)]
    return torch.tensor(betas, dtype=torch.float64)


def _fractions(schedule):
    s = torch.zeros(schedule.T + 1, dtype=torch.float64)
    for t in range(schedule.T, 0, -1):  # Log H_{t-1} = lambda0 Log H_0 + lambda1 Log H_t
        s[t - 1] = schedule.posterior_mean_coef1[t] + schedule.posterior_mean_coef2[t] * s[t]
    return s


def test_ex10_1_accepts_correct_respacing(capsys):
    assert ex10_ablations.check_respaced_betas(_respaced_betas)
    assert ex10_ablations.check_respaced_betas(_respaced_betas_loop)
    assert "all checks PASSED" in capsys.readouterr().out


def test_ex10_1_refuses_the_library(capsys):
    def via_respace(alphas_cumprod, steps):
        betas = torch.cat([alphas_cumprod.new_zeros(1), 1 - alphas_cumprod[1:] / alphas_cumprod[:-1]])
        return NoiseSchedule(betas).respace(steps).betas

    _refuses(ex10_ablations.check_respaced_betas, via_respace,
             "minireg.schedules.NoiseSchedule.respace", capsys)


def test_ex10_1_reference_is_the_library():
    for seed in range(5):  # the grader's random cases
        for _, abar, steps in ex10_ablations._respace_cases(torch.Generator().manual_seed(seed)):
            torch.testing.assert_close(_respaced_betas(abar, steps),
                                       ex10_ablations._respaced(abar).respace(steps).betas,
                                       atol=1e-12, rtol=0)


def test_ex10_1_rejects_wrong_respacing(capsys):
    def floored(alphas_cumprod, steps):  # truncates 66.67 to 66
        return _respaced_betas(alphas_cumprod, steps, rounding=torch.floor)

    def subsampled_betas(alphas_cumprod, steps):  # keeps beta at the kept times instead
        betas = NoiseSchedule(torch.cat([alphas_cumprod.new_zeros(1),
                                         1 - alphas_cumprod[1:] / alphas_cumprod[:-1]])).betas
        T = alphas_cumprod.numel() - 1
        tau = torch.linspace(0, T, steps + 1, dtype=torch.float64).round().long()
        return torch.cat([betas.new_zeros(1), betas[tau[1:]]])

    def fresh_cosine(alphas_cumprod, steps):  # a new cosine schedule: differs by the clip at T
        return cosine_schedule(steps).betas

    def no_beta0(alphas_cumprod, steps):
        return _respaced_betas(alphas_cumprod, steps)[1:]

    out = _rejects(ex10_ablations.check_respaced_betas, floored, capsys)
    assert "(whole-number times): PASSED" in out and "(times rounded): FAILED" in out
    for wrong in (fresh_cosine, subsampled_betas, no_beta0):
        _rejects(ex10_ablations.check_respaced_betas, wrong, capsys)


def test_ex10_2_refuses_the_library(capsys):
    def via_posterior_mean(schedule):  # runs a pose through Eq. 12 instead of deriving s_t
        xi = torch.tensor([[0.0, 0.0, 0.0, 0.3, 0.2, 0.1]], dtype=torch.float64)
        H0, H = lie.se3_exp(xi), torch.eye(4, dtype=torch.float64)[None]
        s = torch.zeros(schedule.T + 1, dtype=torch.float64)
        for t in range(schedule.T, 0, -1):
            H = diffusion.posterior_mean(H0, H, t, schedule)
            s[t - 1] = (lie.se3_log(H) * xi).sum() / (xi * xi).sum()
        return s

    _refuses(ex10_ablations.check_step_fractions, ex10_ablations._oracle_fractions,
             "minireg.diffusion.reverse_step", capsys)
    _refuses(ex10_ablations.check_step_fractions, lambda s: ex10_ablations._oracle_fractions(s),
             "minireg.diffusion.reverse_step", capsys)
    _refuses(ex10_ablations.check_step_fractions, via_posterior_mean,
             "minireg.diffusion.posterior_mean", capsys)


def test_ex10_2_accepts_correct_fractions(capsys):
    assert ex10_ablations.check_step_fractions(_fractions)
    assert "all checks PASSED" in capsys.readouterr().out


def test_ex10_2_fractions_properties():
    for schedule in (cosine_schedule(5), linear_schedule(5), cosine_schedule(200).respace(5)):
        s = _fractions(schedule)
        assert s[-1] == 0 and abs(s[0] - 1) < 1e-12
        assert (s.diff() < 0).all()  # s grows as t falls
    # cosine: alpha_bar_T ~ 0, so the identity lies on the forward path: s_t = sqrt(alpha_bar_t)
    s5 = cosine_schedule(5)
    torch.testing.assert_close(_fractions(s5)[:-1], s5.sqrt_alphas_cumprod[:-1], atol=1e-3,
                               rtol=0)


def test_ex10_2_rejects_wrong_fractions(capsys):
    def forward_path(schedule):  # sqrt(alpha_bar_t): close for cosine, wrong for linear
        s = schedule.sqrt_alphas_cumprod.clone()
        s[-1] = 0.0
        return s

    def lambda0_only(schedule):  # forgets the lambda_1 term
        s = schedule.posterior_mean_coef1.clone()
        s[-1] = 0.0
        return s

    def off_by_one(schedule):  # uses the coefficients of t - 1
        s = torch.zeros(schedule.T + 1, dtype=torch.float64)
        for t in range(schedule.T, 0, -1):
            s[t - 1] = (schedule.posterior_mean_coef1[t - 1]
                        + schedule.posterior_mean_coef2[t - 1] * s[t])
        return s

    for wrong in (forward_path, lambda0_only, off_by_one):
        _rejects(ex10_ablations.check_step_fractions, wrong, capsys)
