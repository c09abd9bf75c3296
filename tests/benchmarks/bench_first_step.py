"""Where a surrogate fails on poses far from the identity: its first step, or its fixed point.

On a render's **val** split (never test: choices are made here), for each checkpoint:

* **first step**: one call from the scan as it is (the identity: what plain training sees and
  where the reverse process starts). The fraction of targets it brings within 5 and 30 degrees
  (30: the basin later steps can refine from), its median rotation error.
* **fixed point**: one call on the scan already moved to its true pose. A good surrogate stays
  there; we report how far it moves the scan (degrees, and the scan centroid in cm) and the
  cosine between that centroid move and the direction to the model's centroid (near 1: the
  estimate is pulled towards the middle of the complete model).
* **reverse process**: ``--steps`` reverse steps (Alg. 2), the row ``minireg eval`` reports.

Each row also holds the three per object (``by_object``; printed with ``--by-object``).

    python tests/benchmarks/bench_first_step.py [--dataset tudl|lmo] [--per-object 30]
        [--steps 5] [--checkpoints PATH ...] [--beta-scale 1 2 4 8] [--tag TEXT] [--out FILE]
        [--by-object] [--num-iter 2 3 5]

``--beta-scale``: RPMNet checkpoints are also run with their predicted inverse temperature beta
multiplied by each factor (sharper soft matches), a row each: does sharper matching remove a
fixed point's pull towards the model's centre?

``--num-iter``: RPMNet checkpoints are also run with that many inner iterations per reverse step
(``RPMNet.reverse_kwargs``; the one-step call keeps ``num_iter_eval``), a row each: the setting a
checkpoint may store as ``num_iter_reverse``.

Default checkpoints: the dataset's shipped folder (``minireg/checkpoints/DATASET/*.pt``). Needs
the render's val split (``MINIREG_BOP_MODELS``). Rows are named ``folder/file.pt`` (``@TAG`` with
``--tag``, e.g. the commit of weights since replaced) and added to
``results/first_step_DATASET_val.json``, which keeps the rows of earlier runs on the same targets.
"""

import argparse
import json
import math
from pathlib import Path

import torch

from minireg.checkpoint import CHECKPOINT_DIR, load_checkpoint
from minireg.data.bop_synth import load_bop_synth
from minireg.data.datasets import first_per_object
from minireg.inference import Registrar
from minireg.lie import transform_points
from minireg.metrics import pose_errors, rotation_error_deg


class ScaledAnnealing(torch.nn.Module):
    """RPMNet's annealing net with its ``beta`` multiplied by ``scale`` (``alpha`` unchanged)."""

    def __init__(self, annealing, scale):
        super().__init__()
        self.inner, self.scale = annealing, scale

    def pool(self, points, flag):
        return self.inner.pool(points, flag)

    def forward(self, source_pool, model_pool):
        beta, alpha = self.inner(source_pool, model_pool)
        return self.scale * beta, alpha


def _variants(path, scales, iters, tag=None):
    """``(label, net, diffusion, reverse kwargs)`` for a checkpoint, and for RPMNet its
    beta-scaled copies and its runs with other inner iterations per reverse step."""
    label = f"{Path(path).parent.name}/{Path(path).name}" + (f"@{tag}" if tag else "")
    net, diffusion, _ = load_checkpoint(path)
    yield label, net, diffusion, None
    rpmnet = hasattr(net, "annealing")
    for scale in scales if rpmnet else ():
        if scale != 1:
            scaled, _, _ = load_checkpoint(path)
            scaled.annealing = ScaledAnnealing(scaled.annealing, scale)
            yield f"{label} beta x{scale:g}", scaled, diffusion, None
    for n in iters if rpmnet else ():
        yield f"{label} num_iter {n}", net, diffusion, {"num_iter": n}


def _median(values):
    return float(torch.tensor(values).median())


def at_true_pose(sample):
    """``(X (1, N, 3), model (1, M, 3))``: the sample's scan moved to its true pose, and its model."""
    source = torch.as_tensor(sample["source"], dtype=torch.float32)[None]
    model = torch.as_tensor(sample["model"], dtype=torch.float32)[None]
    return transform_points(torch.as_tensor(sample["H0"], dtype=torch.float32)[None], source), model


def fixed_point_row(H, X, model):
    """How far one estimate ``H (1, 4, 4)`` moves the scan ``X`` from its true pose: ``(rotation
    deg, centroid cm, cos of the centroid move to the direction of the model centroid)``."""
    moved = transform_points(H, X).mean(1) - X.mean(1)
    centre = model.mean(1) - X.mean(1)
    cos = torch.nn.functional.cosine_similarity(moved, centre).item()
    return rotation_error_deg(H[0, :3, :3], torch.eye(3)).item(), 100 * moved.norm().item(), cos


def fixed_point(net, samples):
    """One call at the true pose, per sample: :func:`fixed_point_row`."""
    rows = []
    for s in samples:
        X, model = at_true_pose(s)
        with torch.no_grad():
            rows.append(fixed_point_row(net(X, model, **net.reverse_kwargs(1)), X, model))
    return rows


