"""Graders for notebook 00 (setup and a tour of the data): the two pose conventions.

* 0.1 :func:`check_pose_from_bop`: BOP's ``cam_R_m2c`` (row-major) and ``cam_t_m2c`` (mm) as one
  ``(4, 4)`` transform in metres.
* 0.2 :func:`check_H0_from_cam_pose`: ``H0 = T_model_from_source`` from ``cam_T_m2c`` and the
  centroid of the source scan.
"""

import numpy as np
import torch

from .. import lie
from ..data import bop_format
from ..frames import cam_T_m2c_to_H0
from ..lie_sampling import random_so3
from . import call_student, check, check_close, fresh_seed, grader

# "without minireg.frames": the functions that module defines (not the lie ones it imports)
_FRAMES = ("minireg.frames.cam_T_m2c_to_H0", "minireg.frames.H0_to_cam_T_m2c",
           "minireg.frames._offset")
_BOP = ("minireg.data.bop_format.pose_from_bop", "minireg.data.bop_format.rotation_from_bop",
        "minireg.data.bop_format.pose_and_deviation_from_bop")


def _bop_poses(g, B=16):
    """Random BOP annotations: ``cam_R_m2c (B, 9)`` row-major and ``cam_t_m2c (B, 3)`` mm."""
    R = random_so3(B, generator=g, dtype=torch.float64)
    t_mm = torch.randn(B, 3, generator=g, dtype=torch.float64) * torch.tensor([100.0, 80.0, 50.0])
    t_mm[:, 2] += 800.0  # in front of the camera
    return R.reshape(B, 9), t_mm


def _poses(R_flat, t_mm):
    """The library's ``cam_T_m2c`` ``(B, 4, 4)`` for each annotation."""
    return torch.from_numpy(np.stack([bop_format.pose_from_bop(r, t) for r, t in
                                      zip(R_flat.numpy(), t_mm.numpy())]))


@grader("0.1 pose_from_bop", forbid=_BOP)
def check_pose_from_bop(student_fn, label, seed):
    """Grade ``student_fn(cam_R_m2c (B, 9), cam_t_m2c (B, 3) mm) -> cam_T_m2c (B, 4, 4) metres``."""
    R_flat, t_mm = _bop_poses(torch.Generator().manual_seed(seed))
    got = call_student(student_fn, R_flat, t_mm)
    ref = _poses(R_flat, t_mm)
    if isinstance(got, torch.Tensor) and got.shape == ref.shape:
        check_close(f"{label} rotation block", got[:, :3, :3], ref[:, :3, :3],
                    "cam_R_m2c lists the matrix row by row", atol=1e-10, rtol=0)
        check_close(f"{label} translation [m]", got[:, :3, 3], ref[:, :3, 3],
                    "cam_t_m2c is in millimetres; minireg works in metres", atol=1e-10, rtol=0)
    check_close(f"{label} whole matrix", got, ref,
                "a rigid transform's last row is (0, 0, 0, 1)", atol=1e-10, rtol=0)


def _scan_inputs(g, B=16):
    """``cam_T_m2c (B, 4, 4)`` and the centroid ``(B, 3)`` of a scan near each object's origin."""
    cam_T_m2c = _poses(*_bop_poses(g, B))
    offset = 0.02 * torch.randn(B, 3, generator=g, dtype=torch.float64)  # model frame
    return cam_T_m2c, lie.transform_points(cam_T_m2c, offset[:, None])[:, 0]


def _model_cloud(cam_T_m2c, centroid, g, n=50):
    """Model points ``(B, n, 3)`` whose camera-frame centroid is ``centroid``: drawn after the
    call, so that the student's function never saw them."""
    model = 0.05 * torch.randn(len(cam_T_m2c), n, 3, generator=g, dtype=torch.float64)
    R, t = cam_T_m2c[:, :3, :3], cam_T_m2c[:, :3, 3]
    mean = ((centroid - t)[:, None] @ R)[:, 0]  # R^T (c - t), the centroid in the model frame
    return model - model.mean(1, keepdim=True) + mean[:, None]


@grader("0.2 H0_from_cam_pose", forbid=_FRAMES)
def check_H0_from_cam_pose(student_fn, label, seed):
    """Grade ``student_fn(cam_T_m2c (B, 4, 4), source_centroid (B, 3)) -> H0 (B, 4, 4)``."""
    cam_T_m2c, centroid = _scan_inputs(torch.Generator().manual_seed(seed))
    got = call_student(student_fn, cam_T_m2c, centroid)
    check_close(f"{label} matrix", got, cam_T_m2c_to_H0(cam_T_m2c, centroid),
                "H0 undoes cam_T_m2c after putting the centroid back", atol=1e-10, rtol=0)
    model = _model_cloud(cam_T_m2c, centroid, torch.Generator().manual_seed(fresh_seed()))
    p_cam = lie.transform_points(cam_T_m2c, model)  # a scan, in the camera frame
    moved = lie.transform_points(got.to(torch.float64), p_cam - centroid[:, None])
    check(f"{label} H0 maps the centred scan onto the model",
          torch.allclose(moved, model, atol=1e-10),
          "transform_points(H0, p_cam - centroid) should give the model points")
