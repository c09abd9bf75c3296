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

Released ``cam_R_m2c`` are not always orthonormal (TUD-L's have determinants up to 1.0115): a matrix
with ``||R^T R - I||_F <= ROT_TOL`` and ``det R > 0`` is projected onto SO(3) (nearest rotation,
by SVD); anything else (a zero matrix, a reflection, ``2 I``) is no rotation and raises.
"""

import json
import math
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from PIL import Image

from ..lie import se3_from_rt

MM = 1e-3  # metres per millimetre
ROT_TOL = 0.05  # ||R^T R - I||_F beyond which a cam_R_m2c is rejected as no rotation
ROT_EXACT = 1e-9  # ... at or below which it is used as stored (exact annotations stay bit-identical)


class BopFormatError(ValueError):
    """A BOP file is missing, unreadable or malformed; the message names the file."""


class BopMissingFile(BopFormatError):
    """A BOP file does not exist (a :class:`BopFormatError`, so one ``except`` catches both)."""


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
class ModelInfo:
    """One row of ``models_info.json``, converted to metres."""

    obj_id: int
    diameter: float  # metres
    extents: tuple  # (size_x, size_y, size_z), metres
    symmetric: bool  # any discrete or continuous symmetry listed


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


def read_json(path):
    """Parse a JSON file; raises :class:`BopFormatError` naming ``path`` if missing or corrupt."""
    path = Path(path)
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        raise BopMissingFile(f"missing BOP file: {path}") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise BopFormatError(f"cannot parse {path}: {e}") from None


def _image_dict(data, path):
    """A per-image JSON dict ``{"<im_id>": value}`` -> ``{im_id: value}``, validating the keys."""
    if not isinstance(data, dict):
        raise BopFormatError(f"{path}: expected an object keyed by image id, got {type(data).__name__}")
    try:
        return {int(k): v for k, v in data.items()}
    except ValueError:
        raise BopFormatError(f"{path}: keys must be image ids as strings, got {list(data)[:3]}") from None


def _floats(values, n, what, path):
    try:
        arr = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise BopFormatError(f"{path}: {what} is not numeric: {values!r}") from None
    if arr.size != n:
        raise BopFormatError(f"{path}: {what} must have {n} numbers, got {arr.size}")
    return arr


def rotation_from_bop(R_values, path="<pose>"):
    """BOP ``cam_R_m2c`` (9, row-major) -> the nearest rotation ``(3, 3)`` and its deviation.

    The deviation is ``||R^T R - I||_F`` of the stored matrix. Up to :data:`ROT_EXACT` the matrix
    is returned as stored; up to :data:`ROT_TOL` (with ``det R > 0``) it is projected onto SO(3),
    ``U diag(1, 1, det(U V^T)) V^T`` with ``R = U S V^T``; beyond, :class:`BopFormatError`.
    """
    R = _floats(R_values, 9, "cam_R_m2c", path).reshape(3, 3)
    if not np.isfinite(R).all():
        raise BopFormatError(f"{path}: cam_R_m2c has non-finite entries")
    deviation = float(np.linalg.norm(R.T @ R - np.eye(3)))
    det = float(np.linalg.det(R))
    if not (deviation <= ROT_TOL and det > 0):
        raise BopFormatError(f"{path}: cam_R_m2c is no rotation (||R^T R - I||_F = {deviation:.3g}, "
                             f"det = {det:.3g}; accepted: <= {ROT_TOL} and det > 0)")
    if deviation > ROT_EXACT:
        U, _, Vt = np.linalg.svd(R)
        R = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    return R, deviation


def _pose_from_bop(R_values, t_values_mm, path):
    """:func:`pose_from_bop` and the rotation's deviation (see :func:`rotation_from_bop`)."""
    R, deviation = rotation_from_bop(R_values, path)
    T = se3_from_rt(R, _floats(t_values_mm, 3, "cam_t_m2c", path) * MM)
    if not np.isfinite(T).all():
        raise BopFormatError(f"{path}: pose has non-finite entries")
    return T, deviation


def pose_from_bop(R_values, t_values_mm, path="<pose>"):
    """BOP ``cam_R_m2c`` (9, row-major) and ``cam_t_m2c`` (3, mm) -> ``cam_T_m2c`` (4, 4) metres.

    The rotation is validated and projected onto SO(3) by :func:`rotation_from_bop`."""
    return _pose_from_bop(R_values, t_values_mm, path)[0]


def pose_to_bop(cam_T_m2c):
    """Inverse of :func:`pose_from_bop`: ``(4, 4)`` metres -> ``{"cam_R_m2c", "cam_t_m2c"}`` (mm)."""
    T = np.asarray(cam_T_m2c, dtype=np.float64)
    return {"cam_R_m2c": T[:3, :3].reshape(-1).tolist(), "cam_t_m2c": (T[:3, 3] / MM).tolist()}


def _depth_scale(value, where):
    """A ``depth_scale`` (mm per raw depth unit) -> float; raises unless finite and positive."""
    try:
        scale = float(value)
    except (TypeError, ValueError):
        scale = math.nan
    if not (math.isfinite(scale) and scale > 0):
        raise BopFormatError(f"{where}: depth_scale must be a finite positive number, got {value!r}")
    return scale


def read_camera_json(root):
    """``camera.json`` -> dict with ``K`` (3, 3), ``width``, ``height``, ``depth_scale``."""
    path = Path(root) / "camera.json"
    cam = read_json(path)
    try:
        K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]], float)
        out = {"K": K, "width": int(cam["width"]), "height": int(cam["height"])}
    except (KeyError, TypeError, ValueError) as e:
        raise BopFormatError(f"{path}: missing or bad field {e}") from None
    out["depth_scale"] = _depth_scale(cam.get("depth_scale", 1.0), path)
    if not np.isfinite(K).all():
        raise BopFormatError(f"{path}: non-finite intrinsics")
    return out


