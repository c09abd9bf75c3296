"""How much each sensor or mask perturbation costs the shipped checkpoints, on a render's val split.

Issue 30, section 3. The project is scored on renders that are not its own (another renderer and
noise model, real visible fractions); a real download differs more. Each perturbation of
``minireg.data.perturb.PERTURBATIONS`` is applied alone to every image of the val split (a
perturbed copy in a temporary folder, so the ordinary pair builder runs on it), and every learned
row is scored on the same targets as on the clean split: the fraction under each threshold, and
the change at 5 degrees against the clean split, paired (95% bootstrap interval; a target the
perturbed split loses, too few points left, say, counts as a miss there).

    python tests/benchmarks/bench_perturbations.py [--dataset tudl|lmo] [--methods Diff-DCP ...]
        [--per-object N] [--perturbations NAME ...] [--preset NAME] [--checkpoint ROW=PATH]
        [--seed 0] [--out FILE]

``--preset``: each row's card preset instead of its Table 1 row (the pipelines beside the paper,
e.g. ``best``: several starts and ICP; rows whose card has none are skipped). ``--checkpoint``:
that checkpoint or run state (``epochNNN.pt``) as the row instead of the shipped one, to score a
training run (a widened one, say) before it is shipped.

Needs the render's val split (``MINIREG_BOP_MODELS`` for the models). Prints a table and writes
JSON (default ``results/perturbations_DATASET_val[_PRESET].json``).
"""

import argparse
import json
import math
import tempfile
from pathlib import Path

import torch

from minireg.data.bop_synth import ensure_bop_synth
from minireg.data.datasets import get_dataset, spread_per_object
from minireg.data.pairs import build_pairs
from minireg.data.perturb import PERTURBATIONS, perturb_split
from minireg.evaluate import evaluate
from minireg.experiments import preset_methods, shipped_methods
from minireg.metrics import paired_bootstrap
from minireg.paper import TABLE2_KEYS

RESULTS = Path(__file__).resolve().parent / "results"


def _key(sample):
    return (sample["scene_id"], sample["im_id"], sample["inst_id"])


def _pairs(root, targets, keys):
    """The val pairs of ``root`` whose targets are in ``keys`` (in that order; a missing one is
    ``None``), and the builder's skip counts."""
    built = build_pairs(root, split="val", targets=targets, progress=False)
    by_key = {_key(s): s for s in built.samples}
    return [by_key.get(k) for k in keys], dict(built.report.skipped)


def _errors(result, method, n, present, field="re_deg"):
    """``(n,)`` errors per target; a target not present is ``inf`` (a miss at any threshold)."""
    out = torch.full((n,), math.inf, dtype=torch.float64)
    out[torch.tensor(present)] = torch.as_tensor(result.values(method, field), dtype=torch.float64)
    return out


