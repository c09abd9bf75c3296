"""Paired bootstrap between rows of two ``minireg eval --out`` runs on the same targets.

A row shipped after a table's run is scored in a run of its own; this pairs it with a row of the
earlier run, target by target (the targets must be the same, in the same order: checked), at the
four Table 1 thresholds (:func:`minireg.metrics.paired_bootstrap`, 95%).

    python tests/benchmarks/paired_runs.py A.json ROW_A B.json ROW_B

prints ``ROW_B`` minus ``ROW_A`` (ROW_A of run A against ROW_B of run B; the same name may appear
in both). Nothing is written: the results files that quote it name this command.
"""

import argparse

from rows import THRESHOLDS

from minireg.metrics import paired_bootstrap
from minireg.results import EvalResult


def targets(result):
    return [(i["scene_id"], i["im_id"], i["obj_id"], i.get("inst_id")) for i in result.instances]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run_a")
    ap.add_argument("row_a")
    ap.add_argument("run_b")
    ap.add_argument("row_b")
    args = ap.parse_args()
    a, b = EvalResult.from_json(args.run_a), EvalResult.from_json(args.run_b)
    if targets(a) != targets(b):
        raise SystemExit(f"{args.run_a} and {args.run_b} hold different targets: not paired")
    print(f"{args.row_b} ({args.run_b}) minus {args.row_a} ({args.run_a}), {len(a.instances)} targets:")
    for field, threshold, label in THRESHOLDS.values():
        r = paired_bootstrap(a.values(args.row_a, field), b.values(args.row_b, field), threshold)
        print(f"  {label}: {r['diff']:+.3f} ({r['low']:+.3f}..{r['high']:+.3f}; "
              f"{r['only_b']} gained, {r['only_a']} lost)")


if __name__ == "__main__":
    main()
