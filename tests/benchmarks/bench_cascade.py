"""Several starts only where one does not fit: choosing ``accept_fit`` on val.

A pipeline with ``K`` starts and ICP (a card's ``"best"`` preset) pays ``K`` registrations for
every pair, though most pairs a single start already registers. ``InferenceConfig.accept_fit``
runs the identity start (and its ICP) first and all ``K`` starts only for the pairs whose fit
error (:func:`minireg.starts.fit_error`, the mean distance of the moved scan to the model, capped
at 2 cm) stays above it. Both halves of that cascade are pipelines of their own, so one val run
of each, with every pair's fit error, gives the cascade at any threshold without running it:

- ``one``: the row, one start, then ICP; ``every``: the row, ``K`` starts, then ICP;
- at threshold ``t``, a pair keeps ``one`` if its fit is at most ``t``, else the better fit of
  ``one`` and ``every``; its time is ``one``'s plus, for the pairs redone, ``every``'s.

Kept: the fastest pipeline (``one``, ``every`` or a threshold; ties: the larger threshold) whose
5-degree fraction is within ``--tolerance`` of the best of them. A threshold kept is then run as
a real registrar on the same pairs, to check the simulation against it.

    python tests/benchmarks/bench_cascade.py [--dataset tudl|lmo] [--row Diff-DCP]
        [--per-object 50] [--starts 12] [--refine-iters 30] [--refine-starts]
        [--tolerance 0.01] [--out FILE]

``--refine-starts``: every start is refined and the best fit after ICP kept
(``InferenceConfig.refine_starts``); without it the best fit before ICP is refined.

Needs the render's val split (``MINIREG_BOP_MODELS``). Results go to
``results/cascade_DATASET_val_ROW[_refined].json``. Not in the paper.
"""

import argparse
import json
import os
import platform
from pathlib import Path

import numpy as np
import torch
from rows import COLUMNS, fractions

from minireg.data.bop_synth import load_bop_synth
from minireg.data.datasets import first_per_object
from minireg.evaluate import evaluate
from minireg.experiments import SHIPPED
from minireg.inference import Registrar
from minireg.lie import transform_points
from minireg.starts import STARTS, fit_error

THRESHOLDS_MM = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0)


def fits(result, label, samples, config):
    """``(n,)`` fit error (metres) of each pair's pose of row ``label``, as the registrar sees it."""
    out = []
    for H, s in zip(result.poses[label], samples, strict=True):
        source = torch.as_tensor(s["source"], dtype=torch.float32)[:config.n_source]
        model = torch.as_tensor(s["model"], dtype=torch.float32)[:config.n_model]
        H = torch.tensor(H, dtype=torch.float32).view(4, 4)
        out.append(float(fit_error(transform_points(H[None], source[None]), model[None],
                                   config.fit_truncation)))
    return np.array(out)


