import pytest
import torch

from minireg import ddpm
from minireg.diffusion import (
    DiffusionConfig,
    ReverseOptions,
    posterior_mean,
    posterior_sample,
    q_sample,
    register,
    reverse_step,
)
from minireg.geometry import OracleSurrogate, weighted_procrustes
from minireg.lie import se3_exp, se3_interpolate, se3_inverse, se3_log, transform_points
from minireg.lie_sampling import random_se3
from minireg.nets.base import ModelCache, SourceGraph, Surrogate
from minireg.schedules import cosine_schedule, linear_schedule


def _translations(t):
    H = torch.eye(4, dtype=t.dtype).repeat(t.shape[0], 1, 1)
    H[:, :3, 3] = t
    return H


def test_q_sample_without_noise_is_the_interpolation(random_poses):
    s = cosine_schedule(200)
    H0 = random_poses(16)
    zero = torch.zeros(16, 6)
    torch.testing.assert_close(q_sample(H0, 0, s, noise=zero), H0, atol=2e-6, rtol=0)
    t = torch.randint(1, 201, (16,), generator=torch.Generator().manual_seed(1))
    w = s.alphas_cumprod[t].sqrt().float()
    torch.testing.assert_close(q_sample(H0, t, s, noise=zero), se3_interpolate(H0, w))


def test_q_sample_on_translations_is_the_euclidean_ddpm():
    """With pure translations SE(3) is R^3: Eq. 5-6 reduce to Eq. 1 with gamma-scaled noise."""
    s = linear_schedule(100)
    g = torch.Generator().manual_seed(2)
    x0 = torch.randn(32, 3, generator=g, dtype=torch.float64)
    eps = torch.randn(32, 6, generator=g, dtype=torch.float64)
    eps[:, 3:] = 0
    t = torch.randint(1, 101, (32,), generator=g)
    Ht = q_sample(_translations(x0), t, s, gamma=0.1, noise=eps)
    torch.testing.assert_close(Ht[:, :3, 3], ddpm.q_sample(x0, t, s, noise=0.1 * eps[:, :3]))
    # ... and the posterior mean (Eq. 8) is Eq. 3's.
    mean, _ = ddpm.q_posterior(x0, Ht[:, :3, 3], t, s)
    torch.testing.assert_close(posterior_mean(_translations(x0), Ht, t, s)[:, :3, 3], mean)


def test_noise_statistics_and_per_component_scales():
    s = cosine_schedule(200)
    n = 20_000
    H0 = torch.eye(4).repeat(n, 1, 1)
    t = torch.full((n,), 120)
    config = DiffusionConfig(gamma_trans=0.03, gamma_rot=0.05)
    Ht = q_sample(H0, t, s, gamma=config, generator=torch.Generator().manual_seed(3))
    std = se3_log(Ht).std(0)
    expect = (1 - s.alphas_cumprod[120]).sqrt().item() * torch.tensor([0.03] * 3 + [0.05] * 3)
    torch.testing.assert_close(std, expect, rtol=0.03, atol=0)


def test_H_T_is_centred_on_the_identity():
    s = cosine_schedule(200)
    n = 20_000
    H0 = random_se3(n, trans_scale=0.1, generator=torch.Generator().manual_seed(4))
    HT = q_sample(H0, torch.full((n,), 200), s, gamma=0.1, generator=torch.Generator().manual_seed(5))
    xi = se3_log(HT)
    assert xi.mean(0).abs().max() < 0.005  # centred on the identity, whatever H0 was
    torch.testing.assert_close(xi.std(0), torch.full((6,), 0.1), rtol=0.03, atol=0)


def test_posterior_mean_endpoints_and_sample_spread(random_poses):
    s = cosine_schedule(50)
    H0, Ht = random_poses(8, 6), random_poses(8, 7)
    torch.testing.assert_close(posterior_mean(H0, Ht, 1, s), H0, atol=2e-6, rtol=0)  # lambda_0 = 1
    g = torch.Generator().manual_seed(8)
    n = 20_000
    A, B = H0[:1].expand(n, 4, 4), Ht[:1].expand(n, 4, 4)
    xi = se3_log(posterior_sample(A, B, 30, s, gamma=0.1, generator=g))
    mean_xi = se3_log(posterior_mean(H0[:1], Ht[:1], 30, s))[0]
    torch.testing.assert_close(xi.mean(0), mean_xi, atol=3e-3, rtol=0)
    expect = 0.1 * s.posterior_variance[30].sqrt().item()
    torch.testing.assert_close(xi.std(0), torch.full((6,), expect, dtype=xi.dtype), rtol=0.03, atol=0)


