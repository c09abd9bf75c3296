"""Training throughput before and after: one Alg. 1 step of the plain per-pair loop, written with
only the calls that minireg has had since its first networks (``build_surrogate``,
``training_inputs``, ``surrogate_l1_loss``), so the same file runs in a checkout of an older
commit and measures that commit's code.

Rows: DCP and RPMNet with their default configs, diffused inputs, the Eq. 13 loss, backward and
Adam, at the paper's N = 512 / M = 1024 points and batch 32, every pair's model encoded by
itself (what the old loop did; ``bench_train.py`` has the newer options: shared model
encodings, PPF and histogram features).

Usage::

    python tests/benchmarks/bench_train_step.py [--threads 1] [--repeats 5] [--out FILE]
    # the same code at an older commit, into its own file:
    git worktree add /tmp/old 4fb7f62 && cd /tmp/old && \\
        python /path/to/minireg/tests/benchmarks/bench_train_step.py --out /tmp/before.json

Prints a table and writes JSON (default ``tests/benchmarks/results/bench_train_step.json``), with
the commit of the ``minireg`` that was imported. Times are the fastest of ``--repeats`` steps after
two warm-up steps, with the median beside it.
"""

import argparse
import json
import os
import platform
import subprocess
from pathlib import Path
from types import SimpleNamespace

import torch
from timing import add_train_step_args, train_step_row  # imports no minireg: runs at any commit

import minireg
from minireg.diffusion import DiffusionConfig
from minireg.lie import transform_points
from minireg.losses import surrogate_l1_loss
from minireg.nets import build_surrogate
from minireg.train import training_inputs

try:  # where random_se3 lives since 2026-12-24; older commits have it in minireg.lie
    from minireg.lie_sampling import random_se3
except ImportError:
    from minireg.lie import random_se3

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_train_step.json"


def _commit():
    """The git commit of the imported ``minireg`` (the checkout being measured)."""
    here = Path(minireg.__file__).resolve().parent
    out = subprocess.run(["git", "-C", str(here), "rev-parse", "--short", "HEAD"],
                         capture_output=True, text=True, check=False)
    return out.stdout.strip() or "unknown"


def bench(name, args):
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    net = build_surrogate(name).train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    # the fields training_inputs reads, in every version: no first-step oversampling
    config = SimpleNamespace(mode="diffusion", diffusion=DiffusionConfig(), first_step_fraction=0.0)
    schedule = config.diffusion.train_schedule()
    model = 0.1 * torch.randn(args.batch, args.n_model, 3, generator=g)  # ~20 cm clouds
    H0 = random_se3(args.batch, 0.05, generator=g)
    source = transform_points(torch.linalg.inv(H0), model[:, :args.n_source])
    batch = {"source": source, "model": model, "H0": H0}

    def step():
        X_t, target = training_inputs(batch, config, schedule, g)
        loss = surrogate_l1_loss(net(X_t, model), target, X_t)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return train_step_row(step, net, args.batch, args.repeats, net=name)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_train_step_args(p)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    commit = _commit()
    rows = [bench(name, args) for name in ("dcp", "rpmnet")]
    print(f"minireg at {commit}: batch {args.batch}, {args.n_source} / {args.n_model} points, "
          f"{args.threads} CPU thread(s)")
    print(f"{'net':<8}{'params':>8}{'step s':>9}{'median':>9}{'pairs/s':>9}")
    for r in rows:
        print(f"{r['net']:<8}{r['parameters']:>8}{r['step_min_s']:>9.2f}{r['step_median_s']:>9.2f}"
              f"{r['pairs_per_s']:>9.1f}")
    meta = {"commit": commit, "threads": args.threads, "batch": args.batch,
            "n_source": args.n_source, "n_model": args.n_model, "repeats": args.repeats,
            "machine": f"{platform.machine()} {os.cpu_count()} cores", "torch": torch.__version__}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    main()
