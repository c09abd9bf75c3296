"""The turn search after ICP (``InferenceConfig.refine_turns_deg``), and fewer reverse steps for
the starts: a card preset's pipeline varied on a render's val split.

ICP stops in the nearest minimum of its objective. On LM-O val the true pose refined by the same
ICP keeps 0.97 within 5 degrees (``bench_refine.py --from-truth``), the holepuncher 0.92, where
the ``"best"`` preset of ``lmo/diff-dcp`` reaches 0.46: most of its misses lie 5-15 degrees off,
in a neighbouring minimum that fits a little worse than the true one. The turn search refines
six turns of the kept pose (:func:`minireg.starts.local_turns`) and keeps the best fit. Each
variant below is the preset with the fields given, run by the registrar itself on the same
targets; the paired change at 5 degrees is against the preset as it is.

    python tests/benchmarks/bench_turns.py [--dataset lmo|tudl] [--checkpoint lmo/diff-dcp]
        [--preset best] [--per-object 25] [--turns 0 10 20 30] [--steps 5 1] [--out FILE]

``--steps``: the reverse steps of each variant (the card's first, then fewer: the network only
has to land the starts in the right basin, ICP does the rest). Needs the render's val split
(``MINIREG_BOP_MODELS``). Results go to ``results/turns_DATASET_val.json``. Not in the paper.
"""

import argparse
import itertools
import json
import os
import platform
from pathlib import Path

import torch
from rows import row_line, row_record

from minireg.data.bop_synth import load_bop_synth
from minireg.data.datasets import first_per_object
from minireg.evaluate import evaluate
from minireg.inference import Registrar


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", choices=["tudl", "lmo"], default="lmo")
    ap.add_argument("--checkpoint", default=None, help="default: DATASET/diff-dcp")
    ap.add_argument("--preset", default="best")
    ap.add_argument("--per-object", type=int, default=25)
    ap.add_argument("--turns", type=float, nargs="+", default=[0.0, 10.0, 20.0, 30.0])
    ap.add_argument("--steps", type=int, nargs="+", default=None,
                    help="reverse steps per variant (default: the card's)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    name = args.checkpoint or f"{args.dataset}/diff-dcp"
    samples = first_per_object(load_bop_synth(args.dataset, "val", progress=False), args.per_object)
    base = Registrar.from_checkpoint(name, preset=args.preset)
    steps = args.steps or [base.config.steps]
    variants = {"preset": base}
    for s, t in itertools.product(steps, args.turns):
        if (s, t) != (base.config.steps, base.config.refine_turns_deg):
            variants[f"steps {s}, turns {t:g} deg"] = base.replace(steps=s, refine_turns_deg=t)
    print(f"{args.dataset} render, val split: {len(samples)} targets; {name}, preset "
          f"{args.preset!r}: {base.config}")
    result = evaluate(variants, samples, progress=False)
    out = {"data": f"{args.dataset} render, val split", "pairs": len(samples), "checkpoint": name,
           "preset": args.preset, "preset_config": base.config.to_card(),
           "machine": f"{platform.machine()}, {os.cpu_count()} cores, "
                      f"{torch.get_num_threads()} torch threads", "rows": {}}
    print(f"{'variant':22s} | 5deg 10deg 1cm 2cm | 5deg per object | paired change at 5deg | ms")
    for label in variants:
        record = row_record(result, label)
        change = ""
        if label != "preset":
            b = result.paired_bootstrap("preset", label)
            record["paired_5deg"] = b
            change = f"{b['diff']:+.3f} ({b['low']:+.3f}..{b['high']:+.3f})"
        out["rows"][label] = record
        print(row_line(label, record, change), flush=True)
    dest = Path(args.out or Path(__file__).parent / "results" / f"turns_{args.dataset}_val.json")
    dest.write_text(json.dumps(out, indent=1) + "\n")
    print(f"saved {dest}")


if __name__ == "__main__":
    main()
