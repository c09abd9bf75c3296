"""How many starts a registration needs: the shipped rows with 1, 4, 12 and 24 starts, on val.

``Registrar(starts=K)`` (:mod:`minireg.starts`) registers the scan turned by each of K rotations
and keeps the pose that fits the model best. On a render's **val** split (never test: the
number of starts that ``minireg eval --starts`` is run with is chosen here), for each shipped
checkpoint of the dataset and each K: the fractions within 5 / 10 degrees and 1 / 2 cm, each
object's fraction within 5 degrees, and the mean time per pair (one pair per call, the
machine's threads).

    python tests/benchmarks/bench_starts.py [--dataset tudl|lmo] [--per-object 50]
        [--starts 1 4 12 24] [--rows Diff-DCP ...] [--out FILE]

Needs the render's val split (``MINIREG_BOP_MODELS``). Results go to
``results/starts_DATASET_val.json`` (rows of earlier runs on the same targets are kept).
Times on a machine that is busy with other work are high; rerun on an idle one to report them.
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
from minireg.starts import STARTS


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", choices=["tudl", "lmo"], default="tudl")
    ap.add_argument("--per-object", type=int, default=50)
    ap.add_argument("--starts", nargs="+", type=int, choices=STARTS, default=list(STARTS))
    ap.add_argument("--rows", nargs="+", choices=list(SHIPPED), default=list(SHIPPED))
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    samples = first_per_object(load_bop_synth(args.dataset, "val", progress=False), args.per_object)
    out = {"data": f"{args.dataset} render, val split", "pairs": len(samples),
           "machine": f"{platform.machine()}, {os.cpu_count()} cores, "
                      f"{torch.get_num_threads()} torch threads", "rows": {}}
    dest = Path(args.out or Path(__file__).parent / "results" / f"starts_{args.dataset}_val.json")
    saved = json.loads(dest.read_text()) if dest.exists() else {}
    if (saved.get("data"), saved.get("pairs")) == (out["data"], out["pairs"]):
        out["rows"] = saved["rows"]  # same targets: earlier rows stay
    print(f"{out['data']}: {len(samples)} targets ({args.per_object} per object)")
    print(f"{'row':22s} | 5deg 10deg 1cm 2cm | 5deg per object | ms per pair")
    for row in args.rows:
        for K in args.starts:
            methods, missing = shipped_methods([row], folder=args.dataset, starts=K)
            if missing:
                print(f"{row}: no shipped checkpoint in minireg/checkpoints/{args.dataset}")
                break
            result = evaluate(methods, samples, progress=False)
            label = f"{row} x{K}"
            out["rows"][label] = {"starts": K, **row_record(result, row)}
            print(row_line(label, out["rows"][label]), flush=True)
            dest.write_text(json.dumps(out, indent=1) + "\n")  # after every row: runs are long
    print(f"saved {dest}")


if __name__ == "__main__":
    main()
