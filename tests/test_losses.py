import math

import pytest
import torch

from minireg.diffusion import q_sample
from minireg.lie import se3_exp, se3_inverse, se3_log, transform_points
from minireg.lie_sampling import random_se3
from minireg.losses import correspondence_loss, denoising_matching_loss, surrogate_l1_loss
from minireg.schedules import cosine_schedule


def test_l1_point_loss_matches_eq13_by_hand():
    g = torch.Generator().manual_seed(0)
    Hp, Ht = random_se3(3, generator=g), random_se3(3, generator=g)
    X = torch.randn(3, 7, 3, generator=g)
    by_hand = torch.stack([
        torch.stack([(Ht[b, :3, :3] @ X[b, i] + Ht[b, :3, 3] - Hp[b, :3, :3] @ X[b, i] - Hp[b, :3, 3])
                     .abs().sum() for i in range(7)]).mean() for b in range(3)]).mean()
    torch.testing.assert_close(surrogate_l1_loss(Hp, Ht, X), by_hand)


def test_denoising_matching_loss_is_eq10_by_hand():
    s, g = cosine_schedule(50), torch.Generator().manual_seed(2)
    H0, Ht, pred = (random_se3(6, trans_scale=0.05, generator=g) for _ in range(3))
    t = torch.tensor([1, 2, 10, 25, 49, 50])
    l0, l1 = s.posterior_mean_coef1[t, None].float(), s.posterior_mean_coef2[t, None].float()
    target = l0 * se3_log(H0) + l1 * se3_log(Ht)
    mean = l0 * se3_log(pred @ Ht) + l1 * se3_log(Ht)
    by_hand = (target - mean).abs().sum(-1).mean()
    torch.testing.assert_close(denoising_matching_loss(pred, H0, Ht, t, s), by_hand)
    torch.testing.assert_close(denoising_matching_loss(pred, H0, Ht, 10, s),  # one int t
                               denoising_matching_loss(pred, H0, Ht, torch.full((6,), 10), s))


def test_losses_vanish_together_and_rank_predictions_alike():
    s = cosine_schedule(200)
    g = torch.Generator().manual_seed(1)
    H0 = random_se3(1, trans_scale=0.05, generator=g).expand(64, 4, 4)
    t = torch.full((64,), 100)
    Ht = q_sample(H0, t, s, generator=g)
    X_t = transform_points(Ht, 0.1 * torch.randn(64, 256, 3, generator=g))
    target = H0 @ se3_inverse(Ht)
    assert surrogate_l1_loss(target, target, X_t) < 1e-6
    assert denoising_matching_loss(target, H0, Ht, t, s) < 1e-5
    delta = torch.randn(1, 6, generator=g)
    point, lie = [], []
    for scale in [0.0, 0.01, 0.03, 0.1, 0.3]:
        pred = se3_exp(scale * delta).expand(64, 4, 4) @ target
        point.append(surrogate_l1_loss(pred, target, X_t).item())
        lie.append(denoising_matching_loss(pred, H0, Ht, t, s).item())
    assert point == sorted(point) and lie == sorted(lie)
    # Rank agreement over random predictions of different sizes.
    preds = se3_exp(torch.randn(20, 6, generator=g) * torch.rand(20, 1, generator=g) * 0.3)
    p = [surrogate_l1_loss(P.expand(64, 4, 4) @ target, target, X_t).item() for P in preds]
    q = [denoising_matching_loss(P.expand(64, 4, 4) @ target, H0, Ht, t, s).item() for P in preds]
    rp, rq = torch.tensor(p).argsort().argsort().float(), torch.tensor(q).argsort().argsort().float()
    spearman = 1 - 6 * ((rp - rq) ** 2).sum() / (20 * (20**2 - 1))
    assert spearman > 0.8


def test_l1_loss_has_gradients():
    g = torch.Generator().manual_seed(2)
    xi = torch.zeros(2, 6, requires_grad=True)
    target = random_se3(2, generator=g)
    X = torch.randn(2, 10, 3, generator=g)
    surrogate_l1_loss(se3_exp(xi) @ target, se3_exp(0.1 * torch.ones(2, 6)) @ target, X).backward()
    assert torch.isfinite(xi.grad).all() and xi.grad.abs().sum() > 0


def test_correspondence_loss_is_zero_for_the_true_matches_and_log_m_for_none():
    g = torch.Generator().manual_seed(5)
    model = torch.randn(2, 30, 3, generator=g, dtype=torch.float64) * 0.05
    H = random_se3(2, 0.02, generator=g, dtype=torch.float64)
    source = transform_points(se3_inverse(H), model[:, :10])  # partners: model points 0..9
    true = torch.full((2, 10, 30), -1e9, dtype=torch.float64)
    true[:, torch.arange(10), torch.arange(10)] = 0.0
    assert correspondence_loss(true, H, source, model, radius=0.01) == pytest.approx(0.0)
    uniform = torch.full((2, 10, 30), -math.log(30), dtype=torch.float64)
    assert correspondence_loss(uniform, H, source, model, 0.01) == pytest.approx(math.log(30))
    far = transform_points(se3_inverse(H), model[:, :10] + 1.0)  # no partner within the radius
    assert correspondence_loss(uniform, H, far, model, 0.01) == 0.0
