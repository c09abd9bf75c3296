"""Graders for notebook 08 (BOP data: from depth images to registration pairs).

* 8.1 :func:`check_project_points`: the pinhole projection, the inverse of back-projection.
* 8.2 :func:`check_gt_box_crop`: the reference code's crop to the ground-truth box (the leak).
"""

import numpy as np
import torch

from .. import lie
from ..data.pair_clouds import backproject, gt_box_crop
from ..lie_sampling import random_se3
from . import call_student, check, check_close, grader

K_TUDL = ((515.0, 0.0, 321.566), (0.0, 515.0, 214.08), (0.0, 0.0, 1.0))
K_LM = ((572.4114, 0.0, 325.2611), (0.0, 573.57043, 242.04899), (0.0, 0.0, 1.0))


def _project(points, K):
    return points[:, :2] / points[:, 2:] * K.diagonal()[:2] + K[:2, 2]  # u = fx x / z + cx


@grader("8.1 project_points")
def check_project_points(student_fn, label, seed):
    """Grade ``student_fn(points (P, 3) camera frame metres, K (3, 3)) -> uv (P, 2)`` pixels."""
    g = torch.Generator().manual_seed(seed)
    for name, K in (("TUD-L camera", K_TUDL), ("LM camera (fx != fy)", K_LM)):
        K = torch.tensor(K, dtype=torch.float64)
        pts = torch.rand(64, 3, generator=g, dtype=torch.float64) * torch.tensor([0.6, 0.4, 0.8])
        pts += torch.tensor([-0.3, -0.2, 0.4])
        got = call_student(student_fn, pts, K)
        check_close(f"{label} {name}", got, _project(pts, K),
                    "divide by depth first, then scale by (fx, fy) and shift by (cx, cy); "
                    "columns are (u, v) = (column, row)", atol=1e-8, rtol=0)
    # round trip: pixels -> depth -> back-projected points -> the same pixels
    K = torch.tensor(K_LM, dtype=torch.float64)
    pts = _backprojected_pixels(seed)
    got = call_student(student_fn, pts, K)
    check(f"{label} whole pixels for back-projected pixels",
          isinstance(got, torch.Tensor) and got.shape == (len(pts), 2)
          and bool(((got - got.round()).abs() < 1e-6).all()),
          "these points were back-projected from pixel centres (u, v) = (column, row): projecting "
          "them must give whole numbers")
    rays = torch.cat([got.to(torch.float64), torch.ones(len(pts), 1, dtype=torch.float64)], 1)
    check_close(f"{label} undoes minireg.data.pair_clouds.backproject",
                rays @ torch.linalg.inv(K).T * pts[:, 2:], pts,
                "back-projecting your pixels with the points' depths should give the points again",
                atol=1e-9, rtol=0)


def _backprojected_pixels(seed):
    """Camera points ``(P, 3)`` back-projected from random pixels of a random depth image (LM)."""
    rng = np.random.default_rng(seed)
    depth = rng.uniform(400.0, 1200.0, (48, 64))
    mask = rng.random((48, 64)) < 0.2
    return torch.from_numpy(backproject(depth, mask, np.array(K_LM)))


def _crop_cases(g):
    """Poses and object boxes, with points spread over a box three times the object's size."""
    cases = []
    for size in ((0.16, 0.10, 0.06), (0.05, 0.20, 0.12)):
        size = torch.tensor(size, dtype=torch.float64)
        lo = -0.5 * size + 0.02 * torch.randn(3, generator=g, dtype=torch.float64)  # off-centre box
        bounds = torch.stack([lo, lo + size])
        cam_T_m2c = random_se3(1, trans_scale=0.1, generator=g, dtype=torch.float64)[0]
        cam_T_m2c[2, 3] += 0.8
        centre = bounds.mean(0)
        p_model = centre + 3 * size * (torch.rand(500, 3, generator=g, dtype=torch.float64) - 0.5)
        cases.append((lie.transform_points(cam_T_m2c, p_model), cam_T_m2c, bounds))
    return cases


@grader("8.2 gt_box_crop", forbid=("minireg.data.pair_clouds.gt_box_crop",))
def check_gt_box_crop(student_fn, label, seed):
    """Grade ``student_fn(points (P, 3) camera metres, cam_T_m2c (4, 4), bounds (2, 3)) -> keep (P,)``.

    ``bounds`` holds the model-frame box's min and max corners (metres); ``keep`` is a bool mask of
    the points inside the box inflated 2x about its centre.
    """
    for i, (pts, cam_T_m2c, bounds) in enumerate(_crop_cases(torch.Generator().manual_seed(seed))):
        keep = call_student(student_fn, pts, cam_T_m2c, bounds)
        name = f"{label} object {i + 1}"
        check(f"{name} type", isinstance(keep, torch.Tensor) and keep.dtype == torch.bool
              and tuple(keep.shape) == (len(pts),), f"return a bool tensor of shape ({len(pts)},)")
        ref = gt_box_crop(pts.numpy(), cam_T_m2c.numpy(), bounds.numpy())
        got = pts[keep].numpy()
        same = got.shape == ref.shape and np.array_equal(got, ref)
        check(name, same, f"{len(got)} points kept, the reference keeps a different set; move the "
              "points into the model frame with the inverse pose, then compare with a box twice "
              "the object's size around the box centre")
