"""The ``minireg`` command line: ``train``, ``eval`` and ``synth``.

Only this module parses flags; everything it does is a library call a notebook can make too.
"""

import argparse
import json
import shlex
import sys
import time
from pathlib import Path

TRAIN_SPLITS = {"tudl": "train_real", "lm": "train_pbr", "lmo": "train_pbr", "synth": "train"}


def _samples(dataset, root, split, limit=None, seed=0):
    """Pairs for ``dataset`` (``synth`` or a BOP dataset under ``root``) and a label saying which."""
    if dataset == "synth":
        from .data.synthetic import load_minireg_synth

        pairs = load_minireg_synth(split="test" if split == "test" else "train")
    else:
        if root is None:
            raise SystemExit(f"--dataset {dataset} needs --root DIR (the BOP dataset folder); "
                             f"download it with data_scripts/download_bop.py --dataset {dataset}")
        from .data.pairs import build_pairs

        targets = "test_targets_bop19.json" if split == "test" else None
        pairs = build_pairs(root, split=split, targets=targets, seed=seed)
    samples = list(pairs.samples)
    if limit:
        samples = samples[:limit]
    return samples, pairs


def cmd_train(args):
    from .diffusion import DiffusionConfig
    from .train import TrainConfig, train

    net_kwargs = json.loads(args.net_kwargs) if args.net_kwargs else {}
    diffusion = DiffusionConfig(schedule=args.schedule, T=args.T, gamma=args.gamma,
                                gamma_trans=args.gamma_trans, gamma_rot=args.gamma_rot,
                                inference_steps=args.inference_steps)
    config = TrainConfig(model=args.model, mode=args.mode, epochs=args.epochs,
                         batch_size=args.batch_size, lr=args.lr, seed=args.seed,
                         diffusion=diffusion, net_kwargs=net_kwargs, max_minutes=args.max_minutes)
    split = args.split or TRAIN_SPLITS.get(args.data if args.data == "synth" else args.dataset)
    samples, _ = _samples("synth" if args.data == "synth" else args.dataset,
                              None if args.data == "synth" else args.data, split, args.limit,
                              args.seed)
    from .data.dataset import Augment, PairDataset

    dataset = PairDataset(samples, n_source=args.n_source, n_model=args.n_model,
                          augment=None if args.no_augment else Augment(), seed=args.seed)
    print(f"training {args.model} ({args.mode}) on {len(dataset)} pairs from {args.data}:{split}")
    net, log = train(config, dataset, out_dir=args.out, resume=args.resume)
    if args.export:
        _export(args, net, config, log, samples, split)
    return 0


def _export(args, net, config, log, samples, split):
    """Save a shipped-style checkpoint with its card; test metrics are added by ``eval --card``."""
    import platform

    from .inference import save_checkpoint

    path = Path(args.export)
    if not path.suffix:
        from .inference import CHECKPOINT_DIR

        path = CHECKPOINT_DIR / f"{args.export}.pt"
    card = {
        "name": path.stem, "model": config.model, "mode": config.mode,
        "parameters": sum(p.numel() for p in net.parameters()),
        "net_config": net.config(), "train_config": log["config"],
        "data": {"dataset": args.data, "split": split, "pairs": len(samples)},
        "points": {"n_source": args.n_source, "n_model": args.n_model},
        "epochs_completed": len(log["epochs"]), "final_loss": log["epochs"][-1]["loss"],
        "wall_minutes": round(log["wall_s"] / 60, 2),
        "machine": f"{platform.machine()}, {log['threads']} torch threads, torch {log['torch']}",
        "command": shlex.join(["minireg", *sys.argv[1:]]),
    }
    save_checkpoint(path, net, config.model, config.diffusion, card)
    print(f"wrote {path} and its card {path.with_suffix('.json').name}")


def cmd_eval(args):
    from .evaluate import evaluate, table
    from .inference import shipped_methods

    if args.batch_size < 1:
        raise SystemExit(f"--batch-size must be >= 1, got {args.batch_size}")
    samples, _ = _samples(args.dataset, args.root, "test", args.limit)
    methods, missing = shipped_methods(args.methods)
    if missing:
        print(f"note: no shipped checkpoint for {', '.join(missing)}")
    if not args.no_baselines:
        from .baselines import classical_methods

        try:
            classical = classical_methods()
        except ImportError as e:
            print(f"note: classical baselines skipped: {e}")
            classical = {}
        methods.update({k: v for k, v in classical.items()
                        if not args.methods or k in args.methods})
    if not methods:
        raise SystemExit("nothing to evaluate: no checkpoints and no baselines")
    label = {"synth": "minireg-synth", "tudl": "TUD-L", "lm": "LINEMOD", "lmo": "Occluded-LINEMOD"}
    name = label[args.dataset]
    print(f"evaluating {len(methods)} methods on {len(samples)} {name} test pairs")
    t0 = time.perf_counter()
    result = evaluate(methods, samples, progress=not args.quiet, batch_size=args.batch_size)
    print(table({name: result}))
    for plain in ("DCP", "RPMNet"):
        if {plain, f"Diff-{plain}"} <= set(result.methods):
            print(_paired_line(result, plain, f"Diff-{plain}"))
    if args.batch_size > 1:
        stacked = [m for m, b in result.batch_sizes.items() if b > 1]
        print(f"ms: time per pair; {', '.join(stacked)} ran {args.batch_size} pairs per call "
              "(throughput), the others one pair per call (latency)")
    if args.per_object:
        print(table({name: result}, per_object=True))
    if args.update_cards:
        _update_cards(result, name, len(samples))
    if args.out:
        result.to_json(args.out)
        print(f"saved per-instance results to {args.out}")
    print(f"total {time.perf_counter() - t0:.0f} s")
    return 0


