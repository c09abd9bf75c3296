"""Tests for minireg.geometry: weighted Procrustes and its backward pass."""

import torch

from minireg.geometry import _SpecialProcrustes, weighted_procrustes
from minireg.lie import so3_vee, transform_points
from minireg.lie_sampling import random_se3


def test_weighted_procrustes_recovers_a_transform_with_an_exact_bottom_row():
    g = torch.Generator().manual_seed(0)
    H = random_se3(3, generator=g, dtype=torch.float64)
    X = torch.randn(3, 20, 3, generator=g, dtype=torch.float64)
    H_hat = weighted_procrustes(X, transform_points(H, X))
    torch.testing.assert_close(H_hat, H)
    assert torch.equal(H_hat[:, 3], torch.tensor([[0.0, 0.0, 0.0, 1.0]] * 3, dtype=torch.float64))


def test_special_procrustes_backward_matches_finite_differences():
    A = torch.randn(2, 3, 3, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
    assert torch.autograd.gradcheck(_SpecialProcrustes.apply, (A.requires_grad_(),))


def test_twice_so3_vee_is_the_written_out_vee_of_x_minus_x_transpose():
    X = torch.randn(4, 3, 3, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    written = torch.stack([X[..., 2, 1] - X[..., 1, 2], X[..., 0, 2] - X[..., 2, 0],
                           X[..., 1, 0] - X[..., 0, 1]], dim=-1)
    assert torch.equal(2 * so3_vee(X), written)  # bit for bit: the backward is unchanged
