"""Training throughput: pairs per second of one Alg. 1 step (diffused inputs, Eq. 13 loss,
backward, Adam) at the paper's N = 512 source / M = 1024 model points, batch 32.

Rows: each surrogate configuration, with the model cloud encoded once per pair (the plain loop)
and once per distinct object of the batch (``TrainConfig.share_models``; ``--objects`` distinct
objects per batch: TUD-L has 3, LM-O's training objects 14).

Usage::

    python tests/benchmarks/bench_train.py [--threads 1] [--repeats 5] [--objects 3] [--out FILE]
        [--device cuda]   # on a GPU: what one epoch of a real train_real download costs there

Prints a table and writes JSON (default ``tests/benchmarks/results/bench_train.json``). Times are
the fastest of ``--repeats`` steps after two warm-up steps (the machine is shared: the minimum is
the best estimate of the uncontended cost), with the median beside it.
"""

import argparse
import json
import os
import platform
from pathlib import Path

import torch
from timing import add_train_step_args, train_step_row

from minireg.diffusion import DiffusionConfig
from minireg.lie import transform_points
from minireg.lie_sampling import random_se3
from minireg.losses import surrogate_l1_loss
from minireg.nets import build_surrogate
from minireg.train import TrainConfig, _predict, training_inputs

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_train.json"
ROWS = [("dcp", {}), ("dcp", {"features": "hist+xyz"}), ("rpmnet", {}),
        ("rpmnet", {"features": "hist+xyz", "context_heads": 2})]


def _batch(batch, n_source, n_model, objects, generator):
    """Pairs of ``objects`` distinct model clouds (~20 cm), each pair with its own pose."""
    models = 0.1 * torch.randn(objects, n_model, 3, generator=generator)
    obj_id = torch.arange(batch) % objects
    H0 = random_se3(batch, 0.05, generator=generator)
    source = transform_points(torch.linalg.inv(H0), models[obj_id][:, :n_source])
    return {"source": source, "model": models[obj_id], "H0": H0, "obj_id": obj_id + 1}


def bench(name, kwargs, share, args):
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    net = build_surrogate(name, **kwargs).train().to(args.device)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    config = TrainConfig(surrogate=name, net_kwargs=kwargs, share_models=share)
    schedule = DiffusionConfig().train_schedule()
    batch = {k: v.to(args.device) for k, v in
             _batch(args.batch, args.n_source, args.n_model, args.objects, g).items()}

    def step():
        X_t, target = training_inputs(batch, config, schedule, g)
        loss = surrogate_l1_loss(_predict(net, net, batch, X_t, share)[0], target, X_t)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if args.device.startswith("cuda"):
            torch.cuda.synchronize()  # time the work, not its launch

    return train_step_row(step, net, args.batch, args.repeats, net=name, share_models=share)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_train_step_args(p)
    p.add_argument("--objects", type=int, default=3)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    p.add_argument("--device", default="cpu", help="cpu or cuda[:i]")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    rows = [bench(name, kw, share, args) for name, kw in ROWS for share in (False, True)]
    print(f"batch {args.batch}, {args.n_source} / {args.n_model} points, {args.objects} objects "
          f"per batch, {args.device}, {args.threads} CPU thread(s)")
    print(f"{'net':<8}{'features':<10}{'shared':<8}{'params':>8}{'step s':>9}{'median':>9}"
          f"{'pairs/s':>9}")
    for r in rows:
        feats = r["config"]["features"]
        print(f"{r['net']:<8}{feats:<10}{'yes' if r['share_models'] else 'no':<8}"
              f"{r['parameters']:>8}{r['step_min_s']:>9.2f}{r['step_median_s']:>9.2f}"
              f"{r['pairs_per_s']:>9.1f}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"device": args.device, "threads": args.threads, "batch": args.batch, "n_source": args.n_source,
            "n_model": args.n_model, "objects": args.objects, "repeats": args.repeats,
            "machine": f"{platform.machine()} {os.cpu_count()} cores", "torch": torch.__version__}
    args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
