"""Accuracy and speed of minireg's SE(3)/SO(3) Exp and Log, beside pypose and roma when installed.

Accuracy (float32 inputs, max absolute entry error over ``--n`` samples per bucket of rotation
angle, translations standard normal in metres):

* ``exp``: ``Exp(x)`` against float64 ``torch.linalg.matrix_exp`` of the 4x4 twist matrix of the
  same float32 values;
* ``exp_log``: ``Exp(Log X) - X`` for float32 transforms ``X`` (float64 ground truth, rounded);
* ``log_exp``: ``Log(Exp x) - x`` for ``|phi| <= pi - 1e-3`` (so not in the two near-pi buckets).

Conventions: minireg and pypose twists are both translation first, ``(rho, phi)``; pypose stores an
SE3 element as ``(t, quaternion xyzw)``, so its matrix round trip goes through ``pp.mat2SE3`` and
``.matrix()``. roma has no SE(3) exponential: its rows are SO(3) only (``rotvec_to_rotmat``,
``rotmat_to_rotvec``), compared with minireg's ``so3_exp``/``so3_log``.

Speed: median (and min) wall time of ``--repeats`` runs on ``--n`` float32 elements, after warm-up.

Usage::

    python tests/benchmarks/bench_lie.py [--n 100000] [--repeats 15] [--threads T] [--out PATH]
"""

import argparse
import json
import math
import platform
import time
from pathlib import Path

import torch
from timing import timed

from minireg import lie

BUCKETS = ["zero", "1e-9..1e-6", "1e-6..0.1", "general", "haar", "pi-1e-4..pi", "pi"]
LOG_CUT = math.pi - 1e-3  # Log(Exp x) = x is only asked of |phi| <= pi - 1e-3
DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_lie.json"


def sample_xi(bucket, n, generator):
    """``(n, 6)`` float64 twists ``(rho, phi)``: normal ``rho`` (metres), angle in ``bucket``."""
    axis = torch.randn(n, 3, generator=generator, dtype=torch.float64)
    axis = axis / axis.norm(dim=-1, keepdim=True)
    u = torch.rand(n, 1, generator=generator, dtype=torch.float64)
    if bucket == "zero":
        phi = torch.zeros(n, 3, dtype=torch.float64)
    elif bucket == "1e-9..1e-6":
        phi = torch.exp(math.log(1e-9) + u * math.log(1e3)) * axis
    elif bucket == "1e-6..0.1":
        phi = torch.exp(math.log(1e-6) + u * math.log(1e5)) * axis
    elif bucket == "general":
        phi = (0.1 + u * (math.pi - 0.2)) * axis
    elif bucket == "haar":  # angle and axis of a uniform unit quaternion
        q = torch.randn(n, 4, generator=generator, dtype=torch.float64)
        q = torch.where(q[:, :1] < 0, -q, q)
        s = q[:, 1:].norm(dim=-1, keepdim=True)
        phi = 2 * torch.atan2(s, q[:, :1]) * q[:, 1:] / s
    elif bucket == "pi-1e-4..pi":
        phi = (math.pi - 1e-4 * u) * axis
    elif bucket == "pi":
        phi = math.pi * axis
    else:
        raise ValueError(f"unknown bucket {bucket!r}")
    rho = torch.randn(n, 3, generator=generator, dtype=torch.float64)
    return torch.cat([rho, phi], -1)


def twist_matrix(xi):
    """``(..., 6) -> (..., 4, 4)``: ``[[hat(phi), rho], [0, 0]]``."""
    M = torch.zeros(*xi.shape[:-1], 4, 4, dtype=xi.dtype)
    M[..., :3, :3] = lie.so3_hat(xi[..., 3:])
    M[..., :3, 3] = xi[..., :3]
    return M


def max_err(a, b):
    return (a.double() - b.double()).abs().max().item()


def libraries():
    """``{name: (group, exp, log)}``: float32 twists/rotvecs <-> float32 matrices."""
    libs = {"minireg": ("SE(3)", lie.se3_exp, lie.se3_log),
            "minireg so3": ("SO(3)", lie.so3_exp, lie.so3_log)}
    try:
        import pypose as pp

        libs["pypose"] = ("SE(3)", lambda x: pp.se3(x).Exp().matrix(),
                          lambda H: pp.mat2SE3(H, check=False).Log().tensor())
    except ImportError:
        print("pypose not installed: skipped")
    try:
        import roma

        libs["roma"] = ("SO(3)", roma.rotvec_to_rotmat, roma.rotmat_to_rotvec)
    except ImportError:
        print("roma not installed: skipped")
    return libs


