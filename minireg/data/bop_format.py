"""The BOP file format at the file boundary: units, JSON, poses, cameras, models and images.

:mod:`.bop` reads a dataset folder (paths, scenes, targets) with these; import them from here
(``bop_format.read_json``, ``bop_format.MM``, ...), not from :mod:`.bop`. Files store
millimetres; everything returned here is in metres (poses, diameters, extents) except depth
images, which stay in mm.
Every failure raises :class:`BopFormatError` naming the offending file.

Released ``cam_R_m2c`` are not always orthonormal (TUD-L's have determinants up to 1.0115): a matrix
with ``||R^T R - I||_F <= ROT_TOL`` and ``det R > 0`` is projected onto SO(3) (nearest rotation,
by SVD); anything else (a zero matrix, a reflection, ``2 I``) is no rotation and raises.
"""

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from PIL import Image

from ..atomic import write_text_atomic
from ..lie import se3_from_rt

MM = 1e-3  # metres per millimetre
ROT_TOL = 0.05  # ||R^T R - I||_F beyond which a cam_R_m2c is rejected as no rotation
ROT_EXACT = 1e-9  # ... at or below which it is used as stored (exact annotations stay bit-identical)


class BopFormatError(ValueError):
    """A BOP file is missing, unreadable or malformed; the message names the file."""


class BopMissingFile(BopFormatError):
    """A BOP file does not exist (a :class:`BopFormatError`, so one ``except`` catches both)."""


@dataclass(frozen=True)
class ModelInfo:
    """One row of ``models_info.json``, converted to metres."""

    obj_id: int
    diameter: float  # metres
    extents: tuple  # (size_x, size_y, size_z), metres
    symmetric: bool  # any discrete or continuous symmetry listed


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


def image_dict(data, path):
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


def pose_and_deviation_from_bop(R_values, t_values_mm, path):
    """:func:`pose_from_bop` and the rotation's deviation (see :func:`rotation_from_bop`)."""
    R, deviation = rotation_from_bop(R_values, path)
    T = se3_from_rt(R, _floats(t_values_mm, 3, "cam_t_m2c", path) * MM)
    if not np.isfinite(T).all():
        raise BopFormatError(f"{path}: pose has non-finite entries")
    return T, deviation


def pose_from_bop(R_values, t_values_mm, path="<pose>"):
    """BOP ``cam_R_m2c`` (9, row-major) and ``cam_t_m2c`` (3, mm) -> ``cam_T_m2c`` (4, 4) metres.

    The rotation is validated and projected onto SO(3) by :func:`rotation_from_bop`."""
    return pose_and_deviation_from_bop(R_values, t_values_mm, path)[0]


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


def read_models_info(models_dir):
    """``models_info.json`` -> ``{obj_id: ModelInfo}`` (diameter and extents in metres)."""
    path = Path(models_dir) / "models_info.json"
    out = {}
    for obj_id, row in image_dict(read_json(path), path).items():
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
    if isinstance(obj, dict):
        body = ",\n".join(f"  {json.dumps(str(k))}: {json.dumps(v)}" for k, v in obj.items())
        text = "{\n" + body + "\n}\n"
    else:
        text = "[\n" + ",\n".join(f"  {json.dumps(v)}" for v in obj) + "\n]\n"
    write_text_atomic(path, text)  # a temporary per process: two writers never share one


def write_depth(path, depth_raw):
    """Write a ``(H, W)`` uint16 depth image (raw values; mm = value * depth_scale) as a PNG."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.ascontiguousarray(depth_raw, dtype=np.uint16)).save(path, compress_level=1)


def write_mask(path, mask):
    """Write a ``(H, W)`` bool mask as an 8-bit PNG (255 inside), as BOP does."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.where(mask, 255, 0).astype(np.uint8)).save(path, compress_level=1)
