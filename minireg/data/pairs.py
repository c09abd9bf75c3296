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
"""

import hashlib
import json
import os
import warnings
import zipfile
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path

import numpy as np
import torch
import trimesh
from tqdm.auto import tqdm

from ..frames import cam_T_m2c_to_H0
from . import bop
from .paths import data_dir

CACHE_VERSION = 3  # 2: H0 after the frames fix (homogeneous 1 in the centroid offset); 3: cam_R_m2c
#                    projected onto SO(3), images, cameras and models in the fingerprint
_N_EXAMPLES = 3
# what a truncated, foreign or stale cache file raises on loading
_CACHE_ERRORS = (OSError, EOFError, ValueError, KeyError, IndexError, TypeError, zipfile.BadZipFile)


@dataclass
class PairReport:
    """Bookkeeping of :func:`build_pairs`. ``skipped``: data problems (reason -> count; a target
    entry that is a duplicate or has a bad ``inst_count`` counts once); ``filtered``: instances
    excluded by a selection rule; ``notes``: facts about kept data (reason -> count, e.g. a missing
    ``scene_gt_info.json`` per scene, rotations projected onto SO(3)); ``examples``: a few ``where``
    strings per reason; ``n_resampled``: sources drawn with replacement; ``n_outlier_points``: points
    dropped; ``max_rot_deviation``: the largest ``||R^T R - I||_F`` of a stored ``cam_R_m2c`` among
    the instances considered, at ``max_rot_deviation_at``."""

    n_kept: int = 0
    skipped: dict = field(default_factory=dict)
    filtered: dict = field(default_factory=dict)
    examples: dict = field(default_factory=dict)
    n_resampled: int = 0
    n_outlier_points: int = 0
    notes: dict = field(default_factory=dict)
    max_rot_deviation: float = 0.0
    max_rot_deviation_at: str = ""

    def count(self, reason, where, filtered=False, n=1, table=None):
        """Add ``n`` to ``reason`` in ``table`` (default: ``filtered`` or ``skipped``)."""
        if table is None:
            table = self.filtered if filtered else self.skipped
        table[reason] = table.get(reason, 0) + n
        ex = self.examples.setdefault(reason, [])
        if len(ex) < _N_EXAMPLES:
            ex.append(str(where))

    def note(self, reason, where):
        self.count(reason, where, table=self.notes)

    def rotation(self, deviation, where):
        """Record one instance's rotation deviation (a note when it was projected onto SO(3))."""
        if deviation > bop.ROT_EXACT:
            self.note("rotation_projected_to_SO3", f"{where}: ||R^T R - I||_F = {deviation:.3g}")
        if deviation > self.max_rot_deviation:
            self.max_rot_deviation, self.max_rot_deviation_at = deviation, str(where)

    def __str__(self):
        head = (f"{self.n_kept} pairs kept; {self.n_resampled} sources drawn with replacement; "
                f"{self.n_outlier_points} outlier points removed")
        lines = [head]
        for title, table in (("skipped", self.skipped), ("filtered", self.filtered),
                             ("note", self.notes)):
            for reason, n in sorted(table.items()):
                lines.append(f"  {title} {reason}: {n}  e.g. {self.examples[reason][0]}")
        if self.max_rot_deviation > bop.ROT_EXACT:
            lines.append(f"  largest cam_R_m2c deviation ||R^T R - I||_F = "
                         f"{self.max_rot_deviation:.3g} at {self.max_rot_deviation_at}")
        return "\n".join(lines)


@dataclass
class PairSet:
    """The result of :func:`build_pairs`: ``samples`` (list of sample dicts) and ``report``.
    Indexable and iterable over the samples."""

    samples: list
    report: PairReport
    params: dict
    cache_path: Path | None = None
    from_cache: bool = False

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, i):
        return self.samples[i]

    def __iter__(self):
        return iter(self.samples)


