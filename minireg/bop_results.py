"""BOP results files: the CSV that the BOP toolkit's ``eval_bop19_pose.py`` scores.

One row per estimate, header ``scene_id,im_id,obj_id,score,R,t,time``: ``R`` is ``cam_R_m2c``
row-major (9 numbers separated by spaces), ``t`` is ``cam_t_m2c`` in millimetres (3 numbers), and
``time`` is the wall time in seconds for the whole image, the same on every row of one image (the
sum of the per-pair times here). Filenames follow BOP's ``METHOD_DATASET-SPLIT.csv`` (no ``_``
inside the method name). This is a file boundary: millimetres here, metres everywhere else.

minireg predicts ``H = T_model_from_source`` for a centred source; the BOP pose is
``cam_T_m2c = T(c) H^-1`` with ``c`` the source centroid in the camera frame (:mod:`minireg.frames`).
"""

import csv
import math
import re
from collections import defaultdict
from pathlib import Path

import torch

from .atomic import write_atomically
from .data.bop_format import MM
from .frames import H0_to_cam_T_m2c
from .lie_checks import is_rotation

HEADER = ("scene_id", "im_id", "obj_id", "score", "R", "t", "time")


def bop_filename(method, dataset, split="test"):
    """``METHOD_DATASET-SPLIT.csv`` with the method name made safe for BOP (letters, digits, -)."""
    slug = re.sub(r"[^A-Za-z0-9-]+", "-", method).strip("-") or "method"
    return f"{slug}_{dataset}-{split}.csv"


def bop_results_paths(dest, methods, dataset, split="test"):
    """Where the BOP results CSV of each of ``methods`` goes.

    Args:
        dest: a ``.csv`` file (one method only) or a folder, which gets one
            :func:`bop_filename` file per method.
        methods: the method names, in order.
        dataset: the BOP dataset name in the filenames (``tudl``, ``lmo``, ...).
        split: the split in the filenames.
    Returns:
        ``{method: Path}``.
    Raises:
        ValueError: naming ``dest`` when it is a ``.csv`` file and there are several methods.
    """
    dest, methods = Path(dest), list(methods)
    if dest.suffix != ".csv":
        return {m: dest / bop_filename(m, dataset, split) for m in methods}
    if len(methods) > 1:
        raise ValueError(f"{dest}: {len(methods)} methods; give a folder (one BOP-named file "
                         "per method) or select one method")
    return {m: dest for m in methods}


def write_method_results(paths, result, samples):
    """Write each method's :func:`bop_rows` to its file in ``paths`` (:func:`bop_results_paths`).

    Args:
        paths: ``{method: Path}``; every method must be in ``result``.
        result: an :class:`~minireg.results.EvalResult` of ``samples``.
        samples: the sample dicts ``result`` ran on, in order.
    Returns:
        ``paths``, once every file is written.
    """
    for method, path in paths.items():
        write_bop_results(path, bop_rows(result, method, samples))
    return paths


def bop_rows(result, method, samples):
    """The BOP rows of ``method`` in an :class:`~minireg.results.EvalResult` of ``samples``.

    Estimates that are not finite rotations are left out (BOP scores a missing estimate as a miss).
    """
    if method not in result.poses:
        raise ValueError(f"bop_rows: no poses of method {method!r} (have {result.methods})")
    if len(samples) != len(result.instances):
        raise ValueError(f"bop_rows: {len(samples)} samples for {len(result.instances)} results")
    image_s = defaultdict(float)
    for inst, ms in zip(result.instances, result.errors[method]["time_ms"], strict=True):
        image_s[inst["scene_id"], inst["im_id"]] += (ms or 0.0) / 1e3
    rows = []
    for inst, sample, flat in zip(result.instances, samples, result.poses[method], strict=True):
        if any(sample.get(k) is not None and int(sample[k]) != inst[k]
               for k in ("scene_id", "im_id", "obj_id")):
            raise ValueError(f"bop_rows: sample {inst} does not match its result row")
        H = torch.tensor(flat, dtype=torch.float64).view(4, 4)
        if not (torch.isfinite(H).all() and is_rotation(H[:3, :3])):
            continue
        c = torch.as_tensor(sample["source_centroid"], dtype=torch.float64)
        T = H0_to_cam_T_m2c(H, c)
        rows.append({"scene_id": int(inst["scene_id"]), "im_id": int(inst["im_id"]),
                     "obj_id": int(inst["obj_id"]), "score": 1.0, "R": T[:3, :3],
                     "t": T[:3, 3] / MM, "time": image_s[inst["scene_id"], inst["im_id"]]})
    return rows


def write_bop_results(path, rows):
    """Write ``rows`` (dicts with ``HEADER``'s keys; ``R (3, 3)``, ``t (3,)`` mm) to ``path``."""
    def write(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(HEADER)
            for r in rows:
                R = " ".join(f"{v:.12g}" for v in torch.as_tensor(r["R"]).reshape(-1).tolist())
                t = " ".join(f"{v:.6f}" for v in torch.as_tensor(r["t"]).reshape(-1).tolist())
                w.writerow([r["scene_id"], r["im_id"], r["obj_id"], f"{r['score']:.6g}", R, t,
                            f"{r['time']:.6f}"])

    return write_atomically(Path(path), write)  # a full disk leaves no .tmp, says so


def read_bop_results(path):
    """Rows of a BOP results file: dicts with ints, ``score`` / ``time`` floats, ``R (3, 3)`` and
    ``t (3,)`` (mm) float64 tensors. Raises ``ValueError`` naming the file and line."""
    path = Path(path)
    with open(path, newline="") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if tuple(header or ()) != HEADER:
            raise ValueError(f"{path}: header must be {','.join(HEADER)}, got {header}")
        rows = []
        for line, rec in enumerate(reader, start=2):
            try:
                R = torch.tensor([float(v) for v in rec[4].split()], dtype=torch.float64)
                t = torch.tensor([float(v) for v in rec[5].split()], dtype=torch.float64)
                row = {"scene_id": int(rec[0]), "im_id": int(rec[1]), "obj_id": int(rec[2]),
                       "score": float(rec[3]), "R": R.view(3, 3), "t": t.view(3),
                       "time": float(rec[6])}
            except (ValueError, IndexError, RuntimeError) as e:
                raise ValueError(f"{path}, line {line}: not a BOP result row ({e})") from None
            if not all(map(math.isfinite, (row["score"], row["time"]))):
                raise ValueError(f"{path}, line {line}: non-finite score or time")
            rows.append(row)
    return rows
