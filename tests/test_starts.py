"""Several starts per registration (minireg.starts, Registrar(starts=K))."""

import pytest
import torch

from minireg.geometry import weighted_procrustes
from minireg.inference import Registrar
from minireg.lie import se3_inverse, so3_exp, transform_points
from minireg.lie_sampling import random_se3
from minireg.metrics import rotation_error_deg
from minireg.nets import build_surrogate
from minireg.starts import STARTS, fit_error, start_rotations

pytestmark = pytest.mark.usefixtures("one_thread")


def _angles_to_nearest(rotations, starts):
    """``(n,)`` degrees from each of ``rotations (n, 3, 3)`` to its nearest start."""
    cos = ((torch.einsum("nij,kij->nk", rotations, starts).amax(1) - 1) / 2).clamp(-1, 1)
    return torch.arccos(cos).rad2deg()


@pytest.mark.parametrize(("K", "bound"), [(1, 180.0), (4, 120.0), (12, 90.0), (24, 62.8)])
def test_start_rotations_are_a_group_spread_over_so3(K, bound):
    R = start_rotations(K, dtype=torch.float64)
    assert R.shape == (K, 3, 3)
    assert torch.equal(R[0], torch.eye(3, dtype=torch.float64))  # the paper's start first
    torch.testing.assert_close(R @ R.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(K, 3, 3))
    assert torch.allclose(torch.linalg.det(R), torch.ones(K, dtype=torch.float64))
    products = (R[:, None] @ R[None]).reshape(-1, 9)
    members = R.reshape(-1, 9)
    assert torch.cdist(products, members).amin(1).max() < 1e-9  # closed: a group
    assert torch.cdist(members, members).add(torch.eye(K) * 9).amin() > 1  # K distinct rotations
    g = torch.Generator().manual_seed(0)
    uniform = so3_exp(torch.randn(20000, 3, generator=g, dtype=torch.float64) * 3)
    assert _angles_to_nearest(uniform, R).max() <= bound + 0.1  # the module docstring's bounds


@pytest.mark.parametrize("bad", [0, 2, 6, 25, True, 12.0, "12"])
def test_start_rotations_name_the_counts_there_are(bad):
    with pytest.raises(ValueError, match=r"one of \(1, 4, 12, 24\)"):
        start_rotations(bad)


def test_fit_error_is_one_sided_and_truncated():
    g = torch.Generator().manual_seed(1)
    model = 0.05 * torch.randn(1, 200, 3, generator=g)
    part = model[:, :60]  # a partial scan lying on the model
    assert fit_error(part, model).item() < 1e-5  # zero up to cdist's rounding (micrometres)
    far = part + torch.tensor([1.0, 0.0, 0.0])  # a metre off: every point capped
    assert fit_error(far, model, truncation=0.02).item() == pytest.approx(0.02)
    shifted = part + torch.tensor([0.001, 0.0, 0.0])
    assert 0 < fit_error(shifted, model).item() <= 0.001 + 1e-5
    for bad in (0.0, -0.01, float("nan")):
        with pytest.raises(ValueError, match="truncation"):
            fit_error(part, model, bad)


class NarrowOracle(torch.nn.Module):
    """A surrogate that knows the correspondences (scan point i is model point i) but answers
    only when the scan is within ``basin`` degrees of the model; otherwise the identity."""

    def __init__(self, basin=70.0):
        super().__init__()
        self.basin = basin
        self.dummy = torch.nn.Parameter(torch.zeros(1))  # the Registrar reads a parameter's dtype

    def forward(self, X_t, model):
        H = weighted_procrustes(X_t, model)
        near = rotation_error_deg(H[:, :3, :3], torch.eye(3).expand_as(H[:, :3, :3])) < self.basin
        return torch.where(near[:, None, None], H, torch.eye(4).expand_as(H))


def _far_pairs(angles_deg, seed=0):
    """Scans turned by ``angles_deg`` from their models (about random axes), point i on model
    point i; returns sources, models, true poses."""
    g = torch.Generator().manual_seed(seed)
    B = len(angles_deg)
    model = 0.05 * torch.randn(B, 64, 3, generator=g) * torch.tensor([1.0, 0.7, 0.4])
    axis = torch.nn.functional.normalize(torch.randn(B, 3, generator=g), dim=-1)
    H0 = random_se3(B, trans_scale=0.0, generator=g)
    H0[:, :3, :3] = so3_exp(axis * torch.tensor(angles_deg)[:, None].deg2rad())
    return transform_points(se3_inverse(H0), model), model, H0