def backproject(depth_mm, pixel_mask, K):
    """Pixels ``(H, W)`` of ``pixel_mask`` -> camera points ``(P, 3)`` metres: ``z K^-1 [u, v, 1]``."""
    v, u = np.nonzero(pixel_mask)
    z = depth_mm[v, u] * bop.MM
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


def _params(root, split, targets, **kw):
    return {"root": str(root), "split": split, "targets": targets, **kw,
            "version": CACHE_VERSION}


def _stat(path, name=None):
    """``[name, size, mtime_ns, mode]`` of a file, or ``[name, "missing" | "unreadable"]``."""
    name = str(path) if name is None else name
    try:
        st = os.stat(path)
    except OSError as e:
        return [name, "missing" if isinstance(e, FileNotFoundError) else "unreadable"]
    return [name, st.st_size, st.st_mtime_ns, st.st_mode]


def _folder_stats(folder, suffix):
    """``[folder, [_stat of each *suffix file, by name]]``, or ``_stat(folder)`` if unlistable."""
    try:
        names = sorted(e.name for e in os.scandir(folder) if e.name.endswith(suffix))
    except OSError:
        return _stat(folder)
    return [str(folder), [_stat(Path(folder) / n, n) for n in names]]


def _fingerprint(paths, split, scene_ids, targets):
    """What the cache key knows of the input files: stat only (cheap), no contents."""
    out = [_stat(paths.models_dir / "models_info.json"), _folder_stats(paths.models_dir, ".ply")]
    out += [_stat(paths.root / targets)] if targets else []
    for s in scene_ids:
        sdir = paths.scene_dir(split, s)
        out += [_stat(sdir / n) for n in ("scene_gt.json", "scene_gt_info.json", "scene_camera.json")]
        out += [_folder_stats(sdir / sub, ".png") for sub in ("depth", "mask_visib")]
    return out


def _cache_file(paths, params, fingerprint, cache_dir):
    key = hashlib.sha256(json.dumps([params, fingerprint], sort_keys=True).encode()).hexdigest()
    if cache_dir is None:
        cache_dir = paths.root / "minireg_cache"
        if not os.access(paths.root, os.W_OK):
            cache_dir = data_dir() / "cache" / hashlib.sha256(str(paths.root).encode()).hexdigest()[:12]
    return Path(cache_dir) / f"pairs_{params['split']}_{key[:16]}.npz"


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


@dataclass
class _Row:
    source: np.ndarray  # (N, 3) float32, centred
    centroid: np.ndarray  # (3,) camera frame, metres
    gt: bop.GtInstance
    scene_id: int
    im_id: int
    n_points: int  # cleaned points before sampling


class _Models:
    """Model clouds sampled once per object; a broken model is remembered as its error."""

    def __init__(self, paths, p):
        self.paths, self.p, self.points, self.bounds, self.errors = paths, p, {}, {}, {}
        self.infos = bop.read_models_info(paths.models_dir)

    def problem(self, obj_id):
        if obj_id not in self.infos:
            return "no_model_info", f"object {obj_id} not in {self.paths.models_dir}"
        if obj_id not in self.points and obj_id not in self.errors:
            try:
                mesh = bop.load_model_mesh(self.paths.model(obj_id))
            except bop.BopFormatError as e:
                self.errors[obj_id] = str(e)
            else:
                pts, _ = trimesh.sample.sample_surface(mesh, self.p["n_model"],
                                                       seed=[self.p["seed"], obj_id])
                self.points[obj_id] = (pts * bop.MM).astype(np.float32)
                self.bounds[obj_id] = mesh.bounds * bop.MM
        return ("bad_model", self.errors[obj_id]) if obj_id in self.errors else None


def _source(depth, mask, K, g, models, p, report):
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


