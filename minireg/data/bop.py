"""Read (and write) datasets in the BOP format, exactly as the BOP release ships them.

Layout (``root`` is e.g. ``.../tudl``)::

    camera.json                      fx, fy, cx, cy, width, height, depth_scale
    test_targets_bop19.json          [{"scene_id", "im_id", "obj_id", "inst_count"}, ...]
    models/models_info.json          {"1": {"diameter", "min_x", ..., "size_x", ...}, ...}  (mm)
    models/obj_000001.ply            mesh in millimetres
    {split}/{scene:06d}/scene_gt.json         {"3": [{"obj_id", "cam_R_m2c", "cam_t_m2c"}, ...]}
    {split}/{scene:06d}/scene_camera.json     {"3": {"cam_K", "depth_scale"}}
    {split}/{scene:06d}/scene_gt_info.json    {"3": [{"bbox_visib", "px_count_visib", "visib_fract"}]}
    {split}/{scene:06d}/depth/{im:06d}.png    uint16; millimetres = value * depth_scale
    {split}/{scene:06d}/mask_visib/{im:06d}_{inst:06d}.png   (and mask/ for the full silhouette)

``cam_R_m2c`` is row-major 3x3 and ``cam_t_m2c`` is in mm; together they map model points into the
camera (OpenCV axes: x right, y down, z forward). JSON keys are image ids written as strings.
Everything returned here is in metres (poses, diameters) except depth images, which stay in mm.
Every failure raises :class:`BopFormatError` naming the offending file.

This module reads a dataset folder: :class:`BopPaths`, :func:`read_scene`, :func:`read_targets`.
The file-format layer under it (units, JSON, poses, cameras, ``models_info.json``, PNGs, the
writers; ``cam_R_m2c`` projected onto SO(3)) is :mod:`.bop_format`: import those names from there
(``bop_format.read_json``, ``bop_format.MM``, ``bop_format.BopFormatError``, ...).
"""

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .bop_format import (
    BopFormatError,
    BopMissingFile,
    camera_from_bop,
    image_dict,
    pose_and_deviation_from_bop,
    read_json,
)

__all__ = ["BopPaths", "GtInstance", "Scene", "Target", "list_scene_ids", "read_scene",
           "read_targets"]


@dataclass(frozen=True)
class BopPaths:
    """File locations of one BOP dataset. ``models_dir`` defaults to ``root/models``. LM-O is
    evaluated with LM's models and trained on LM's images, so for a root named ``lmo`` without
    ``models/`` (or without the requested training split) the ``../lm`` ones are used."""

    root: Path
    models_dir: Path

    @classmethod
    def from_root(cls, root, models_dir=None):
        root = Path(root).expanduser().resolve()
        if models_dir is None:
            models_dir = root / "models"
            if not models_dir.is_dir() and root.name == "lmo" and (root.parent / "lm/models").is_dir():
                models_dir = root.parent / "lm" / "models"
        return cls(root, Path(models_dir).expanduser().resolve())

    def split_dir(self, split):
        own = self.root / split
        lm = self.root.parent / "lm" / split
        return lm if self.root.name == "lmo" and not own.is_dir() and lm.is_dir() else own

    def scene_dir(self, split, scene_id):
        return self.split_dir(split) / f"{scene_id:06d}"

    def depth(self, split, scene_id, im_id):
        return self.scene_dir(split, scene_id) / "depth" / f"{im_id:06d}.png"

    def mask(self, split, scene_id, im_id, inst_id, visib=True):
        sub = "mask_visib" if visib else "mask"
        return self.scene_dir(split, scene_id) / sub / f"{im_id:06d}_{inst_id:06d}.png"

    def model(self, obj_id):
        return self.models_dir / f"obj_{obj_id:06d}.ply"


@dataclass(frozen=True)
class GtInstance:
    """One annotated object instance; ``inst_id`` is its index in the image's ``scene_gt`` list."""

    obj_id: int
    inst_id: int
    cam_T_m2c: np.ndarray  # (4, 4) float64, metres; rotation block projected onto SO(3)
    visib_fract: float | None = None  # from scene_gt_info.json when present
    rot_deviation: float = 0.0  # ||R^T R - I||_F of the stored cam_R_m2c, before the projection


@dataclass(frozen=True)
class Target:
    """One BOP'19 target. An ``inst_count`` that is no positive integer is kept as 0 with the
    reason in ``problem``, so that the pair builder can report the target instead of dropping it."""

    scene_id: int
    im_id: int
    obj_id: int
    inst_count: int
    problem: str | None = None


@dataclass
class Scene:
    """Annotations of one scene. ``cameras`` maps im_id -> ``(K (3, 3), depth_scale)``; images whose
    intrinsics are unusable appear in ``camera_errors`` (im_id -> message) instead."""

    scene_id: int
    gt: dict
    cameras: dict = field(default_factory=dict)
    camera_errors: dict = field(default_factory=dict)
    has_info: bool = False  # scene_gt_info.json was read (else every visib_fract is None)


