"""The ``.npz`` cache of :func:`~minireg.data.pairs.build_pairs`: its key, its file, its format.

The key is a SHA-256 of every parameter (:data:`CACHE_VERSION` included) and the size, mtime and
mode of every input file (annotations, cameras, depth and mask PNGs, models): editing, deleting or
restoring one rebuilds. The file holds the pairs as arrays (one model cloud per object used) and
the :class:`~minireg.data.pair_config.PairReport` as JSON. A file that cannot be read back is named
in one warning, deleted and rebuilt.
"""

import hashlib
import json
import os
import warnings
import zipfile
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from ..atomic import write_atomically
from ..frames import cam_T_m2c_to_H0
from .pair_config import PairReport
from .paths import data_dir

CACHE_VERSION = 3  # 2: H0 after the frames fix (homogeneous 1 in the centroid offset); 3: cam_R_m2c
#                    projected onto SO(3), images, cameras and models in the fingerprint
# what a truncated, foreign or stale cache file raises on loading
_CACHE_ERRORS = (OSError, EOFError, ValueError, KeyError, IndexError, TypeError, zipfile.BadZipFile)


def cache_params(root, split, targets, **kw):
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


def input_fingerprint(paths, split, scene_ids, targets):
    """What the cache key knows of the input files: stat only (cheap), no contents."""
    out = [_stat(paths.models_dir / "models_info.json"), _folder_stats(paths.models_dir, ".ply")]
    out += [_stat(paths.root / targets)] if targets else []
    for s in scene_ids:
        sdir = paths.scene_dir(split, s)
        out += [_stat(sdir / n) for n in ("scene_gt.json", "scene_gt_info.json", "scene_camera.json")]
        out += [_folder_stats(sdir / sub, ".png") for sub in ("depth", "mask_visib")]
    return out


def cache_file(paths, params, fingerprint, cache_dir):
    key = hashlib.sha256(json.dumps([params, fingerprint], sort_keys=True).encode()).hexdigest()
    if cache_dir is None:
        cache_dir = paths.root / "minireg_cache"
        if not os.access(paths.root, os.W_OK):
            cache_dir = data_dir() / "cache" / hashlib.sha256(str(paths.root).encode()).hexdigest()[:12]
    return Path(cache_dir) / f"pairs_{params['split']}_{key[:16]}.npz"


def to_arrays(rows, models):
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


def to_samples(a):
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


def load_cache(path):
    """``(samples, report)`` of a cache file, or ``None`` after one warning (and deleting the file)
    if it cannot be read back."""
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
        report = PairReport(**json.loads(str(arrays.pop("report"))))
        return to_samples(arrays), report
    except _CACHE_ERRORS as e:
        warnings.warn(f"corrupt pair cache {path} ({type(e).__name__}: {e}); deleted, rebuilding",
                      stacklevel=3)
        path.unlink(missing_ok=True)
        return None


def save_cache(path, arrays, report):
    """Write ``arrays`` and ``report`` (as JSON) to ``path`` atomically (temp file + rename).

    The temp name carries the process id, so two processes that build the same cache at once
    (two trainings started together) each rename their own complete file instead of racing
    on one temp file.
    """
    path.parent.mkdir(parents=True, exist_ok=True)

    def write(tmp):
        with open(tmp, "wb") as f:  # a file object: np.savez adds no .npz to its name
            np.savez(f, report=np.array(json.dumps(asdict(report))), **arrays)

    write_atomically(path, write)