def _image_rows(paths, scene, im_id, todo, models, p, report):
    """Pairs of one image's selected instances ``todo = [(GtInstance, where), ...]``."""
    s, split = scene.scene_id, p["split"]
    if im_id in scene.camera_errors:
        for _, where in todo:
            report.count("bad_intrinsics", f"{where}: {scene.camera_errors[im_id]}")
        return []
    K, depth_scale = scene.cameras[im_id]
    try:
        depth = bop.read_depth_mm(paths.depth(split, s, im_id), depth_scale)
    except bop.BopFormatError as e:
        reason = "missing_depth" if isinstance(e, bop.BopMissingFile) else "bad_depth"
        for _, where in todo:
            report.count(reason, f"{where}: {e}")
        return []
    rows = []
    for g, where in todo:
        try:
            mask = bop.read_mask(paths.mask(split, s, im_id, g.inst_id))
        except bop.BopFormatError as e:
            report.count("missing_mask" if isinstance(e, bop.BopMissingFile) else "bad_mask",
                         f"{where}: {e}")
            continue
        pts = _source(depth, mask, K, g, models, p, report)
        if isinstance(pts, str):
            reason, _, detail = pts.partition(": ")
            report.count(reason, f"{where}: {detail}" if detail else where,
                         filtered=reason == "few_valid_pixels")
            continue
        centroid = pts.mean(0)
        rng = np.random.default_rng([p["seed"], s, im_id, g.inst_id])
        replace = len(pts) < p["n_source"]
        report.n_resampled += int(replace)
        idx = rng.choice(len(pts), p["n_source"], replace=replace)
        rows.append(_Row((pts[idx] - centroid).astype(np.float32), centroid, g, s, im_id, len(pts)))
    return rows


def _build(paths, p, progress):
    report, models, rows = PairReport(), _Models(paths, p), []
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


def _to_arrays(rows, models):
    used = sorted({r.gt.obj_id for r in rows})
    n = len(rows)
    return {
        "source": np.stack([r.source for r in rows]) if n else np.zeros((0, 0, 3), np.float32),
        "centroid": np.array([r.centroid for r in rows]).reshape(n, 3),
        "cam_T_m2c": np.array([r.gt.cam_T_m2c for r in rows]).reshape(n, 4, 4),
        "obj_id": np.array([r.gt.obj_id for r in rows], np.int64),
        "inst_id": np.array([r.gt.inst_id for r in rows], np.int64),
        "scene_id": np.array([r.scene_id for r in rows], np.int64),
        "im_id": np.array([r.im_id for r in rows], np.int64),
        "n_points": np.array([r.n_points for r in rows], np.int64),
        "visib_fract": np.array([np.nan if r.gt.visib_fract is None else r.gt.visib_fract
                                 for r in rows], np.float64),
        "model_obj_ids": np.array(used, np.int64),
        "models": (np.stack([models.points[o] for o in used]) if used
                   else np.zeros((0, 0, 3), np.float32)),
        "diameter": np.array([models.infos[o].diameter for o in used], np.float64),
        "symmetric": np.array([models.infos[o].symmetric for o in used], bool),
    }


def _to_samples(a):
    H0 = cam_T_m2c_to_H0(torch.from_numpy(a["cam_T_m2c"]), torch.from_numpy(a["centroid"]))
    model_of = {int(o): (torch.from_numpy(a["models"][j]), float(a["diameter"][j]),
                         bool(a["symmetric"][j])) for j, o in enumerate(a["model_obj_ids"])}
    samples = []
    for i in range(len(a["obj_id"])):
        model, diameter, symmetric = model_of[int(a["obj_id"][i])]
        samples.append({
            "source": torch.from_numpy(a["source"][i]), "model": model,
            "H0": H0[i].float(), "cam_T_m2c": torch.from_numpy(a["cam_T_m2c"][i]).float(),
            "source_centroid": torch.from_numpy(a["centroid"][i]).float(),
            "obj_id": int(a["obj_id"][i]), "scene_id": int(a["scene_id"][i]),
            "im_id": int(a["im_id"][i]), "inst_id": int(a["inst_id"][i]),
            "visib_fract": float(a["visib_fract"][i]), "n_points": int(a["n_points"][i]),
            "model_diameter": diameter, "symmetric": symmetric})
    return samples


