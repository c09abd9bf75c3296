import pytest
import torch

from minireg.icp import icp, model_normals
from minireg.lie import se3_inverse, so3_exp, transform_points
from minireg.metrics import rotation_error_deg


def _ellipsoid(n, seed):
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(1, n, 3, generator=g, dtype=torch.float64)
    return u / u.norm(dim=-1, keepdim=True) * torch.tensor([0.1, 0.06, 0.04], dtype=torch.float64)


def _pose(phi, t):
    H = torch.eye(4, dtype=torch.float64)[None].clone()
    H[:, :3, :3] = so3_exp(torch.tensor([phi], dtype=torch.float64))
    H[:, :3, 3] = torch.tensor(t, dtype=torch.float64)
    return H


def test_icp_undoes_a_small_motion_of_a_partial_scan():
    model = _ellipsoid(2000, 0)
    truth = _pose([0.08, -0.05, 0.06], [0.01, -0.008, 0.005])  # 6 degrees, 1.4 cm
    source = transform_points(se3_inverse(truth), model[:, :700])  # a part of the surface
    H = icp(source, model, torch.eye(4, dtype=torch.float64)[None], iters=50)
    assert rotation_error_deg(H, truth).item() < 0.05
    assert (H[:, :3, 3] - truth[:, :3, 3]).norm().item() < 1e-5


def test_icp_batch_is_each_pair_alone_and_keeps_the_dtype():
    model = torch.cat([_ellipsoid(800, 1), _ellipsoid(800, 2)])
    truth = torch.cat([_pose([0.05, 0.0, 0.02], [0.0, 0.01, 0.0]),
                       _pose([0.0, -0.07, 0.0], [0.005, 0.0, -0.01])])
    source = transform_points(se3_inverse(truth), model[:, :300])
    start = torch.eye(4).repeat(2, 1, 1)
    both = icp(source.float(), model.float(), start, iters=20)
    assert both.dtype == torch.float32
    for b in range(2):
        alone = icp(source[b:b + 1].float(), model[b:b + 1].float(), start[b:b + 1], iters=20)
        torch.testing.assert_close(both[b:b + 1], alone, atol=1e-6, rtol=0)


def test_copies_of_one_model_share_a_tree_and_converged_pairs_stop(monkeypatch):
    from minireg import icp as icp_module

    model = _ellipsoid(800, 3)
    truth = _pose([0.05, 0.02, 0.0], [0.0, 0.01, 0.0])
    source = transform_points(se3_inverse(truth), model[:, :300])
    starts = torch.cat([truth, _pose([0.1, 0.0, 0.0], [0.0, 0.0, 0.0]) @ truth,
                        _pose([0.0, 0.0, 0.3], [0.01, 0.0, 0.0]) @ truth])  # (3, 4, 4)
    copies = model.expand(3, -1, -1)  # one model, three starts: a registrar's batch
    trees = icp_module._Trees(copies)
    assert len(trees.trees) == 1 and trees.owner.tolist() == [0, 0, 0]
    both = icp_module._Trees(torch.cat([model, model, _ellipsoid(800, 4)]))
    assert both.owner.tolist() == [0, 0, 1]
    moved = []
    real_nearest = icp_module._Trees.nearest

    def counting(self, points, max_dist, rows=None):
        moved.append(len(points))
        return real_nearest(self, points, max_dist, rows)

    monkeypatch.setattr(icp_module._Trees, "nearest", counting)
    together = icp(source.expand(3, -1, -1), copies, starts, iters=40, tol=1e-7)
    monkeypatch.undo()
    assert moved[0] == 3 and moved[-1] < 3  # the start at the truth stops first
    for b in range(3):
        alone = icp(source, model, starts[b:b + 1], iters=40, tol=1e-7)
        torch.testing.assert_close(together[b:b + 1], alone, atol=1e-9, rtol=0)


def test_icp_gate_leaves_outliers_out():
    model = _ellipsoid(2000, 3)
    truth = _pose([0.03, 0.02, -0.04], [0.004, 0.0, 0.006])
    scan = model[:, :600]
    outliers = torch.full((1, 60, 3), 0.5, dtype=torch.float64)  # half a metre away
    source = transform_points(se3_inverse(truth), torch.cat([scan, outliers], dim=1))
    H = icp(source, model, torch.eye(4, dtype=torch.float64)[None], iters=50, max_dist=0.05)
    assert rotation_error_deg(H, truth).item() < 0.05


def test_icp_keeps_a_pose_it_cannot_match_and_refuses_bad_input():
    model = _ellipsoid(500, 4)
    far = _pose([0.0, 0.0, 0.0], [5.0, 0.0, 0.0])  # every match beyond the gate
    H = icp(model[:, :100], model, far, iters=5, max_dist=0.1)
    torch.testing.assert_close(H, far)
    with pytest.raises(ValueError, match="'H' must be"):
        icp(model[:, :100], model, torch.eye(4), iters=1)
    with pytest.raises(ValueError, match="max_dist"):
        icp(model[:, :100], model, far, max_dist=0.0)


def test_model_normals_are_unit_and_normal_to_a_plane():
    g = torch.Generator().manual_seed(5)
    plane = torch.cat([torch.rand(1, 300, 2, generator=g, dtype=torch.float64),
                       torch.zeros(1, 300, 1, dtype=torch.float64)], dim=-1)
    n = model_normals(plane)
    torch.testing.assert_close(n.abs()[..., 2], torch.ones(1, 300, dtype=torch.float64))
