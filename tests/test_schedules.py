import math

import numpy as np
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
    wide = s.extract("alphas_cumprod", torch.tensor([0, 10]), like, event_dims=2)
    assert wide.shape == (2, 1, 1) and wide.reshape(-1).tolist() == v.tolist()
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


@pytest.mark.parametrize("bad", [2.5, 3.0, True, np.float64(3.0), torch.tensor(3.0),
                                 torch.tensor([3]), "3", None], ids=repr)
def test_non_integer_T_and_steps_are_rejected(bad):
    """Issue 11: make_schedule("cosine", 2.5) silently gave T = 3."""
    for make in (lambda: make_schedule("cosine", bad), lambda: make_schedule("linear", bad),
                 lambda: linear_schedule(bad), lambda: cosine_schedule(bad)):
        with pytest.raises(TypeError, match="argument 'T' must be an integer"):
            make()
    with pytest.raises(TypeError, match="respace: argument 'steps' must be an integer"):
        cosine_schedule(10).respace(bad)


def test_integer_types_are_accepted():
    for T in (np.int64(7), np.int32(7), torch.tensor(7), np.array(7)):
        s = make_schedule("cosine", T)
        assert s.T == 7 and type(s.T) is int
        torch.testing.assert_close(s.betas, cosine_schedule(7).betas)
    assert cosine_schedule(10).respace(np.int64(5)).T == 5
    s, like = cosine_schedule(10), torch.zeros(1, dtype=torch.float64)
    for t in (3, np.int64(3), torch.tensor(3), torch.tensor(3, dtype=torch.int32), [3],
              np.array([3])):
        assert s.extract("betas", t, like).reshape(-1).tolist() == [s.betas[3].item()]
    for t in (3, np.int64(3), torch.tensor(3)):
        assert s.value("betas", t) == s.betas[3].item()


def test_non_integer_times_are_rejected():
    """Issue 11: extract(t=1.7) truncated to t = 1."""
    s, like = cosine_schedule(10), torch.zeros(1)
    for bad in (1.7, True, torch.tensor([1.0, 2.0]), [1.5], np.array([1.0]), torch.tensor([True])):
        with pytest.raises(TypeError, match="extract: argument 't' must be integer time indices"):
            s.extract("betas", bad, like)
    with pytest.raises(TypeError, match="extract: argument 't'"):
        s.extract("betas", "1", like)
    for bad in (1.7, True, np.float32(2.0), torch.tensor(2.0), torch.tensor([2, 3])):
        with pytest.raises(TypeError, match="value: argument 't' must be an integer"):
            s.value("betas", bad)


def test_unknown_coefficient_is_named():
    s = cosine_schedule(10)
    with pytest.raises(ValueError, match="value: unknown coefficient 'T'"):
        s.value("T", 1)
    with pytest.raises(ValueError, match="extract: unknown coefficient 'gamma0'"):
        s.extract("gamma0", 1, torch.zeros(1))
    abar = s.value("alphas_cumprod", 4)
    assert s.value("sqrt_alphas_cumprod", 4) == pytest.approx(math.sqrt(abar))
