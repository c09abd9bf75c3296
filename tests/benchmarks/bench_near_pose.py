"""Can a surrogate learn its fixed point? A fresh network trained near the data pose, or over all t.

``bench_first_step.py`` finds the TUD-L RPMNet checkpoints' fixed point far from the true pose:
one call at the true pose pulls the scan towards the model's centroid, as an untrained network
does (nearly uniform matches). This probe asks whether the network can learn that fixed point at
all. Two fresh networks (same seed, same training pairs and batches) are trained for ``--steps``
Adam steps on the render's **train** split with Alg. 1's diffusion, one drawing
``t ~ U{1..--t-max}`` (``X_t`` near the data pose), the other ``t ~ U{1..T}`` (Alg. 1). Every
``--every`` steps both are measured on the **val** split at the true pose: how far one call moves
the scan (median degrees and centroid cm, as ``bench_first_step``) and the fraction of scan points
whose strongest soft match lies within 1 cm of them (median over targets).

    python tests/benchmarks/bench_near_pose.py [--dataset tudl] [--surrogate rpmnet]
        [--net-kwargs JSON] [--steps 150] [--batch 16] [--t-max 20] [--match-weight 0.1]
        [--per-object 5] [--every 50] [--checkpoints PATH ...] [--out FILE]

``--checkpoints``: trained checkpoints measured the same way on the same targets (``--steps 0``
measures only them). Needs the render's train and val splits (``MINIREG_BOP_MODELS``). Results:
``results/near_pose_DATASET_val.json``, one entry per surrogate, kwargs and match weight, and the
checkpoints under ``"checkpoints"`` (``@COMMIT``: weights since replaced).
"""

import argparse
import json
import time
from pathlib import Path

import torch
from bench_first_step import _median, at_true_pose, fixed_point_row

from minireg.checkpoint import load_checkpoint
from minireg.data.bop_synth import load_bop_synth
from minireg.data.datasets import first_per_object
from minireg.diffusion import DiffusionConfig, q_sample
from minireg.lie import se3_inverse, transform_points
from minireg.losses import correspondence_loss, surrogate_l1_loss
from minireg.nets import build_surrogate
from minireg.train import collate


def measure(net, samples, radius=0.01):
    """One call per sample at the true pose: the medians of how far it moves the scan
    (:func:`fixed_point_row`) and of the fraction of scan points whose strongest soft match is a
    model point within ``radius`` metres of them."""
    net.eval()
    rows, hits = [], []
    for s in samples:
        X, model = at_true_pose(s)
        with torch.no_grad():
            H, log_matches = net(X, model, return_matches=True, **net.reverse_kwargs(1))
        rows.append(fixed_point_row(H, X, model))
        best = model[0][log_matches[0].argmax(-1)]  # (N, 3)
        hits.append(((best - X[0]).norm(dim=-1) < radius).float().mean().item())
    net.train()
    return {"moved_deg": _median([r[0] for r in rows]), "moved_cm": _median([r[1] for r in rows]),
            "hit_1cm": _median(hits)}


def run(args, train, val, t_max):
    """Train a fresh network with ``t ~ U{1..t_max}``; its measurements every ``args.every``."""
    torch.manual_seed(0)
    net = build_surrogate(args.surrogate, **args.net_kwargs).train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    diffusion = DiffusionConfig()
    schedule = diffusion.train_schedule()
    pairs, noise = torch.Generator().manual_seed(0), torch.Generator().manual_seed(1)
    history, start = [], time.perf_counter()
    for step in range(args.steps + 1):
        if step % args.every == 0:
            history.append({"step": step, **measure(net, val),
                            "minutes": round((time.perf_counter() - start) / 60, 1)})
            print(f"t <= {t_max}", history[-1], flush=True)
        if step == args.steps:
            break
        batch = collate([train[int(i)] for i in
                         torch.randint(0, len(train), (args.batch,), generator=pairs)])
        t = torch.randint(1, t_max + 1, (args.batch,), generator=noise)
        H_t = q_sample(batch["H0"], t, schedule, diffusion, noise)
        X_t = transform_points(H_t, batch["source"])
        target = batch["H0"] @ se3_inverse(H_t)
        H, log_matches = net(X_t, batch["model"], return_matches=True)
        loss = surrogate_l1_loss(H, target, X_t) + args.match_weight * correspondence_loss(
            log_matches, target, X_t, batch["model"], 0.02)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return history


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--dataset", default="tudl", choices=["tudl", "lmo"])
    p.add_argument("--surrogate", default="rpmnet")
    p.add_argument("--net-kwargs", type=json.loads, default={"features": "hist+xyz", "radius": None})
    p.add_argument("--steps", type=int, default=150)
    p.add_argument("--batch", type=int, default=16)
    p.add_argument("--t-max", type=int, default=20)
    p.add_argument("--match-weight", type=float, default=0.1)
    p.add_argument("--per-object", type=int, default=5)
    p.add_argument("--every", type=int, default=50)
    p.add_argument("--checkpoints", nargs="*", default=[])
    p.add_argument("--out", default=None)
    args = p.parse_args()
    torch.set_num_threads(1)
    train = load_bop_synth(args.dataset, "train", progress=False)
    val = first_per_object(load_bop_synth(args.dataset, "val", progress=False), args.per_object)
    dest = Path(args.out or Path(__file__).parent / "results" / f"near_pose_{args.dataset}_val.json")
    saved = json.loads(dest.read_text()) if dest.exists() else {}
    for path in args.checkpoints:
        label = f"{Path(path).parent.name}/{Path(path).name}"
        saved.setdefault("checkpoints", {})[label] = measure(load_checkpoint(path)[0], val)
        print(label, saved["checkpoints"][label], flush=True)
    if args.steps:
        T = DiffusionConfig().T
        saved[f"{args.surrogate} {json.dumps(args.net_kwargs, sort_keys=True)} "
              f"match_weight={args.match_weight}"] = {
            "surrogate": args.surrogate, "net_kwargs": args.net_kwargs, "steps": args.steps,
            "batch": args.batch, "match_weight": args.match_weight, "val_targets": len(val),
            "threads": 1, "runs": {f"t<={t}": run(args, train, val, t) for t in (args.t_max, T)}}
    dest.write_text(json.dumps(saved, indent=1) + "\n")
    print("wrote", dest)


if __name__ == "__main__":
    main()