def accuracy(libs, n, seed):
    rows = []
    for i, bucket in enumerate(BUCKETS):
        xi64 = sample_xi(bucket, n, torch.Generator().manual_seed(seed + i))
        xi32 = xi64.float()
        H_ref = torch.linalg.matrix_exp(twist_matrix(xi32.double()))  # same float32 inputs
        X32 = torch.linalg.matrix_exp(twist_matrix(xi64)).float()
        keep = xi32[:, 3:].norm(dim=-1) <= LOG_CUT
        for name, (group, exp, log) in libs.items():
            if group == "SE(3)":
                x, ref, X = xi32, H_ref, X32
            else:
                x, ref, X = xi32[:, 3:], H_ref[:, :3, :3], X32[:, :3, :3]
            row = {"library": name, "group": group, "bucket": bucket, "n": n,
                   "exp": max_err(exp(x), ref),
                   "exp_log": max_err(exp(log(X)), X),
                   "log_exp": max_err(log(exp(x[keep])), x[keep]) if keep.any() else None}
            rows.append(row)
    return rows


def timing(n, repeats, seed):
    g = torch.Generator().manual_seed(seed)
    xi = sample_xi("haar", n, g).float()
    H = lie.se3_exp(xi)
    R = H[:, :3, :3].contiguous()
    cases = [("minireg", "SE(3) Exp", lambda: lie.se3_exp(xi)),
             ("minireg", "SE(3) Log", lambda: lie.se3_log(H)),
             ("minireg", "SO(3) Exp", lambda: lie.so3_exp(xi[:, 3:])),
             ("minireg", "SO(3) Log", lambda: lie.so3_log(R))]
    try:
        import pypose as pp

        x_pp, T_pp = pp.se3(xi), pp.mat2SE3(H, check=False)
        cases += [("pypose", "SE(3) Exp", lambda: x_pp.Exp()),
                  ("pypose", "SE(3) Exp -> matrix", lambda: x_pp.Exp().matrix()),
                  ("pypose", "SE(3) Log", lambda: T_pp.Log()),
                  ("pypose", "SE(3) matrix -> Log", lambda: pp.mat2SE3(H, check=False).Log())]
    except ImportError:
        pass
    try:
        import roma

        cases += [("roma", "SO(3) Exp", lambda: roma.rotvec_to_rotmat(xi[:, 3:])),
                  ("roma", "SO(3) Log", lambda: roma.rotmat_to_rotvec(R))]
    except ImportError:
        pass
    rows = []
    with torch.no_grad():
        for name, op, fn in cases:
            median, best = timed(fn, repeats)
            rows.append({"library": name, "op": op, "n": n, "repeats": repeats,
                         "median_ms": median, "min_ms": best})
    return rows


def _fmt(v):
    return "n/a" if v is None else f"{v:.1e}"


def markdown(acc, times):
    names = list(dict.fromkeys(r["library"] for r in acc))
    groups = {r["library"]: r["group"] for r in acc}
    header = " | ".join(f"{n} ({groups[n]})" for n in names)
    lines = []
    for metric, title in [("exp", "Exp(x) vs float64 matrix_exp"), ("exp_log", "Exp(Log X) - X"),
                          ("log_exp", "Log(Exp x) - x, |phi| <= pi - 1e-3")]:
        lines += [f"**{title}** (float32, max abs error)", "",
                  f"| bucket | {header} |", "|---" * (len(names) + 1) + "|"]
        for bucket in BUCKETS:
            cells = [_fmt(r[metric]) for r in acc if r["bucket"] == bucket]
            lines.append(f"| {bucket} | " + " | ".join(cells) + " |")
        lines.append("")
    title = (f"**Time** (float32, {times[0]['n']} elements, {times[0]['repeats']} runs, "
             f"{torch.get_num_threads()} threads)")
    lines += [title, "",
              "| library | op | median ms | min ms |", "|---|---|---|---|"]
    lines += [f"| {r['library']} | {r['op']} | {r['median_ms']:.1f} | {r['min_ms']:.1f} |"
              for r in times]
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--n", type=int, default=100_000, help="samples per bucket and per timing")
    p.add_argument("--repeats", type=int, default=15, help="timed runs (median reported)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    p.add_argument("--out", type=Path, default=DEFAULT_OUT, help="JSON results path")
    args = p.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)

    libs = libraries()
    acc = accuracy(libs, args.n, args.seed)
    times = timing(args.n, args.repeats, args.seed)
    print(markdown(acc, times))

    meta = {"torch": torch.__version__, "threads": torch.get_num_threads(),
            "machine": platform.processor() or platform.machine(),
            "python": platform.python_version(),
            "n": args.n, "repeats": args.repeats, "seed": args.seed,
            "date": time.strftime("%Y-%m-%d %H:%M:%S")}
    for mod in ("pypose", "roma"):
        try:
            meta[mod] = __import__(mod).__version__
        except ImportError:
            meta[mod] = None
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": meta, "accuracy": acc, "timing": times}, indent=1))
    print(f"\nsaved {args.out}")


if __name__ == "__main__":
    main()
