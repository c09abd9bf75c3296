"""The graders of notebooks 00 and 08 accept from-scratch answers, refuse the library's own
functions and reject wrong ones."""

import numpy as np
import torch

from minireg import frames, lie
from minireg.data import bop_format
from minireg.data.pair_clouds import backproject, gt_box_crop
from minireg.exercises import ex00_setup, ex08_bop
from minireg.exercises.selftest import refuses as _refuses
from minireg.exercises.selftest import rejects as _rejects
from minireg.frames import cam_T_m2c_to_H0

# --- 00 --------------------------------------------------------------------------------------

def _pose_via_library(R_flat, t_mm):
    return torch.from_numpy(np.stack([bop_format.pose_from_bop(r, t) for r, t in
                                      zip(R_flat.numpy(), t_mm.numpy())]))


def _pose_by_hand(R_flat, t_mm):
    T = torch.eye(4, dtype=R_flat.dtype).repeat(len(R_flat), 1, 1)
    T[:, :3, :3] = R_flat.reshape(-1, 3, 3)
    T[:, :3, 3] = t_mm / 1000
    return T


def test_ex00_refuses_the_library(capsys):
    _refuses(ex00_setup.check_pose_from_bop, _pose_via_library,
             "minireg.data.bop_format.pose_from_bop", capsys)
    _refuses(ex00_setup.check_H0_from_cam_pose, cam_T_m2c_to_H0,
             "minireg.frames.cam_T_m2c_to_H0", capsys)
    _refuses(ex00_setup.check_H0_from_cam_pose, lambda T, c: frames.cam_T_m2c_to_H0(T, c),
             "minireg.frames.cam_T_m2c_to_H0", capsys)
    _refuses(ex00_setup.check_H0_from_cam_pose,
             lambda T, c: lie.se3_inverse(T) @ frames._offset(c, T.dtype, T.device),
             "minireg.frames._offset", capsys)
    _refuses(ex00_setup.check_H0_from_cam_pose,  # any function of minireg.frames is refused
             lambda T, c: lie.se3_inverse(frames.H0_to_cam_T_m2c(lie.se3_inverse(T), c)),
             "minireg.frames.H0_to_cam_T_m2c", capsys)


def test_ex00_accepts_from_scratch_and_rejects_wrong(capsys):
    assert ex00_setup.check_pose_from_bop(_pose_by_hand)

    def by_hand(T, c):  # H0 = [[R^T, R^T (c - t)], [0, 1]]
        R, t = T[:, :3, :3], T[:, :3, 3]
        H = torch.eye(4, dtype=T.dtype).repeat(len(T), 1, 1)
        H[:, :3, :3] = R.transpose(1, 2)
        H[:, :3, 3] = (R.transpose(1, 2) @ (c - t)[..., None])[..., 0]
        return H

    assert ex00_setup.check_H0_from_cam_pose(by_hand)
    capsys.readouterr()

    def column_major(R_flat, t_mm):
        T = _pose_by_hand(R_flat, t_mm)
        T[:, :3, :3] = T[:, :3, :3].transpose(1, 2)
        return T

    assert "row by row" in _rejects(ex00_setup.check_pose_from_bop, column_major, capsys)
    assert "millimetres" in _rejects(ex00_setup.check_pose_from_bop,
                                     lambda R, t: _pose_by_hand(R, t * 1000), capsys)
    _rejects(ex00_setup.check_pose_from_bop, lambda R, t: _pose_by_hand(R, t)[:, :3], capsys)
    _rejects(ex00_setup.check_H0_from_cam_pose, lambda T, c: lie.se3_inverse(T), capsys)  # no centroid
    _rejects(ex00_setup.check_H0_from_cam_pose, lambda T, c: T, capsys)


# --- 07 --------------------------------------------------------------------------------------

def _project(points, K):
    uvw = points @ K.T
    return uvw[:, :2] / uvw[:, 2:]


def _crop(points, cam_T_m2c, bounds, scale=1.0):
    R, t = cam_T_m2c[:3, :3], cam_T_m2c[:3, 3]
    p_model = (points - t) @ R  # rows: R^T (p - t)
    return ((p_model - bounds.mean(0)).abs() <= scale * (bounds[1] - bounds[0])).all(-1)


def test_ex08_refuses_the_library(capsys):
    def via_library(p, T, b):  # the library returns the kept points: find them among the inputs
        kept = torch.from_numpy(gt_box_crop(p.numpy(), T.numpy(), b.numpy()))
        return (p[:, None] == kept[None]).all(-1).any(-1)

    _refuses(ex08_bop.check_gt_box_crop, via_library, "minireg.data.pair_clouds.gt_box_crop",
             capsys)


def test_ex08_accepts_from_scratch_and_rejects_wrong(capsys):
    """8.1 has no library function to refuse: minireg only back-projects."""
    assert ex08_bop.check_project_points(_project)
    assert ex08_bop.check_gt_box_crop(_crop)
    assert ex08_bop.check_gt_box_crop(  # via minireg's inverse and transform_points
        lambda p, T, b: (lie.transform_points(lie.se3_inverse(T), p) - b.mean(0)).abs()
        .le(b[1] - b[0]).all(-1))
    capsys.readouterr()

    def swapped_uv(points, K):
        return _project(points, K).flip(-1)

    def swapped_focal(points, K):
        K = K.clone()
        K[0, 0], K[1, 1] = K[1, 1].item(), K[0, 0].item()
        return _project(points, K)

    _rejects(ex08_bop.check_project_points, swapped_uv, capsys)
    _rejects(ex08_bop.check_project_points, swapped_focal, capsys)
    _rejects(ex08_bop.check_project_points, lambda p, K: p[:, :2] @ K[:2, :2].T + K[:2, 2], capsys)

    def not_inflated(p, T, b):
        return _crop(p, T, b, scale=0.5)

    def forward_pose(p, T, b):  # R p + t instead of R^T (p - t)
        return (lie.transform_points(T, p) - b.mean(0)).abs().le(b[1] - b[0]).all(-1)

    assert "inverse pose" in _rejects(ex08_bop.check_gt_box_crop, not_inflated, capsys)
    _rejects(ex08_bop.check_gt_box_crop, forward_pose, capsys)
    _rejects(ex08_bop.check_gt_box_crop, lambda p, T, b: _crop(p, T, b).float(), capsys)


def test_ex08_reference_matches_backproject_round_trip():
    rng = np.random.default_rng(0)
    depth, mask = rng.uniform(300, 900, (20, 30)), rng.random((20, 30)) < 0.5
    K = np.array(ex08_bop.K_TUDL)
    uv = _project(torch.from_numpy(backproject(depth, mask, K)), torch.from_numpy(K))
    v, u = np.nonzero(mask)
    np.testing.assert_allclose(uv.numpy(), np.stack([u, v], 1), atol=1e-9)
