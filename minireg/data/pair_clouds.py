"""One annotated instance's clouds: the source from depth + mask, the model from the mesh.

* source: the valid ``mask_visib`` pixels back-projected (:func:`backproject`, metres), depth
  outliers dropped (``|z - median z| > outlier_factor * diameter``), optionally cropped to the
  ground-truth box (:func:`gt_box_crop`: a ground-truth leak, off by default), then ``n_source``
  points drawn with a generator seeded by ``(seed, scene, image, instance)`` (with replacement
  only when fewer remain) and centred on their mean.
* model: ``n_model`` surface points per object, sampled once (``trimesh.sample.sample_surface``
  seeded by ``(seed, obj_id)``), metres.

``p`` is the parameter dict of :func:`~minireg.data.pairs.build_pairs` (its cache-key dict);
``report`` its :class:`~minireg.data.pair_config.PairReport`. Import ``backproject`` and
``gt_box_crop`` from here.
"""

import numpy as np
import trimesh

from . import bop_format


def backproject(depth_mm, pixel_mask, K):
    """Pixels ``(H, W)`` of ``pixel_mask`` -> camera points ``(P, 3)`` metres: ``z K^-1 [u, v, 1]``."""
    v, u = np.nonzero(pixel_mask)
    z = depth_mm[v, u] * bop_format.MM
    rays = np.stack([u, v, np.ones_like(u)], axis=1).astype(np.float64) @ np.linalg.inv(K).T
    return rays * z[:, None]


def gt_box_crop(points, cam_T_m2c, bounds):
    """Keep points inside the ground-truth 3D box inflated 2x (the reference code's crop).

    WARNING: a ground-truth leak. It uses the annotated pose to remove clutter, which a real
    system cannot do at test time; only for reproducing the reference implementation.
    """
    R, t = cam_T_m2c[:3, :3], cam_T_m2c[:3, 3]
    p_model = (points - t) @ R  # rows: R^T (p - t)
    centre, half = bounds.mean(0), (bounds[1] - bounds[0])  # half-size of the 2x box = full size
    return points[np.all(np.abs(p_model - centre) <= half, axis=1)]


class ModelClouds:
    """Model clouds sampled once per object; a broken model is remembered as its error."""

    def __init__(self, paths, p):
        self.paths, self.p, self.points, self.bounds, self.errors = paths, p, {}, {}, {}
        self.infos = bop_format.read_models_info(paths.models_dir)

    def problem(self, obj_id):
        if obj_id not in self.infos:
            return "no_model_info", f"object {obj_id} not in {self.paths.models_dir}"
        if obj_id not in self.points and obj_id not in self.errors:
            try:
                mesh = bop_format.load_model_mesh(self.paths.model(obj_id))
            except bop_format.BopFormatError as e:
                self.errors[obj_id] = str(e)
            else:
                pts, _ = trimesh.sample.sample_surface(mesh, self.p["n_model"],
                                                       seed=[self.p["seed"], obj_id])
                self.points[obj_id] = (pts * bop_format.MM).astype(np.float32)
                self.bounds[obj_id] = mesh.bounds * bop_format.MM
        return ("bad_model", self.errors[obj_id]) if obj_id in self.errors else None


def source_cloud(depth, mask, K, g, models, p, report):
    """One instance's cleaned camera-frame cloud ``(P, 3)``, or a skip reason string."""
    if mask.shape != depth.shape:
        return f"size_mismatch: mask {mask.shape} vs depth {depth.shape}"
    if not mask.any():
        return "empty_mask"
    valid = mask & (depth > 0)
    if p["targets"] is None and valid.sum() < p["min_valid_px"]:
        return "few_valid_pixels"
    pts = backproject(depth, valid, K)
    if len(pts):
        # a point of the object is within one diameter of any other: factor 1 keeps them all
        lim = p["outlier_factor"] * models.infos[g.obj_id].diameter
        keep = np.abs(pts[:, 2] - np.median(pts[:, 2])) <= lim
        report.n_outlier_points += int((~keep).sum())
        pts = pts[keep]
    if p["gt_crop"]:
        pts = gt_box_crop(pts, g.cam_T_m2c, models.bounds[g.obj_id])
    if len(pts) < p["min_points"]:
        return "too_few_points"
    return pts


def draw_source(pts, p, seed_key, report):
    """``n_source`` of the cleaned points ``pts (P, 3)``, centred on their mean.

    Args:
        seed_key: ``(scene_id, im_id, inst_id)``; with ``p["seed"]`` it seeds the draw.
    Returns:
        ``(source (n_source, 3) float32, centroid (3,))``, camera frame, metres. A draw with
        replacement (fewer points than ``n_source``) is counted in ``report.n_resampled``.
    """
    centroid = pts.mean(0)
    rng = np.random.default_rng([p["seed"], *seed_key])
    replace = len(pts) < p["n_source"]
    report.n_resampled += int(replace)
    idx = rng.choice(len(pts), p["n_source"], replace=replace)
    return (pts[idx] - centroid).astype(np.float32), centroid
