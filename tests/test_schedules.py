import math

import pytest
import torch

from minireg.schedules import NoiseSchedule, cosine_schedule, linear_schedule, make_schedule


@pytest.mark.parametrize("make", [lambda: linear_schedule(200), lambda: cosine_schedule(200)])
def test_indexing_and_shapes(make):
    s = make()
    assert s.T == 200
    for name in ["betas", "alphas", "alphas_cumprod", "alphas_cumprod_prev", "posterior_mean_coef1",
                 "posterior_mean_coef2", "posterior_variance"]:
        v = getattr(s, name)
        assert v.shape == (201,) and v.dtype == torch.float64 and torch.isfinite(v).all(), name
    assert s.betas[0] == 0 and s.alphas_cumprod[0] == 1
    assert (s.alphas_cumprod[1:] < s.alphas_cumprod[:-1]).all()  # strictly decreasing signal
    assert torch.equal(s.alphas_cumprod_prev[1:], s.alphas_cumprod[:-1])


def test_linear_matches_ho_et_al():
    s = linear_schedule(1000)
    assert s.betas[1].item() == pytest.approx(1e-4) and s.betas[1000].item() == pytest.approx(0.02)
    assert s.alphas_cumprod[1000].item() < 1e-4


def test_cosine_matches_formula_and_clipping():
    T, s_ = 200, 0.008
    s = cosine_schedule(T, s=s_)
    f = lambda t: math.cos((t / T + s_) / (1 + s_) * math.pi / 2) ** 2
    for t in [1, 17, 100, 199]:
        assert s.alphas_cumprod[t].item() == pytest.approx(f(t) / f(0), rel=1e-10)
    assert s.betas.max().item() == pytest.approx(0.999)  # the last beta is clipped
    assert s.alphas_cumprod[T].item() < 1e-5  # H_T sits at the identity


def test_posterior_coefficients_match_formulas():
    s = cosine_schedule(50)
    t = torch.arange(1, 51)
    ab, abp, b = s.alphas_cumprod[t], s.alphas_cumprod[t - 1], s.betas[t]
    torch.testing.assert_close(s.posterior_mean_coef1[t], abp.sqrt() * b / (1 - ab))
    torch.testing.assert_close(s.posterior_mean_coef2[t], (1 - b).sqrt() * (1 - abp) / (1 - ab))
    torch.testing.assert_close(s.posterior_variance[t], (1 - abp) / (1 - ab) * b)
    # At t = 1 the posterior mean is x_0 itself and has no variance.
    assert s.posterior_mean_coef1[1] == pytest.approx(1) and s.posterior_mean_coef2[1] == 0
    assert s.posterior_variance[1] == 0


def test_extract_casts_and_validates():
    s = cosine_schedule(10)
    like = torch.zeros(1, dtype=torch.float32)
    v = s.extract("alphas_cumprod", torch.tensor([0, 10]), like)
    assert v.dtype == torch.float32 and v.shape == (2,)
    with pytest.raises(ValueError, match="0..10"):
        s.extract("betas", 11, like)
    assert s.value("alphas_cumprod", 10) == float(s.alphas_cumprod[10])  # one int t: a float
    for bad in (11, -1):  # a negative index would wrap silently
        with pytest.raises(ValueError, match="0..10"):
            s.value("betas", bad)


def test_respace_keeps_alpha_bar_at_kept_times():
    s = cosine_schedule(200)
    r = s.respace(5)
    assert r.T == 5
    torch.testing.assert_close(r.alphas_cumprod, s.alphas_cumprod[torch.tensor([0, 40, 80, 120, 160, 200])])
    assert s.respace(200) is s
    with pytest.raises(ValueError, match="steps"):
        s.respace(0)


def test_bad_betas_and_names():
    with pytest.raises(ValueError, match="beta_0"):
        NoiseSchedule(torch.tensor([0.1, 0.2]))
    with pytest.raises(ValueError, match="unknown schedule"):
        make_schedule("sigmoid", 10)
    assert make_schedule("linear", 10).T == 10