def test_more_starts_find_a_pose_far_outside_the_basin_of_the_identity():
    source, model, H0 = _far_pairs([150.0, 100.0, 20.0])
    oracle = NarrowOracle()
    one = Registrar(oracle, steps=5)(source, model)
    many = Registrar(oracle, steps=5, starts=24)(source, model)
    err_one = rotation_error_deg(one[:, :3, :3], H0[:, :3, :3])
    err_many = rotation_error_deg(many[:, :3, :3], H0[:, :3, :3])
    assert (err_one[:2] > 90).all() and err_one[2] < 0.1  # one start: only the near scan
    assert (err_many < 0.1).all()  # 24 starts: every scan, each pair its own best start
    torch.testing.assert_close(many[:, :3, 3], H0[:, :3, 3], atol=1e-4, rtol=0)


def test_one_start_is_the_paper_registration_and_the_trajectory_ends_at_the_pose():
    torch.manual_seed(0)
    net = build_surrogate("dcp", k=8, edge_channels=[16, 16], emb_dims=16, heads=2, ff_dims=32)
    source, model, _ = _far_pairs([30.0, 60.0])
    torch.testing.assert_close(Registrar(net, steps=3, starts=1)(source, model),
                               Registrar(net, steps=3)(source, model), atol=0, rtol=0)
    H, trajectory = Registrar(net, steps=3, starts=4)(source, model, return_trajectory=True)
    assert trajectory.shape == (4, 2, 4, 4)
    torch.testing.assert_close(trajectory[-1], H)
    single, single_trajectory = Registrar(net, steps=3, starts=4)(source[1], model[1],
                                                                 return_trajectory=True)
    torch.testing.assert_close(single, H[1], atol=1e-5, rtol=0)
    assert single_trajectory.shape == (4, 4, 4)
    # the kept start fits the model at least as well as the paper's single start
    fits = [fit_error(transform_points(P, source), model) for P in
            (H, Registrar(net, steps=3)(source, model))]
    assert (fits[0] <= fits[1] + 1e-7).all()


def test_starts_encode_each_model_once_and_bad_settings_are_named():
    torch.manual_seed(0)
    net = build_surrogate("dcp", k=8, edge_channels=[16, 16], emb_dims=16, heads=2, ff_dims=32)
    calls = []
    encode = net.encode_model
    net.encode_model = lambda m: calls.append(m.shape[0]) or encode(m)
    source, model, _ = _far_pairs([30.0])
    for cache in (8, 0):
        calls.clear()
        Registrar(net, steps=2, starts=12, model_cache_size=cache)(source, model)
        assert calls == [1]  # one encoding for the 12 tries
    assert set(STARTS) == {1, 4, 12, 24}
    with pytest.raises(ValueError, match="starts"):
        Registrar(net, starts=3)
    with pytest.raises(ValueError, match="truncation"):
        Registrar(net, starts=4, fit_truncation=0)


@pytest.mark.parametrize("degrees", [0.0, 15.0, 40.0])
def test_local_turns_turn_each_pose_about_its_moved_scans_centroid(degrees):
    from minireg.starts import local_turns

    g = torch.Generator().manual_seed(3)
    H = random_se3(2, trans_scale=0.1, generator=g).double()
    source = 0.05 * torch.randn(2, 30, 3, generator=g, dtype=torch.float64) + 0.3
    turned = local_turns(H, source, degrees)
    assert turned.shape == (2, 6, 4, 4)
    centre = transform_points(H, source).mean(1)  # (B, 3): where the scan lies on the model
    for k in range(6):
        torch.testing.assert_close(transform_points(turned[:, k], source).mean(1), centre)
        angle = rotation_error_deg(turned[:, k, :3, :3], H[:, :3, :3])
        torch.testing.assert_close(angle, torch.full((2,), degrees, dtype=torch.float64),
                                   atol=0.02, rtol=0)  # arccos: about 0.01 deg near zero
        # the turn is about a model axis: R_turn = R' R^T is a rotation about x, y or z
        axis = k % 3
        R_turn = turned[:, k, :3, :3] @ H[:, :3, :3].transpose(1, 2)
        torch.testing.assert_close(R_turn[:, axis, axis], torch.ones(2, dtype=torch.float64))
    if degrees:  # plus and minus: opposite turns
        R_plus = turned[:, 0, :3, :3] @ H[:, :3, :3].transpose(1, 2)
        R_minus = turned[:, 3, :3, :3] @ H[:, :3, :3].transpose(1, 2)
        torch.testing.assert_close(R_plus @ R_minus, torch.eye(3, dtype=torch.float64).expand(2, 3, 3))