def _row_path(value):
    if "=" not in value:
        raise argparse.ArgumentTypeError(f"expected ROW=PATH, got {value!r}")
    return tuple(value.split("=", 1))


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--dataset", choices=["tudl", "lmo"], default="tudl")
    p.add_argument("--methods", nargs="+", default=["Diff-DCP", "Diff-RPMNet"])
    p.add_argument("--per-object", type=int, default=None,
                   help="N val targets per object, evenly spaced (default: all)")
    p.add_argument("--perturbations", nargs="+", default=list(PERTURBATIONS),
                   choices=list(PERTURBATIONS))
    p.add_argument("--preset", default=None, help="each row's card preset (e.g. best)")
    p.add_argument("--checkpoint", action="append", default=[], metavar="ROW=PATH",
                   type=_row_path, help="run PATH as ROW instead of the shipped checkpoint")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    entry = get_dataset(args.dataset)
    root = ensure_bop_synth(entry.render, "val", progress=False)
    targets = "val_targets_bop19.json"
    methods, missing = shipped_methods(args.methods, folder=entry.checkpoints,
                                       checkpoints=dict(args.checkpoint))
    if missing:
        print(f"no shipped checkpoint for {missing}: skipped")
    if args.preset:
        methods, missing = preset_methods(methods, args.preset)
        if missing:
            print(f"no preset {args.preset!r} in the cards of {missing}: skipped")
    clean = build_pairs(root, split="val", targets=targets, progress=False).samples
    clean = spread_per_object(clean, args.per_object) if args.per_object else clean
    keys = [_key(s) for s in clean]
    n = len(keys)
    rows, errors = [], {}
    for name in ["none", *args.perturbations]:
        with tempfile.TemporaryDirectory() as tmp:
            if name == "none":
                samples, skipped = list(clean), {}
            else:
                perturbed = perturb_split(root, Path(tmp) / "perturbed", "val", name,
                                          seed=args.seed, targets=targets)
                samples, skipped = _pairs(perturbed, targets, keys)
            present = [s is not None for s in samples]
            result = evaluate(methods, [s for s in samples if s is not None], progress=False)
        for method in methods:
            s = result.summary(method)
            scale = sum(present) / n  # fractions over all n targets: a lost one is a miss
            row = {"perturbation": name, "method": method, "targets": n, "lost": n - sum(present),
                   "skipped": skipped, **{k: s[k] * scale for k in TABLE2_KEYS}}
            errors[name, method] = _errors(result, method, n, present)
            if name != "none":
                pb = paired_bootstrap(errors["none", method], errors[name, method], 5.0,
                                      seed=args.seed)
                row["delta_5deg"] = {k: pb[k] for k in ("diff", "low", "high")}
            rows.append(row)
            delta = row.get("delta_5deg")
            change = f"{delta['diff']:+.2f} ({delta['low']:+.2f}..{delta['high']:+.2f})" \
                if delta else ""
            print(f"{name:<26}{method:<13}{row['lost']:>5}" +
                  "".join(f"{row[k]:>6.2f}" for k in TABLE2_KEYS) + f"  {change}", flush=True)
    meta = {"dataset": args.dataset, "split": "val", "targets": n, "seed": args.seed,
            "command": "python tests/benchmarks/bench_perturbations.py " +
                       f"--dataset {args.dataset} --methods {' '.join(args.methods)}" +
                       (f" --per-object {args.per_object}" if args.per_object else "") +
                       (f" --preset {args.preset}" if args.preset else "") +
                       "".join(f" --checkpoint {r}={c}" for r, c in args.checkpoint)}
    suffix = f"_{args.preset}" if args.preset else ""
    out = args.out or RESULTS / f"perturbations_{args.dataset}_val{suffix}.json"
    out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")
    write_markdown(out)
    print(f"wrote {out} and {out.with_suffix('.md').name}")


def write_markdown(json_path):
    """The table of ``json_path`` (this script's output) as markdown beside it (``.md``)."""
    json_path = Path(json_path)
    data = json.loads(json_path.read_text())
    meta, rows = data["meta"], data["rows"]
    title = f"# Perturbations on the {meta['dataset']} render's val split ({meta['targets']} targets)"
    about = ("Fractions over all targets (a target the perturbed split loses counts as a miss); "
             "the change at 5 degrees against the clean split is paired, with its 95% bootstrap "
             "interval.")
    lines = [title, "", f"    {meta['command']}", "", about, "",
             "| perturbation | row | lost | 5° | 10° | 1cm | 2cm | change at 5° |",
             "|:--|:--|--:|--:|--:|--:|--:|:--|"]
    for r in rows:
        d = r.get("delta_5deg")
        change = f"{d['diff']:+.2f} ({d['low']:+.2f}..{d['high']:+.2f})" if d else ""
        lines.append(f"| {r['perturbation']} | {r['method']} | {r['lost']} | " +
                     " | ".join(f"{r[k]:.2f}" for k in TABLE2_KEYS) + f" | {change} |")
    json_path.with_suffix(".md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
