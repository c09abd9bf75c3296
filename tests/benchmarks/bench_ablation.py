"""The paper's Table 2 ablation blocks and Fig. 3, on the minireg-synth test split.

``--split val`` runs the same on the validation render (``MINIREG_SYNTH_VAL``: same objects and
sensor, another seed), where inference settings such as RPMNet's inner iterations are chosen.

Evaluates the shipped checkpoints: plain vs +DiffAug vs +DiffAug+Rev. (top block), random vs
deterministic inference, error and time against the number of reverse steps, the schedule swapped
at test time; prints the tables and saves the per-instance results as JSON, with the paper's
Table 2 (``minireg.paper.PAPER_TABLE2``) beside them. Blocks not run this time keep their
saved result.

The retrained blocks (``trained-schedule``, ``T``; Diff-DCP only, as in the paper) evaluate
checkpoints trained by the shipped Diff-DCP's recipe with only the schedule or T changed
(``minireg.experiments.RETRAINED``); each trains in about 25 minutes on one CPU thread:

    minireg train --surrogate dcp --mode diffusion --gamma-trans 0.025 --epochs 12 \
        --n-source 256 --n-model 512 --schedule KIND --T T --max-minutes 90 \
        --out runs/abl-KIND-T --export minireg/checkpoints/ablation/diff-dcp-KIND-TT.pt

with (KIND, T) = (linear, 200), (cosine, 50), (cosine, 100); cosine T=200 is the shipped one.

    python tests/benchmarks/bench_ablation.py [--models dcp rpmnet] [--blocks ...]
        [--split test|val] [--limit N] [--out FILE]
"""

import argparse
import json
from pathlib import Path

import torch

from minireg.data.synthetic import MINIREG_SYNTH, MINIREG_SYNTH_VAL, load_minireg_synth
from minireg.evaluate import evaluate
from minireg.experiments import RETRAINED, ablation_methods, update_cards
from minireg.paper import PAPER_TABLE2
from minireg.tables import table


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", default=["dcp", "rpmnet"])
    ap.add_argument("--blocks", nargs="+",
                    default=["top", "inference", "steps", "schedule", "inner", *RETRAINED],
                    help="inner: RPMNet only; the retrained blocks: DCP only")
    ap.add_argument("--split", choices=["test", "val"], default="test")
    ap.add_argument("--limit", type=int, default=None)
    ap.add_argument("--out", default=None, help="default results/bench_ablation[_val].json")
    args = ap.parse_args()
    torch.set_num_threads(1)
    bench = MINIREG_SYNTH if args.split == "test" else MINIREG_SYNTH_VAL
    samples = load_minireg_synth("test", progress=False, benchmark=bench).samples[:args.limit]
    name = bench.name
    args.out = args.out or str(Path(__file__).parent / "results" /
                               f"bench_ablation{'_val' * (args.split == 'val')}.json")
    out = {"data": f"{name} test split", "pairs": len(samples), "tables": {}}
    saved = json.loads(Path(args.out).read_text()) if Path(args.out).exists() else {}
    if (saved.get("data"), saved.get("pairs")) == (out["data"], out["pairs"]):
        out["tables"] = saved["tables"]  # same pairs: blocks not run now keep their result
    out["paper"] = {row: dict(cols) for row, cols in PAPER_TABLE2.items()}
    for model in args.models:
        skip = {"dcp": {"inner"}, "rpmnet": set(RETRAINED)}[model]
        for block in [b for b in args.blocks if b not in skip]:
            res = evaluate(ablation_methods(model, block), samples, progress=False, name=name)
            text = table(res)
            print(f"\n{model} / {block} ({len(samples)} {name} test pairs)\n{text}")
            out["tables"][f"{model}/{block}"] = {"markdown": text, "summary": {
                m: res.summary(m) for m in res.methods}}
            if block in RETRAINED and args.split == "test" and args.limit is None:
                retrained = {r: c for r, c in RETRAINED[block].items() if c.startswith("ablation/")}
                update_cards(res, f"{name} (5 deterministic reverse steps)", len(samples),
                             rows=retrained)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
