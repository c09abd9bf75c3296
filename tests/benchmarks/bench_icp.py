"""The cost of minireg's batched ICP (:mod:`minireg.icp`) for a registrar's batches: ``B`` pairs,
each with ``K`` copies of its model (``K`` starts, or the six turns of ``refine_turns_deg``).

Synthetic clouds (an ellipsoid-like model of 1024 points, 512 scan points), the starts within a
few degrees and 1 cm of the truth ("near": ICP converges in a few steps) or turned at random
("far": most run all 30 steps), one thread. ``--against REV`` times :mod:`minireg.icp` as it was at
the git revision ``REV`` too, in alternation on the same inputs, and prints the largest pose
difference between the two.

    python tests/benchmarks/bench_icp.py [--against REV] [--repeats 5] [--out FILE]

Results go to ``results/bench_icp.json``.
"""

import argparse
import importlib.util
import itertools
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from minireg import icp as icp_now
from minireg.lie import se3_inverse, so3_exp, transform_points
from minireg.lie_sampling import random_se3, random_so3

ROOT = Path(__file__).resolve().parents[2]
CASES = ((1, 6), (1, 12), (8, 12))  # (pairs B, copies K)


def icp_at(rev):
    """:mod:`minireg.icp` as of git revision ``rev``, imported from a temporary file."""
    text = subprocess.run(["git", "show", f"{rev}:minireg/icp.py"], cwd=ROOT, check=True,
                          capture_output=True, text=True).stdout
    text = text.replace("from .", "from minireg.")
    path = Path(tempfile.mkdtemp()) / "icp_then.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("icp_then", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def inputs(B, K, far, seed=0):
    """Scans, models and starts; ``far``: every start turned uniformly at random (the wrong
    basins most of twelve starts land in), else within a few degrees of the truth."""
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(B, 1024, 3, generator=g, dtype=torch.float64)
    model = u / u.norm(dim=-1, keepdim=True) * torch.tensor([0.1, 0.06, 0.04], dtype=torch.float64)
    truth = random_se3(B, trans_scale=0.01, generator=g).double()
    source = transform_points(se3_inverse(truth), model[:, :512])
    pair = torch.arange(B).repeat_interleave(K)
    noise = torch.eye(4, dtype=torch.float64).repeat(B * K, 1, 1)
    noise[:, :3, :3] = random_so3(B * K, g, torch.float64) if far else \
        so3_exp(0.05 * torch.randn(B * K, 3, generator=g, dtype=torch.float64))
    noise[:, :3, 3] = 0.005 * torch.randn(B * K, 3, generator=g, dtype=torch.float64)
    return source[pair], model[pair], noise @ truth[pair]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--against", default=None, help="a git revision to time beside this one")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    torch.set_num_threads(1)
    versions = {"now": icp_now}
    if args.against:
        versions[args.against] = icp_at(args.against)
    out = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, 1 torch thread",
           "steps": 30, "points": [512, 1024], "against": args.against, "cases": []}
    for (B, K), far in itertools.product(CASES, (False, True)):
        source, model, start = inputs(B, K, far)
        normals = icp_now.model_normals(model)
        times = {name: [] for name in versions}
        poses = {}
        for _ in range(args.repeats):  # alternate, so that both see the same load
            for name, module in versions.items():
                t = time.perf_counter()
                poses[name] = module.icp(source, model, start, 30, 0.1, normals=normals)
                times[name].append((time.perf_counter() - t) * 1000)
        case = {"pairs": B, "copies": K, "starts": "far" if far else "near", **{f"ms_{name}": statistics.median(v)
                                          for name, v in times.items()}}
        if args.against:
            case["max_pose_difference"] = float((poses["now"] - poses[args.against]).abs().max())
        out["cases"].append(case)
        print(" ".join(f"{k} {v:.3g}" if isinstance(v, float) else f"{k} {v}"
                       for k, v in case.items()), flush=True)
    dest = Path(args.out or Path(__file__).parent / "results" / "bench_icp.json")
    dest.write_text(json.dumps(out, indent=1) + "\n")
    print(f"saved {dest}")


if __name__ == "__main__":
    sys.exit(main())