def read_models_info(models_dir):
    """``models_info.json`` -> ``{obj_id: ModelInfo}`` (diameter and extents in metres)."""
    path = Path(models_dir) / "models_info.json"
    out = {}
    for obj_id, row in _image_dict(read_json(path), path).items():
        try:
            diameter = float(row["diameter"]) * MM
            extents = tuple(float(row.get(f"size_{a}", math.nan)) * MM for a in "xyz")
        except (KeyError, TypeError, ValueError) as e:
            raise BopFormatError(f"{path}: object {obj_id} lacks a valid field {e}") from None
        if not diameter > 0:
            raise BopFormatError(f"{path}: object {obj_id} has diameter {row['diameter']!r}")
        symmetric = bool(row.get("symmetries_discrete") or row.get("symmetries_continuous"))
        out[obj_id] = ModelInfo(obj_id, diameter, extents, symmetric)
    return out


def load_model_mesh(path):
    """Load a BOP model PLY (millimetres, as stored) as a ``trimesh.Trimesh``."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise BopMissingFile(f"missing model file: {path}")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
    except (ValueError, KeyError, IndexError, TypeError, AttributeError, OSError) as e:
        raise BopFormatError(f"cannot load model {path}: {e}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise BopFormatError(f"model {path} has no triangles")
    return mesh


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


def camera_from_bop(entry, path, im_id):
    """One ``scene_camera.json`` entry -> ``(K (3, 3), depth_scale)``.

    Raises :class:`BopFormatError` naming ``path`` and ``im_id`` if ``cam_K`` is missing,
    non-finite, singular or has ``fx, fy <= 0``, or ``depth_scale`` is no finite positive number.
    """
    if not isinstance(entry, dict):
        raise BopFormatError(f"{path}: image {im_id}: expected an object, got {type(entry).__name__}")
    K = _floats(entry.get("cam_K"), 9, f"cam_K of image {im_id}", path).reshape(3, 3)
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0 and np.linalg.cond(K) < 1e12):
        raise BopFormatError(f"{path}: image {im_id} has unusable (non-finite, singular or "
                             f"non-positive focal) intrinsics cam_K={K.reshape(-1).tolist()}")
    return K, _depth_scale(entry.get("depth_scale", 1.0), f"{path}: image {im_id}")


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
    T, deviation = _pose_from_bop(entry["cam_R_m2c"], entry["cam_t_m2c"], where)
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
    gt_raw = _image_dict(read_json(gt_path), gt_path)
    cam_raw = _image_dict(read_json(cam_path), cam_path)
    info_raw = {}
    has_info = need_info or info_path.exists()
    if has_info:
        info_raw = _image_dict(read_json(info_path), info_path)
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


def _read_png(path):
    path = Path(path)
    if not path.is_file():
        raise BopMissingFile(f"missing image: {path}")
    try:
        with Image.open(path) as im:
            im.load()
            return np.asarray(im)
    except (OSError, SyntaxError, ValueError) as e:
        raise BopFormatError(f"cannot read image {path}: {e}") from None


def read_depth_mm(path, depth_scale):
    """A BOP depth PNG -> ``(H, W)`` float64 depth in millimetres (0 = no measurement)."""
    arr = _read_png(path)
    if arr.ndim != 2:
        raise BopFormatError(f"depth image {path} has shape {arr.shape}, expected (H, W)")
    return arr.astype(np.float64) * depth_scale


def read_mask(path):
    """A BOP mask PNG -> ``(H, W)`` bool."""
    arr = _read_png(path)
    if arr.ndim == 3:
        arr = arr[..., 0]
    return arr > 0


def write_json(path, obj):
    """Write JSON atomically (temp file + rename), with the BOP habit of one line per image."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    if isinstance(obj, dict):
        body = ",\n".join(f"  {json.dumps(str(k))}: {json.dumps(v)}" for k, v in obj.items())
        text = "{\n" + body + "\n}\n"
    else:
        text = "[\n" + ",\n".join(f"  {json.dumps(v)}" for v in obj) + "\n]\n"
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def write_depth(path, depth_raw):
    """Write a ``(H, W)`` uint16 depth image (raw values; mm = value * depth_scale) as a PNG."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.ascontiguousarray(depth_raw, dtype=np.uint16)).save(path, compress_level=1)


def write_mask(path, mask):
    """Write a ``(H, W)`` bool mask as an 8-bit PNG (255 inside), as BOP does."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.where(mask, 255, 0).astype(np.uint8)).save(path, compress_level=1)
