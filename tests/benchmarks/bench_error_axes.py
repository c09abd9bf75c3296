"""About which axis the learned rows miss: each object's near misses, in the object's own frame, on val.

``bench_refine.py`` showed that most of a TUD-L row's misses at 5 degrees are *near* ones (5-20
degrees) that ICP repairs. This says what kind of near miss they are. For each object, the axes
of the error rotations ``R_hat R0^T`` (:func:`minireg.metrics.rotation_error_axis`, in the model
frame: the same axis of the object whatever its pose) of its near misses are summed as ``a a^T``
(an axis and its negative count alike). If they are spread over all directions, the top
eigenvalue's share is about 1/3; if they are turns about one axis of the object, near 1. That
dominant axis is then compared with the principal axes of the object's model cloud (PCA, longest
spread first): a miss that is a turn about the long axis of an elongated, nearly round object is
a near-symmetry of its shape that the network's features do not resolve.

    python tests/benchmarks/bench_error_axes.py [--dataset tudl|lmo] [--per-object 100]
        [--rows Diff-DCP Diff-RPMNet] [--out FILE]

On a render's **val** split (never test). Needs the render (``MINIREG_BOP_MODELS``). Results go
to ``results/error_axes_DATASET_val.json``.
"""

import argparse
import json
import os
import platform
from pathlib import Path

import torch
from rows import row_line, row_record

from minireg.data.bop_synth import load_bop_synth
from minireg.data.datasets import first_per_object
from minireg.evaluate import evaluate
from minireg.experiments import SHIPPED, shipped_methods
from minireg.metrics import rotation_error_axis

NEAR_DEG = (5.0, 20.0)  # the near misses of bench_refine.py


def principal_axes(points):
    """``points (M, 3)`` -> (spreads ``(3,)`` in metres, axes ``(3, 3)`` as rows), longest first."""
    centred = points.double() - points.double().mean(0)
    values, vectors = torch.linalg.eigh(centred.T @ centred / len(points))
    return values.flip(0).clamp(min=0).sqrt(), vectors.flip(1).T


def axis_summary(axes, model_axes):
    """Share of the top eigenvalue of ``mean a a^T`` over ``axes (K, 3)`` and the angle (degrees,
    0-90) between its eigenvector and each row of ``model_axes (3, 3)``; ``None`` if ``K < 3``."""
    if len(axes) < 3:
        return None
    values, vectors = torch.linalg.eigh(axes.T @ axes / len(axes))
    top = vectors[:, -1]
    cos = (model_axes @ top).abs().clamp(max=1.0)
    return {"top_share": float(values[-1] / values.sum()),
            "angle_to_model_axes_deg": [round(float(a), 1) for a in torch.rad2deg(cos.acos())]}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", choices=["tudl", "lmo"], default="tudl")
    ap.add_argument("--per-object", type=int, default=100)
    ap.add_argument("--rows", nargs="+", choices=list(SHIPPED), default=["Diff-DCP", "Diff-RPMNet"])
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    samples = first_per_object(load_bop_synth(args.dataset, "val", progress=False), args.per_object)
    by_object = {}
    for i, s in enumerate(samples):
        by_object.setdefault(int(s["obj_id"]), []).append(i)
    models = {}
    for obj, (i, *_) in by_object.items():
        spread, axes = principal_axes(samples[i]["model"])
        models[obj] = {"spread_cm": [round(float(v) * 100, 2) for v in spread], "axes": axes}
    out = {"data": f"{args.dataset} render, val split", "pairs": len(samples), "near_deg": NEAR_DEG,
           "machine": f"{platform.machine()}, {os.cpu_count()} cores", "rows": {},
           "model_spread_cm": {str(o): m["spread_cm"] for o, m in models.items()}}
    dest = Path(args.out or Path(__file__).parent / "results" / f"error_axes_{args.dataset}_val.json")
    print(f"{out['data']}: {len(samples)} targets ({args.per_object} per object)")
    for obj, m in models.items():
        print(f"object {obj}: model spread along its principal axes {m['spread_cm']} cm")
    print(f"{'row':22s} | 5deg 10deg 1cm 2cm | 5deg per object | per object: near misses, "
          "top-axis share, angle to the model's long / middle / short axis | ms")
    for row in args.rows:
        methods, missing = shipped_methods([row], folder=args.dataset)
        if missing:
            print(f"{row}: no shipped checkpoint in minireg/checkpoints/{args.dataset}")
            continue
        result = evaluate(methods, samples, progress=False)
        errors = result.values(row, "re_deg")
        poses = torch.tensor(result.poses[row], dtype=torch.float64).view(-1, 4, 4)
        truth = torch.stack([s["H0"] for s in samples]).double()
        axes = rotation_error_axis(poses, truth)
        record, parts = row_record(result, row), []
        record["near_miss_axes_by_object"] = {}
        for obj, rows in by_object.items():
            rows = torch.tensor(rows)
            near = rows[(errors[rows] >= NEAR_DEG[0]) & (errors[rows] <= NEAR_DEG[1])]
            summary = axis_summary(axes[near], models[obj]["axes"])
            record["near_miss_axes_by_object"][str(obj)] = {"near": len(near), **(summary or {})}
            parts.append(f"{obj}: {len(near)}" + ("" if summary is None else
                         f", {summary['top_share']:.2f}, {summary['angle_to_model_axes_deg']}"))
        out["rows"][row] = record
        print(row_line(row, record, "; ".join(parts)), flush=True)
        dest.write_text(json.dumps(out, indent=1) + "\n")  # after every row: runs are long
    print(f"saved {dest}")


if __name__ == "__main__":
    main()