def test_reverse_step_estimates_H0_by_eq11(random_poses):
    s = cosine_schedule(5)
    H0, Ht = random_poses(8, 9), random_poses(8, 10)
    pred = H0 @ se3_inverse(Ht)  # the ideal surrogate output
    torch.testing.assert_close(reverse_step(pred, Ht, 3, s), posterior_mean(H0, Ht, 3, s))
    g = torch.Generator().manual_seed(0)
    assert not torch.allclose(reverse_step(pred, Ht, 3, s, deterministic=False, generator=g),
                              reverse_step(pred, Ht, 3, s))
    torch.testing.assert_close(reverse_step(pred, Ht, 1, s, deterministic=False, generator=g), H0,
                               atol=2e-6, rtol=0)
    for sched in (s, linear_schedule(200)):  # the t = 1 shortcut is Eq. 12 with lambda_0 = 1
        torch.testing.assert_close(reverse_step(pred, Ht, 1, sched),
                                   posterior_mean(pred @ Ht, Ht, 1, sched), atol=2e-6, rtol=0)


def test_reverse_step_int_time_matches_per_sample_times(random_poses):
    """The reverse loop passes t as an int (floats for the coefficients); (B,) tensors agree."""
    s = cosine_schedule(5)
    H0, Ht = random_poses(4, 11), random_poses(4, 12)
    pred = H0 @ se3_inverse(Ht)
    for t in (1, 3, 5):
        tt = torch.full((4,), t)
        torch.testing.assert_close(reverse_step(pred, Ht, t, s), reverse_step(pred, Ht, tt, s),
                                   atol=0, rtol=0)
        noisy = [reverse_step(pred, Ht, time, s, deterministic=False,
                              generator=torch.Generator().manual_seed(1)) for time in (t, tt)]
        torch.testing.assert_close(*noisy, atol=1e-7, rtol=0)
    for bad in (6, -1):  # an int is checked like a tensor (negative indices would wrap)
        with pytest.raises(ValueError, match="time index t must lie in 0..5"):
            reverse_step(pred, Ht, bad, s)


@pytest.mark.parametrize("steps", [1, 2, 5, 50])
@pytest.mark.parametrize("deterministic", [True, False])
def test_register_with_oracle_recovers_H0(steps, deterministic):
    g = torch.Generator().manual_seed(steps)
    H0 = random_se3(32, trans_scale=0.05, generator=g)
    source = 0.1 * torch.randn(32, 200, 3, generator=g)
    model = transform_points(H0, source)
    H, traj = register(OracleSurrogate(source, H0), source, model, cosine_schedule(steps),
                       return_trajectory=True,
                       options=ReverseOptions(deterministic, torch.Generator().manual_seed(0)))
    assert traj.shape == (steps + 1, 32, 4, 4)
    torch.testing.assert_close(traj[0], torch.eye(4).expand(32, 4, 4))
    assert (H - H0).abs().max() < 1e-5
    assert not H.is_inference() and not traj.is_inference()  # ordinary tensors leave the loop


def test_register_keeps_autograd_when_asked():
    source = 0.1 * torch.randn(2, 50, 3, generator=torch.Generator().manual_seed(3))
    pose = torch.zeros(2, 6, requires_grad=True)
    H = register(lambda X_t, model: se3_exp(pose), source, source, cosine_schedule(3),
                 options=ReverseOptions(enable_grad=True))
    H.sum().backward()
    assert pose.grad is not None and torch.isfinite(pose.grad).all()


def test_register_calls_the_surrogate_contract():
    calls = {"encode_model": 0, "encode_source": 0, "step": 0, "kwargs": []}

    class Cached(Surrogate):
        def encode_model(self, model):
            calls["encode_model"] += 1
            return ModelCache(model=model)

        def encode_source(self, source):
            calls["encode_source"] += 1
            return SourceGraph(idx=torch.zeros(*source.shape[:2], 1, dtype=torch.long))

        def reverse_kwargs(self, steps):
            return {"steps_seen": steps}

        def forward(self, X_t, model, model_features=None, source_graph=None, steps_seen=None):
            assert isinstance(model_features, ModelCache) and isinstance(source_graph, SourceGraph)
            calls["step"] += 1
            calls["kwargs"].append(steps_seen)
            return torch.eye(4).expand(X_t.shape[0], 4, 4)

    src = torch.randn(2, 10, 3)
    H = register(Cached(), src, src, cosine_schedule(200).respace(5))
    assert calls == {"encode_model": 1, "encode_source": 1, "step": 5, "kwargs": [5] * 5}
    torch.testing.assert_close(H, torch.eye(4).expand(2, 4, 4))
    register(Cached(), src, src, cosine_schedule(3), surrogate_kwargs={"steps_seen": -1})
    assert calls["kwargs"][-3:] == [-1] * 3  # explicit kwargs replace the contract's defaults


