"""Registration pairs ``(source, model, H0)`` from a BOP dataset, one per annotated instance.

* source: depth pixels inside ``mask_visib`` (value > 0), back-projected with ``cam_K``, in metres;
  points farther than ``outlier_factor * diameter`` from the median depth are dropped; the cloud is
  centred on its mean (``source_centroid``, camera frame) and ``n_source`` points are drawn with a
  seeded generator (with replacement only when fewer remain; counted in the report).
* model: ``n_model`` points on the mesh surface (``trimesh.sample.sample_surface``, seeded), metres.
* ``H0 = cam_T_m2c_to_H0(cam_T_m2c, source_centroid)`` (``T_model_from_source``).

Splits follow the paper's pipeline: test = the BOP'19 targets; training (``targets=None``) = every
annotated instance with ``visib_fract >= min_visib_fract`` and ``>= min_valid_px`` valid pixels.
Nothing is dropped silently: :class:`PairReport` counts every skipped or filtered instance by reason.
Results are cached in an ``.npz`` keyed by a hash of every parameter and the size, mtime and mode of
every input file (annotations, cameras, depth and mask PNGs, models): editing, deleting or restoring
one rebuilds. A corrupt cache file is reported in one warning, deleted and rebuilt.

The builder lives here; import its pieces from their own modules: :mod:`.pair_config`
(``PairConfig``, ``PairReport``, ``PairSet``), :mod:`.pair_clouds` (``backproject``,
``gt_box_crop``, model sampling) and :mod:`.pair_cache` (``CACHE_VERSION``, the cache key and file).
"""

from dataclasses import dataclass

import numpy as np
from tqdm.auto import tqdm

from . import bop, bop_format
from .pair_cache import (
    cache_file,
    cache_params,
    input_fingerprint,
    load_cache,
    save_cache,
    to_arrays,
    to_samples,
)
from .pair_clouds import ModelClouds, draw_source, source_cloud
from .pair_config import PairConfig, PairReport, PairSet

__all__ = ["build_pairs"]


def _targets_by_scene(path, scene_ids, report):
    """The targets of ``path`` (in ``scene_ids`` if given) by scene id, each ``(scene, image,
    object)`` once; a duplicate or a target with a bad ``inst_count`` is counted as skipped (once
    per entry) instead."""
    by_scene, seen = {}, {}
    for i, tg in enumerate(bop.read_targets(path)):
        key = (tg.scene_id, tg.im_id, tg.obj_id)
        where = f"{path} target {i}: scene {key[0]} image {key[1]} obj {key[2]}"
        if scene_ids and tg.scene_id not in scene_ids:
            continue
        if tg.problem:
            report.count("bad_target", f"{where}: {tg.problem}")
        elif key in seen:
            report.count("duplicate_target", f"{where} (inst_count {tg.inst_count}) repeats target "
                         f"{seen[key][0]} (inst_count {seen[key][1]}), which is used")
        else:
            seen[key] = (i, tg.inst_count)
            by_scene.setdefault(tg.scene_id, []).append(tg)
    return by_scene


def _instances(paths, split, scene_ids, targets, obj_ids, report):
    """Yield ``(scene, im_id, [GtInstance])`` per image, applying the target list if given."""
    by_scene = None
    if targets:
        by_scene = _targets_by_scene(paths.root / targets, scene_ids, report)
        scene_ids = [s for s in scene_ids if s in by_scene] if scene_ids else sorted(by_scene)
    for s in scene_ids:
        scene = bop.read_scene(paths, split, s, need_info=not targets)
        if by_scene is None:
            for im_id in sorted(scene.gt):
                yield scene, im_id, scene.gt[im_id]
            continue
        if not scene.has_info:
            report.note("no_scene_gt_info", f"{paths.scene_dir(split, s) / 'scene_gt_info.json'} "
                        "missing: visib_fract is NaN, instances taken in scene_gt order")
        chosen = {}
        for tg in by_scene[s]:
            where = f"scene {s} image {tg.im_id} obj {tg.obj_id}"
            if obj_ids is not None and tg.obj_id not in obj_ids:
                report.count("obj_id_not_selected", where, filtered=True)
                continue
            cand = [g for g in scene.gt.get(tg.im_id, []) if g.obj_id == tg.obj_id]
            cand.sort(key=lambda g: -(g.visib_fract or 0.0))  # most visible first
            if tg.inst_count > len(cand):
                report.count("target_without_gt", where, n=tg.inst_count - len(cand))
            chosen.setdefault(tg.im_id, []).extend(cand[:tg.inst_count])
        for im_id in sorted(chosen):
            yield scene, im_id, sorted(chosen[im_id], key=lambda g: g.inst_id)


def _usable(g, where, models, obj_ids, p, report):
    """Apply the training filters and model checks to one instance (counting any exclusion)."""
    if p["targets"] is None:
        if obj_ids is not None and g.obj_id not in obj_ids:
            report.count("obj_id_not_selected", where, filtered=True)
            return False
        if g.visib_fract is not None and g.visib_fract < p["min_visib_fract"]:
            report.count("low_visib_fract", where, filtered=True)
            return False
    problem = models.problem(g.obj_id)
    if problem:
        report.count(problem[0], f"{where}: {problem[1]}")
    return problem is None


