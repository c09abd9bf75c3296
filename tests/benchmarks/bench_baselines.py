"""Evaluate the classical baselines (Open3D) on the minireg-synth test split: Table 1 + time/pair.

Usage::

    python tests/benchmarks/bench_baselines.py [--n 0] [--out bench_baselines.json] [--repeat 1]

Uses ``minireg.data.synthetic.load_minireg_synth("test")`` (rendered on first use into
``data_dir()``); when that module or Open3D is missing it says so and exits 0. Prints the pooled
table, the per-object table and the squared-TE variant, and saves the :class:`EvalResult` JSON.
``--repeat 2`` runs the RANSAC rows again and counts the instances whose 5 deg / 1 cm outcome
changed (RANSAC is multithreaded, so seeding does not make it fully repeatable).
"""

import argparse
import platform
import sys

import torch
from tune_baselines import checked_h0  # the sibling script (this folder is on sys.path)

from minireg.baselines import BaselineConfig, classical_methods, open3d_available
from minireg.evaluate import evaluate
from minireg.tables import table


def load_test(n):
    try:
        from minireg.data.synthetic import load_minireg_synth
    except ImportError as err:
        print(f"minireg.data.synthetic is unavailable ({err}); nothing to benchmark")
        return None
    samples = [dict(s) for s in load_minireg_synth("test", progress=True).samples]
    return checked_h0(samples[:n] if n else samples)


def outcome_changes(first, second, method):
    """Instances whose (RE < 5 deg, TE < 1 cm) pass/fail differs between two runs."""
    def passed(res):
        re, te = res.values(method, "re_deg"), res.values(method, "te_cm")
        return torch.stack([re < 5, te < 1])
    return int((passed(first) != passed(second)).any(0).sum())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=0, help="first n test pairs (0: all)")
    ap.add_argument("--out", default="bench_baselines.json")
    ap.add_argument("--repeat", type=int, default=1, help="runs of the RANSAC rows")
    args = ap.parse_args()
    if not open3d_available():
        print("Open3D is not installed (pip install \"minireg[baselines]\"); nothing to benchmark")
        return 0
    samples = load_test(args.n)
    if samples is None:
        return 0
    print(f"{len(samples)} test pairs; {platform.processor() or platform.machine()}, "
          f"torch {torch.__version__}; config {BaselineConfig()}")
    result = evaluate(classical_methods(), samples, name="minireg-synth")
    print(table(result, show_add=True))
    print(table(result, te_field="te2_cm2", show_time=False))
    print(table(result, per_object=True, show_time=False))
    result.to_json(args.out)
    print("saved", args.out)
    ransac = {k: v for k, v in classical_methods().items() if k.startswith("RANSAC")}
    for run in range(1, args.repeat):
        again = evaluate(ransac, samples, name=f"repeat {run}")
        for name in ransac:
            print(f"{name}, run {run + 1}: {outcome_changes(result, again, name)} of "
                  f"{len(samples)} instances changed their 5 deg / 1 cm outcome")
        print(table({"run 1": result, f"run {run + 1}": again}, show_time=False))
    return 0


if __name__ == "__main__":
    sys.exit(main())
