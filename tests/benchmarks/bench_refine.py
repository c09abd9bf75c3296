"""How much of a learned row's error is precision: the shipped rows, then ICP from their poses, on val.

A miss at 5 degrees is either *near* (5-20 degrees: the reverse process found the right basin but
stopped short of its bottom) or *far* (more than 20 degrees: a wrong basin, which only a global
search or more starts fix). ICP from the row's own pose (:func:`minireg.baselines.refined`,
point-to-plane, the "+ ICP" rows' gate) pulls a near miss down to what the geometry of the scan
allows; if it does, the network, not the data, is what limits the precision. On a render's
**val** split (never test), for each shipped row of the dataset: the row and its "+ ICP"
version, the four columns, each object's fraction within 5 degrees, and each object's near and
far misses.

    python tests/benchmarks/bench_refine.py [--dataset tudl|lmo] [--per-object 100]
        [--rows Diff-DCP Diff-RPMNet] [--starts 1] [--icp open3d torch] [--from-truth] [--out FILE]

``--icp``: which refinement follows each row: Open3D's (:func:`minireg.baselines.refined`, one
pair at a time, "+ ICP") and / or minireg's own batched torch ICP inside the registrar
(:mod:`minireg.icp`, ``refine_iters``, "+ ICP (torch)").

``--from-truth`` adds the row "true pose + ICP (torch)": every pair's *true* pose refined by the
same torch ICP. It is the ceiling of any start followed by that ICP: a pair the refinement moves
beyond 5 degrees from the truth itself, no start, however good, keeps within them. An oracle,
for diagnosis only (it reads ``H0``).

Needs the render's val split (``MINIREG_BOP_MODELS``) and Open3D. Results go to
``results/refine_DATASET_val.json`` (``..._val_starts12.json`` with ``--starts 12``). The "+ ICP"
rows are not rows of the paper's Table 1; ``minireg eval --refine`` adds them to its table.
"""

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch
from rows import fractions, row_line, row_record

from minireg.baselines import refined
from minireg.data.bop_synth import load_bop_synth
from minireg.data.datasets import first_per_object
from minireg.evaluate import evaluate
from minireg.experiments import SHIPPED, shipped_methods
from minireg.icp import icp
from minireg.inference import Registrar
from minireg.inference_config import InferenceConfig
from minireg.metrics import rotation_error_deg, translation_error_cm
from minireg.starts import STARTS

NEAR_DEG = 20.0  # a miss up to this many degrees is "near"


def misses(result, row, obj_ids):
    """``{obj_id: (near, far)}``: each object's misses at 5 degrees, split at :data:`NEAR_DEG`."""
    out = {}
    for obj, err in zip(obj_ids, result.values(row, "re_deg").tolist(), strict=True):
        near, far = out.get(str(obj), (0, 0))
        out[str(obj)] = (near + int(5.0 <= err <= NEAR_DEG), far + int(err > NEAR_DEG))
    return out


def from_truth(samples, iters, max_dist):
    """The :func:`row_record` of the true poses refined by :func:`minireg.icp.icp` (``iters``
    steps, gate ``max_dist`` metres), all pairs in one batch (they hold equally many points)."""
    source = torch.stack([torch.as_tensor(s["source"], dtype=torch.float64) for s in samples])
    model = torch.stack([torch.as_tensor(s["model"], dtype=torch.float64) for s in samples])
    H0 = torch.stack([torch.as_tensor(np.asarray(s["H0"]).reshape(4, 4), dtype=torch.float64)
                      for s in samples])
    start = time.perf_counter()
    H = icp(source, model, H0, iters, max_dist)
    ms = (time.perf_counter() - start) * 1000 / len(samples)
    re = rotation_error_deg(H[:, :3, :3], H0[:, :3, :3]).numpy()
    te = translation_error_cm(H[:, :3, 3], H0[:, :3, 3]).numpy()
    return {**fractions(re, te, [int(s["obj_id"]) for s in samples]), "time_ms": ms,
            "re_deg_median": float(np.median(re))}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", choices=["tudl", "lmo"], default="tudl")
    ap.add_argument("--per-object", type=int, default=100)
    ap.add_argument("--rows", nargs="*", choices=list(SHIPPED), default=["Diff-DCP", "Diff-RPMNet"])
    ap.add_argument("--starts", type=int, choices=STARTS, default=1,
                    help="registrations per pair of each learned row (minireg.starts)")
    ap.add_argument("--icp", nargs="+", choices=["open3d", "torch"], default=["open3d"])
    ap.add_argument("--refine-iters", type=int, default=30, help="steps of the torch ICP")
    ap.add_argument("--from-truth", action="store_true",
                    help="add the ceiling row: the true pose refined by the torch ICP")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    samples = first_per_object(load_bop_synth(args.dataset, "val", progress=False), args.per_object)
    obj_ids = [int(s["obj_id"]) for s in samples]
    out = {"data": f"{args.dataset} render, val split", "pairs": len(samples),
           "starts": args.starts, "near_deg": NEAR_DEG, "machine": f"{platform.machine()}, {os.cpu_count()} cores, "
                                           f"{torch.get_num_threads()} torch threads", "rows": {}}
    tag = ("" if args.starts == 1 else f"_starts{args.starts}") + \
        ("" if args.icp == ["open3d"] else "_" + "_".join(args.icp)) + \
        ("_truth" if args.from_truth else "")
    dest = Path(args.out or Path(__file__).parent / "results" / f"refine_{args.dataset}_val{tag}.json")
    print(f"{out['data']}: {len(samples)} targets ({args.per_object} per object)")
    print(f"{'row':22s} | 5deg 10deg 1cm 2cm | 5deg per object | misses near/far per object | ms")
    if args.from_truth:
        label = "true pose + ICP (torch)"
        out["rows"][label] = from_truth(samples, args.refine_iters,
                                        InferenceConfig().refine_max_dist)
        print(row_line(label, out["rows"][label]), flush=True)
        dest.write_text(json.dumps(out, indent=1) + "\n")
    for row in args.rows:
        methods, missing = shipped_methods([row], folder=args.dataset, starts=args.starts)
        if missing:
            print(f"{row}: no shipped checkpoint in minireg/checkpoints/{args.dataset}")
            continue
        if "open3d" in args.icp:
            methods[f"{row} + ICP"] = refined(methods[row], f"{row} + ICP")
        if "torch" in args.icp:
            methods[f"{row} + ICP (torch)"] = Registrar.from_checkpoint(
                f"{args.dataset}/{SHIPPED[row]}", starts=args.starts,
                refine_iters=args.refine_iters)
        result = evaluate(methods, samples, progress=False)
        for label in methods:
            miss = misses(result, label, obj_ids)
            out["rows"][label] = {**row_record(result, label), "misses_near_far_by_object": miss}
            near_far = " ".join(f"{o}:{n}/{f}" for o, (n, f) in miss.items())
            print(row_line(label, out["rows"][label], near_far), flush=True)
        dest.write_text(json.dumps(out, indent=1) + "\n")  # after every row: runs are long
    print(f"saved {dest}")


if __name__ == "__main__":
    main()