def _target(d, where):
    """One targets-file entry -> :class:`Target` (a bad ``inst_count`` is kept as its ``problem``)."""
    try:
        ids = int(d["scene_id"]), int(d["im_id"]), int(d["obj_id"])
        n = d["inst_count"]
    except (KeyError, TypeError, ValueError) as e:
        raise BopFormatError(f"{where}: malformed target {d!r} ({type(e).__name__}: {e})") from None
    integral = isinstance(n, int) or (isinstance(n, float) and n.is_integer())
    if isinstance(n, bool) or not integral or n < 1:
        return Target(*ids, 0, problem=f"inst_count {n!r} is not a positive integer")
    return Target(*ids, int(n))


def read_targets(path):
    """``test_targets_bop19.json`` -> list of :class:`Target`, in file order (duplicates kept)."""
    path = Path(path)
    data = read_json(path)
    if not isinstance(data, list):
        raise BopFormatError(f"{path}: expected a list of targets")
    return [_target(d, f"{path} target {i}") for i, d in enumerate(data)]


def list_scene_ids(paths, split):
    """Scene ids of ``split``: its six-digit sub-folders, sorted."""
    split_dir = paths.split_dir(split)
    if not split_dir.is_dir():
        raise BopMissingFile(f"missing split folder: {split_dir}")
    return sorted(int(p.name) for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit())


def _gt_instance(entry, inst_id, where):
    """One ``scene_gt`` entry -> :class:`GtInstance` (no ``visib_fract`` yet); ``where`` names it."""
    if not isinstance(entry, dict):
        raise BopFormatError(f"{where}: expected an object, got {type(entry).__name__}")
    missing = [k for k in ("obj_id", "cam_R_m2c", "cam_t_m2c") if k not in entry]
    if missing:
        raise BopFormatError(f"{where}: malformed entry (no {', '.join(missing)})")
    try:
        obj_id = int(entry["obj_id"])
    except (TypeError, ValueError):
        raise BopFormatError(f"{where}: malformed entry (obj_id {entry['obj_id']!r})") from None
    T, deviation = pose_and_deviation_from_bop(entry["cam_R_m2c"], entry["cam_t_m2c"], where)
    return GtInstance(obj_id, inst_id, T, None, deviation)


def _visib_fracts(infos, n, info_path, im_id):
    """The ``visib_fract`` of one image's ``n`` instances from its ``scene_gt_info`` entries."""
    if not isinstance(infos, list):
        raise BopFormatError(f"{info_path}: image {im_id} is no list of entries: {infos!r}")
    if len(infos) != n:
        raise BopFormatError(f"{info_path}: image {im_id} has {len(infos)} entries, "
                             f"scene_gt.json has {n}")
    out = []
    for inst_id, info in enumerate(infos):
        try:
            out.append(float(info["visib_fract"]))
        except (KeyError, TypeError, ValueError) as e:
            raise BopFormatError(f"{info_path} (image {im_id}, instance {inst_id}): malformed entry "
                                 f"({type(e).__name__}: {e})") from None
    return out


def read_scene(paths, split, scene_id, need_info=False):
    """Read ``scene_gt.json``, ``scene_camera.json`` and (if present or needed) ``scene_gt_info.json``.

    A missing or corrupt file, a malformed entry or a ``cam_R_m2c`` that is no rotation raises
    :class:`BopFormatError` naming the file, image and instance. Bad intrinsics of single images do
    not raise: they are listed in ``Scene.camera_errors`` so the caller can count those images as
    skipped.
    """
    sdir = paths.scene_dir(split, scene_id)
    gt_path, cam_path, info_path = (sdir / n for n in
                                    ("scene_gt.json", "scene_camera.json", "scene_gt_info.json"))
    gt_raw = image_dict(read_json(gt_path), gt_path)
    cam_raw = image_dict(read_json(cam_path), cam_path)
    info_raw = {}
    has_info = need_info or info_path.exists()
    if has_info:
        info_raw = image_dict(read_json(info_path), info_path)
    scene = Scene(scene_id, gt={}, has_info=has_info)
    for im_id, entries in gt_raw.items():
        if not isinstance(entries, list):
            raise BopFormatError(f"{gt_path}: image {im_id} is no list of instances: {entries!r}")
        insts = [_gt_instance(e, i, f"{gt_path} (image {im_id}, instance {i})")
                 for i, e in enumerate(entries)]
        if info_raw:
            vfs = _visib_fracts(info_raw.get(im_id, []), len(insts), info_path, im_id)
            insts = [replace(g, visib_fract=vf) for g, vf in zip(insts, vfs)]
        scene.gt[im_id] = insts
        if im_id not in cam_raw:
            scene.camera_errors[im_id] = f"{cam_path}: no entry for image {im_id}"
            continue
        try:
            scene.cameras[im_id] = camera_from_bop(cam_raw[im_id], cam_path, im_id)
        except BopFormatError as err:
            scene.camera_errors[im_id] = str(err)
    return scene