def _paired_line(result, plain, diff):
    """How the ``Diff-`` row differs from its plain row at 5 deg and 1 cm, on the same pairs."""
    parts = []
    for field, threshold, unit in (("re_deg", 5, " deg"), ("te_cm", 1, " cm")):
        b = result.paired_bootstrap(plain, diff, field, threshold)
        parts.append(f"{threshold}{unit} {b['diff']:+.2f} ({b['low']:+.2f}..{b['high']:+.2f}; "
                     f"{b['only_b']} pairs gained, {b['only_a']} lost)")
    return f"{diff} vs {plain}, 95% paired-bootstrap interval: " + ", ".join(parts)


def _update_cards(result, dataset, n_pairs):
    """Write each shipped checkpoint's test metrics into its JSON card."""
    from .inference import CHECKPOINT_DIR, SHIPPED

    for row, ckpt in SHIPPED.items():
        if row not in result.methods:
            continue
        path = CHECKPOINT_DIR / f"{ckpt}.json"
        card = json.loads(path.read_text())
        s = result.summary(row)
        card["test_metrics"] = {"dataset": dataset, "split": "test", "pairs": n_pairs,
                                **{k: round(v, 4) for k, v in s.items() if isinstance(v, float)}}
        path.write_text(json.dumps(card, indent=1) + "\n")
        print(f"updated {path.name}")


def cmd_synth(args):
    from .data.synthetic import ensure_minireg_synth

    for split in args.split:
        print(ensure_minireg_synth(split=split))
    return 0


def build_parser():
    p = argparse.ArgumentParser(prog="minireg", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    t = sub.add_parser("train", help="train a surrogate (Alg. 1); see minireg.train")
    t.add_argument("--model", choices=["dcp", "rpmnet"], default="dcp")
    t.add_argument("--mode", choices=["plain", "diffaug", "diffusion"], default="diffusion")
    t.add_argument("--data", default="synth",
                   help="'synth' (minireg-synth) or a BOP dataset folder (with --dataset)")
    t.add_argument("--dataset", choices=["tudl", "lm", "lmo"], default="tudl",
                   help="which BOP dataset --data points at (chooses the training split)")
    t.add_argument("--split", default=None, help="override the training split folder")
    t.add_argument("--epochs", type=int, default=20)
    t.add_argument("--batch-size", type=int, default=32)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--schedule", choices=["cosine", "linear"], default="cosine")
    t.add_argument("--T", type=int, default=200)
    t.add_argument("--gamma", type=float, default=0.1)
    t.add_argument("--gamma-trans", type=float, default=None)
    t.add_argument("--gamma-rot", type=float, default=None)
    t.add_argument("--inference-steps", type=int, default=5)
    t.add_argument("--net-kwargs", default=None, help="JSON dict of network constructor arguments")
    t.add_argument("--max-minutes", type=float, default=None, help="wall-time budget")
    t.add_argument("--limit", type=int, default=None, help="use only the first N pairs")
    t.add_argument("--n-source", type=int, default=None,
                   help="source points per training pair (a fresh random subset each epoch)")
    t.add_argument("--n-model", type=int, default=None, help="model points per training pair")
    t.add_argument("--no-augment", action="store_true")
    t.add_argument("--out", default="runs/latest", help="run folder (last.pt, log.json)")
    t.add_argument("--resume", action="store_true")
    t.add_argument("--export", default=None,
                   help="checkpoint name (into minireg/checkpoints) or path to write at the end")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("eval", help="evaluate shipped checkpoints and baselines (Table 1 layout)")
    e.add_argument("--dataset", choices=["synth", "tudl", "lm", "lmo"], default="synth")
    e.add_argument("--root", default=None, help="BOP dataset folder for tudl/lm/lmo")
    e.add_argument("--methods", nargs="*", default=None, help="row names to run (default: all)")
    e.add_argument("--no-baselines", action="store_true")
    e.add_argument("--limit", type=int, default=None)
    e.add_argument("--batch-size", type=int, default=1,
                   help="pairs per call for the learned methods (time per pair = throughput)")
    e.add_argument("--per-object", action="store_true")
    e.add_argument("--out", default=None, help="save per-instance results as JSON")
    e.add_argument("--quiet", action="store_true")
    e.add_argument("--update-cards", action="store_true",
                   help="write the shipped checkpoints' test metrics into their cards")
    e.set_defaults(func=cmd_eval)

    s = sub.add_parser("synth", help="generate the minireg-synth benchmark into the data directory")
    s.add_argument("--split", nargs="+", default=["test"], choices=["train", "test"])
    s.set_defaults(func=cmd_synth)
    return p


def main(argv=None):
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