def _load_cache(path):
    """``(samples, report)`` of a cache file, or ``None`` after one warning (and deleting the file)
    if it cannot be read back."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        report = PairReport(**json.loads(str(arrays.pop("report"))))
        return _to_samples(arrays), report
    except _CACHE_ERRORS as e:
        warnings.warn(f"corrupt pair cache {path} ({type(e).__name__}: {e}); deleted, rebuilding",
                      stacklevel=3)
        path.unlink(missing_ok=True)
        return None


@dataclass(frozen=True)
class PairConfig:
    """How :func:`build_pairs` turns annotated instances into pairs (every field is in the cache key).

    Attributes:
        n_source, n_model: N source and M model points.
        seed: drives every random choice.
        obj_ids, scene_ids: optional selections (any iterable of ints; stored sorted as tuples).
        min_points: fewer cleaned source points -> skipped.
        min_visib_fract, min_valid_px: training filters (``targets=None``): visible fraction and
            valid depth pixels in ``mask_visib``.
        outlier_factor: drop points with ``|z - median z| > outlier_factor * diameter``.
        gt_crop: the reference code's crop to the ground-truth box inflated 2x. Off by default:
            it is a GROUND-TRUTH LEAK (it uses the annotated pose to clean the test input).
    """

    n_source: int = 512
    n_model: int = 1024
    seed: int = 0
    obj_ids: tuple | None = None
    scene_ids: tuple | None = None
    min_points: int = 32
    min_visib_fract: float = 0.5
    min_valid_px: int = 100
    outlier_factor: float = 1.0
    gt_crop: bool = False

    def __post_init__(self):
        for name in ("obj_ids", "scene_ids"):
            ids = getattr(self, name)
            object.__setattr__(self, name, tuple(sorted(ids)) if ids else None)

    @classmethod
    def build(cls, config=None, **overrides):
        """``config`` (default: the defaults) with ``overrides`` replaced.

        Raises:
            TypeError: ``config`` is not a ``PairConfig``, or an override names no field.
        """
        if config is None:
            config = cls()
        elif not isinstance(config, cls):
            raise TypeError(f"build_pairs: config must be a PairConfig or None, got "
                            f"{type(config).__name__} ({config!r}); pass settings by keyword")
        unknown = sorted(set(overrides) - {f.name for f in fields(cls)})
        if unknown:
            raise TypeError(f"build_pairs: unknown setting(s) {unknown}; PairConfig has "
                            f"{[f.name for f in fields(cls)]}")
        return replace(config, **overrides)

    def key(self):
        """The settings as the cache-key dict (id selections as sorted lists, as before)."""
        out = asdict(self)
        for name in ("obj_ids", "scene_ids"):
            out[name] = list(out[name]) if out[name] else None
        return out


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
    p = _params(paths.root, split, targets, models_dir=str(paths.models_dir), **config.key())
    path = None
    if cache:
        ids = p["scene_ids"] or (bop.list_scene_ids(paths, split) if paths.split_dir(split).is_dir()
                                 else [])
        path = _cache_file(paths, p, _fingerprint(paths, split, ids, targets), cache_dir)
        cached = _load_cache(path) if path.exists() else None
        if cached is not None:
            return PairSet(*cached, p, path, from_cache=True)
    rows, models, report = _build(paths, p, progress)
    arrays = _to_arrays(rows, models)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.stem + ".tmp.npz")
        np.savez(tmp, report=np.array(json.dumps(asdict(report))), **arrays)
        os.replace(tmp, path)
    return PairSet(_to_samples(arrays), report, p, path, from_cache=False)