@dataclass
class _Row:
    source: np.ndarray  # (N, 3) float32, centred
    centroid: np.ndarray  # (3,) camera frame, metres
    gt: bop.GtInstance
    scene_id: int
    im_id: int
    n_points: int  # cleaned points before sampling


def _image_rows(paths, scene, im_id, todo, models, p, report):
    """Pairs of one image's selected instances ``todo = [(GtInstance, where), ...]``."""
    s, split = scene.scene_id, p["split"]
    if im_id in scene.camera_errors:
        for _, where in todo:
            report.count("bad_intrinsics", f"{where}: {scene.camera_errors[im_id]}")
        return []
    K, depth_scale = scene.cameras[im_id]
    try:
        depth = bop_format.read_depth_mm(paths.depth(split, s, im_id), depth_scale)
    except bop_format.BopFormatError as e:
        reason = "missing_depth" if isinstance(e, bop_format.BopMissingFile) else "bad_depth"
        for _, where in todo:
            report.count(reason, f"{where}: {e}")
        return []
    rows = []
    for g, where in todo:
        try:
            mask = bop_format.read_mask(paths.mask(split, s, im_id, g.inst_id))
        except bop_format.BopFormatError as e:
            missing = isinstance(e, bop_format.BopMissingFile)
            report.count("missing_mask" if missing else "bad_mask", f"{where}: {e}")
            continue
        pts = source_cloud(depth, mask, K, g, models, p, report)
        if isinstance(pts, str):
            reason, _, detail = pts.partition(": ")
            report.count(reason, f"{where}: {detail}" if detail else where,
                         filtered=reason == "few_valid_pixels")
            continue
        source, centroid = draw_source(pts, p, (s, im_id, g.inst_id), report)
        rows.append(_Row(source, centroid, g, s, im_id, len(pts)))
    return rows


def _build(paths, p, progress):
    report, models, rows = PairReport(), ModelClouds(paths, p), []
    obj_ids = set(p["obj_ids"]) if p["obj_ids"] is not None else None
    scene_ids = p["scene_ids"] or (None if p["targets"] else bop.list_scene_ids(paths, p["split"]))
    items = _instances(paths, p["split"], scene_ids, p["targets"], obj_ids, report)
    for scene, im_id, insts in tqdm(items, desc="pairs", disable=not progress):
        todo = []
        for g in insts:
            where = (f"{p['split']} scene {scene.scene_id} image {im_id} instance {g.inst_id} "
                     f"(obj {g.obj_id})")
            report.rotation(g.rot_deviation, where)
            if _usable(g, where, models, obj_ids, p, report):
                todo.append((g, where))
        if todo:
            rows += _image_rows(paths, scene, im_id, todo, models, p, report)
    report.n_kept = len(rows)
    return rows, models, report


def build_pairs(root, split="test", targets="test_targets_bop19.json", config=None, *,
                models_dir=None, cache=True, cache_dir=None, progress=False, **overrides):
    """Build registration pairs from a BOP dataset (see the module docstring).

    Args:
        root: BOP dataset folder (``.../tudl``); ``split`` a folder in it (``test``, ``train_real``).
        targets: target list file in ``root`` (test); ``None`` = every annotated instance (training,
            with the ``min_visib_fract`` / ``min_valid_px`` filters).
        config: :class:`PairConfig` (default: its defaults).
        models_dir: default ``root/models`` (for ``lmo``: ``../lm/models`` if it has none).
        cache: read/write ``root/minireg_cache/pairs_{split}_{hash}.npz`` (or ``cache_dir``); the
            hash covers the settings and the size / mtime / mode of every input file. A cache
            file that cannot be loaded is named in one warning, deleted and rebuilt.
        progress: show a progress bar.
        **overrides: :class:`PairConfig` fields replacing those of ``config`` (e.g.
            ``n_source=256, min_points=16``). ``gt_crop=True`` is a GROUND-TRUTH LEAK (it uses the
            annotated pose to clean the test input); off by default.
    Returns:
        :class:`PairSet` with ``.samples`` (sample dicts, float32 tensors; plus ``inst_id``,
        ``n_points`` cleaned points before sampling, ``model_diameter`` metres, ``symmetric``)
        and ``.report`` (:class:`PairReport`).
    Raises:
        TypeError: ``config`` is not a :class:`PairConfig`, or an override names no field.
    """
    config = PairConfig.build(config, **overrides)
    paths = bop.BopPaths.from_root(root, models_dir)
    p = cache_params(paths.root, split, targets, models_dir=str(paths.models_dir), **config.key())
    path = None
    if cache:
        ids = p["scene_ids"] or (bop.list_scene_ids(paths, split) if paths.split_dir(split).is_dir()
                                 else [])
        path = cache_file(paths, p, input_fingerprint(paths, split, ids, targets), cache_dir)
        cached = load_cache(path) if path.exists() else None
        if cached is not None:
            return PairSet(*cached, p, path, from_cache=True)
    rows, models, report = _build(paths, p, progress)
    arrays = to_arrays(rows, models)
    if path is not None:
        save_cache(path, arrays, report)
    return PairSet(to_samples(arrays), report, p, path, from_cache=False)