def errors(result, label):
    return (np.array(result.values(label, "re_deg").tolist()),
            np.array(result.values(label, "te_cm").tolist()))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", choices=["tudl", "lmo"], default="lmo")
    ap.add_argument("--row", choices=list(SHIPPED), default="Diff-DCP")
    ap.add_argument("--per-object", type=int, default=50)
    ap.add_argument("--starts", type=int, choices=STARTS[1:], default=12)
    ap.add_argument("--refine-iters", type=int, default=30)
    ap.add_argument("--tolerance", type=float, default=0.01,
                    help="the 5-degree fraction the kept threshold may lose against every start")
    ap.add_argument("--refine-starts", action="store_true",
                    help="refine every start and keep the best fit after ICP (refine_starts)")
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    samples = first_per_object(load_bop_synth(args.dataset, "val", progress=False), args.per_object)
    ckpt = f"{args.dataset}/{SHIPPED[args.row]}"
    settings = {"refine_iters": args.refine_iters, "refine_starts": args.refine_starts}
    one = Registrar.from_checkpoint(ckpt, starts=1, **settings)
    every = Registrar.from_checkpoint(ckpt, starts=args.starts, **settings)
    print(f"{args.dataset} render, val split: {len(samples)} targets; {args.row}, 1 or "
          f"{args.starts} starts, then {args.refine_iters} ICP steps"
          + (" (every start refined)" if args.refine_starts else ""))
    result = evaluate({"one": one, "every": every}, samples, progress=False)
    fit_one, fit_every = (fits(result, k, samples, one.config) for k in ("one", "every"))
    (re1, te1), (reK, teK) = errors(result, "one"), errors(result, "every")
    ms1, msK = (result.summary(k)["time_ms"] for k in ("one", "every"))
    obj_ids = np.array([int(s["obj_id"]) for s in samples])
    rows = {"one start": {**fractions(re1, te1, obj_ids), "time_ms": ms1, "redone": 0.0},
            f"{args.starts} starts": {**fractions(reK, teK, obj_ids), "time_ms": msK,
                                      "redone": 1.0}}
    for t_mm in THRESHOLDS_MM:
        redo = fit_one > t_mm / 1000
        take = redo & (fit_every < fit_one)
        rows[f"accept_fit {t_mm:g} mm"] = {
            **fractions(np.where(take, reK, re1), np.where(take, teK, te1), obj_ids),
            "time_ms": ms1 + redo.mean() * msK, "redone": float(redo.mean()), "accept_fit": t_mm / 1000}
    best = max(r["re_5deg"] for r in rows.values())  # one start may beat them all
    ok = [label for label, r in rows.items() if r["re_5deg"] >= best - args.tolerance]
    kept = min(ok, key=lambda label: (rows[label]["time_ms"], -rows[label].get("accept_fit", 0)))
    chosen = rows[kept] if "accept_fit" in rows[kept] else None
    print(f"{'pipeline':22s} | 5deg 10deg 1cm 2cm | redone | ms (simulated for accept_fit) | "
          "5deg per object")
    for label, r in rows.items():
        cols = " ".join(f"{r[c]:.3f}" for c in COLUMNS)
        per = " ".join(f"{o}:{v:.2f}" for o, v in r["re_5deg_by_object"].items())
        print(f"{label:22s} | {cols} | {r['redone']:.2f} | {r['time_ms']:.0f} | {per}")
    correct = re1 < 5
    out = {"data": f"{args.dataset} render, val split", "pairs": len(samples), "row": args.row,
           "starts": args.starts, "refine_iters": args.refine_iters,
           "refine_starts": args.refine_starts, "tolerance": args.tolerance,
           "machine": f"{platform.machine()}, {os.cpu_count()} cores, "
                      f"{torch.get_num_threads()} torch threads",
           "fit_one_mm_quartiles": {
               "within_5deg": np.percentile(fit_one[correct] * 1000, [25, 50, 75]).tolist()
               if correct.any() else None,
               "beyond_5deg": np.percentile(fit_one[~correct] * 1000, [25, 50, 75]).tolist()
               if (~correct).any() else None},
           "rows": rows, "chosen": chosen}
    if chosen is not None:
        cascade = Registrar.from_checkpoint(ckpt, starts=args.starts, accept_fit=chosen["accept_fit"],
                                            **settings)
        real = evaluate({"cascade": cascade}, samples, progress=False)
        out["chosen_run"] = {**real.summary("cascade")}
        out["chosen_run"] = {k: v for k, v in out["chosen_run"].items() if isinstance(v, float)}
        cols = " ".join(f"{out['chosen_run'][c]:.3f}" for c in COLUMNS)
        print(f"chosen accept_fit {chosen['accept_fit'] * 1000:g} mm, run: {cols} | "
              f"{out['chosen_run']['time_ms']:.0f} ms")
    else:
        print(f"kept: {kept}; no accept_fit is within {args.tolerance} at 5 degrees of the best "
              "pipeline at less time")
    out["kept"] = kept
    name = f"cascade_{args.dataset}_val_{SHIPPED[args.row]}{'_refined' * args.refine_starts}.json"
    dest = Path(args.out or Path(__file__).parent / "results" / name)
    dest.write_text(json.dumps(out, indent=1) + "\n")
    print(f"saved {dest}")


if __name__ == "__main__":
    main()