def test_register_rejects_bad_clouds():
    s = cosine_schedule(5)
    with pytest.raises(ValueError, match="'source'"):
        register(lambda x, m: None, torch.zeros(2, 0, 3), torch.zeros(2, 5, 3), s)
    with pytest.raises(ValueError, match="'model'"):
        register(lambda x, m: None, torch.zeros(2, 5, 3), torch.zeros(2, 5), s)
    with pytest.raises(ValueError, match="batch sizes"):
        register(lambda x, m: None, torch.zeros(2, 5, 3), torch.zeros(3, 5, 3), s)
    with pytest.raises(TypeError, match="register: 'model' must be a torch.Tensor"):
        register(lambda x, m: None, torch.zeros(2, 5, 3), [[0.0, 0.0, 0.0]], s)
    with pytest.raises(ValueError, match="'source' must be a floating-point"):
        register(lambda x, m: None, torch.zeros(2, 5, 3, dtype=torch.long), torch.zeros(2, 5, 3), s)
    with pytest.raises(TypeError, match="'options' must be a ReverseOptions"):
        register(lambda x, m: None, torch.zeros(2, 5, 3), torch.zeros(2, 5, 3), s, options=True)


def test_every_form_of_gamma_gives_the_same_draw(random_poses):
    s, H0 = cosine_schedule(50), random_poses(8)
    t, eps = torch.full((8,), 30), torch.randn(8, 6, generator=torch.Generator().manual_seed(1))
    config = DiffusionConfig(gamma=0.1, gamma_trans=0.025)
    vector = torch.tensor([0.025] * 3 + [0.1] * 3)
    expect = q_sample(H0, t, s, gamma=vector, noise=eps)
    torch.testing.assert_close(q_sample(H0, t, s, gamma=config, noise=eps), expect, rtol=0, atol=0)
    torch.testing.assert_close(q_sample(H0, t, s, gamma=vector.tolist(), noise=eps), expect)
    torch.testing.assert_close(q_sample(H0, t, s, gamma=0.1, noise=eps),
                               q_sample(H0, t, s, gamma=[0.1] * 6, noise=eps), rtol=0, atol=0)
    assert config.noise_scale().tolist() == [0.025] * 3 + [0.1] * 3
    g = [torch.Generator().manual_seed(2) for _ in range(2)]
    torch.testing.assert_close(posterior_sample(H0, H0, 4, s, config, g[0]),
                               posterior_sample(H0, H0, 4, s, vector.double(), g[1]))


@pytest.mark.parametrize("bad, error, match", [
    ("0.1", TypeError, "'gamma' must be a float, a DiffusionConfig or a 6-vector"),
    (True, TypeError, "'gamma' must be a float"),
    ([0.1, 0.1], ValueError, r"shape \(2,\)"),
    (torch.ones(2, 6), ValueError, r"shape \(2, 6\)"),
    (-0.1, ValueError, "finite and >= 0"),
    (float("nan"), ValueError, "finite and >= 0"),
    (DiffusionConfig(gamma_rot=float("inf")), ValueError, "finite and >= 0"),
])
def test_bad_gamma_is_named(bad, error, match, random_poses):
    s, H0 = cosine_schedule(5), random_poses(2)
    with pytest.raises(error, match=match):
        q_sample(H0, 3, s, gamma=bad)
    with pytest.raises(error, match=match):
        reverse_step(H0, H0, 3, s, deterministic=False, gamma=bad)
    with pytest.raises(error, match=match):
        register(lambda x, m: H0, torch.zeros(2, 5, 3), torch.zeros(2, 5, 3), s,
                 options=ReverseOptions(deterministic=False, gamma=bad))


def test_config_defaults_are_the_papers():
    c = DiffusionConfig()
    assert (c.schedule, c.T, c.gamma, c.inference_steps) == ("cosine", 200, 0.1, 5)
    assert c.train_schedule().T == 200 and c.inference_schedule().T == 5
    assert c.inference_schedule(3).name == "cosine3"


def test_procrustes_recovers_a_known_transform():
    g = torch.Generator().manual_seed(11)
    H = random_se3(4, generator=g, dtype=torch.float64)
    A = torch.randn(4, 50, 3, generator=g, dtype=torch.float64)
    torch.testing.assert_close(weighted_procrustes(A, transform_points(H, A)), H)
    xi = torch.zeros(1, 6, dtype=torch.float64)
    xi[0, 5] = 3.0  # large rotation
    torch.testing.assert_close(weighted_procrustes(A[:1], transform_points(se3_exp(xi), A[:1])),
                               se3_exp(xi))