def reverse(net, diffusion, samples, steps, surrogate_kwargs=None):
    """``(rotation errors deg, translation errors cm)`` of a ``steps``-step registration per
    sample; a prediction that is not a pose counts as 180 deg and 100 cm."""
    registrar = Registrar(net, diffusion, steps=steps, surrogate_kwargs=surrogate_kwargs)
    re, te = [], []
    with torch.no_grad():
        for s in samples:
            err = pose_errors(registrar(s["source"], s["model"]), s)
            r, t = err.re_deg.item(), err.te_cm.item()
            re.append(r if math.isfinite(r) else 180.0)
            te.append(t if math.isfinite(t) else 100.0)
    return re, te


def _fixed_summary(fixed):
    return {"moved_deg": _median([r[0] for r in fixed]), "moved_cm": _median([r[1] for r in fixed]),
            "cos_to_model_centre": _median([r[2] for r in fixed])}


def _row(first, fixed, rev, keep=None):
    """The row's three summaries over the samples ``keep`` (indices; default all)."""
    keep = range(len(fixed)) if keep is None else keep

    def pick(errors):
        return [[e[i] for i in keep] for e in errors]

    return {"first_step": _summary(*pick(first)), "fixed_point": _fixed_summary(pick([fixed])[0]),
            "reverse": _summary(*pick(rev))}


def _line(label, row):
    f, x, r = row["first_step"], row["fixed_point"], row["reverse"]
    return (f"{label:30s} | {f['5deg']:.2f} {f['30deg']:.2f} {f['median_deg']:6.1f} "
            f"{f['median_cm']:5.2f} | {x['moved_deg']:5.1f} {x['moved_cm']:4.2f} "
            f"{x['cos_to_model_centre']:5.2f} | {r['5deg']:.2f} {r['30deg']:.2f} "
            f"{r['median_deg']:6.1f} {r['1cm']:.2f} {r['median_cm']:5.2f}")


def _summary(re, te):
    return {"5deg": sum(e < 5 for e in re) / len(re), "30deg": sum(e < 30 for e in re) / len(re),
            "median_deg": _median(re), "1cm": sum(e < 1 for e in te) / len(te),
            "median_cm": _median(te)}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", choices=["tudl", "lmo"], default="tudl")
    ap.add_argument("--per-object", type=int, default=30)
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--checkpoints", nargs="+", default=None)
    ap.add_argument("--beta-scale", nargs="+", type=float, default=[])
    ap.add_argument("--tag", default=None)
    ap.add_argument("--out", default=None)
    ap.add_argument("--num-iter", nargs="+", type=int, default=[])
    ap.add_argument("--by-object", action="store_true", help="also print each object's row")
    args = ap.parse_args()
    torch.set_num_threads(1)
    paths = args.checkpoints or sorted(str(p) for p in (CHECKPOINT_DIR / args.dataset).glob("*.pt"))
    samples = first_per_object(load_bop_synth(args.dataset, "val", progress=False), args.per_object)
    out = {"data": f"{args.dataset} render, val split", "pairs": len(samples),
           "steps": args.steps, "checkpoints": {}}
    dest = Path(args.out or Path(__file__).parent / "results" / f"first_step_{args.dataset}_val.json")
    saved = json.loads(dest.read_text()) if dest.exists() else {}
    if (saved.get("data"), saved.get("pairs"), saved.get("steps")) == (out["data"], out["pairs"],
                                                                       out["steps"]):
        out["checkpoints"] = saved["checkpoints"]  # same targets: earlier rows stay
    print(f"{out['data']}: {len(samples)} targets ({args.per_object} per object)")
    print(f"{'checkpoint':30s} | first step: 5deg <30deg median-deg median-cm | fixed point: "
          f"deg cm cos | {args.steps} steps: 5deg <30deg median-deg 1cm median-cm")
    variants = (v for p in paths for v in _variants(p, args.beta_scale, args.num_iter, args.tag))
    one_call = {}  # id(net) -> (fixed point, first step): --num-iter rows share their network's
    for label, net, diffusion, kwargs in variants:
        if id(net) not in one_call:
            one_call[id(net)] = fixed_point(net, samples), reverse(net, diffusion, samples, 1)
        fixed, first = one_call[id(net)]
        rev = reverse(net, diffusion, samples, args.steps, kwargs)
        row = _row(first, fixed, rev)
        objects = sorted({s["obj_id"] for s in samples})
        row["by_object"] = {str(o): _row(first, fixed, rev, [i for i, s in enumerate(samples)
                                                             if s["obj_id"] == o])
                            for o in objects}
        out["checkpoints"][label] = row
        print(_line(label, row), flush=True)
        for o in objects if args.by_object else ():
            print(_line(f"  obj {o}", row["by_object"][str(o)]), flush=True)
    dest.write_text(json.dumps(out, indent=1) + "\n")
    print(f"saved {dest}")


if __name__ == "__main__":
    main()
