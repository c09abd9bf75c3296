"""The thin products of RPMNet's Sinkhorn match, two ways round, and the match itself.

Each Sinkhorn round multiplies the ``(B, N, M)`` kernel ``K`` by a vector from the right
(``K b``) and from the left (``K^T a``); the output and the backward pass add products with a few
columns (``C`` = 4: ``[xyz, 1]``). PyTorch's CPU batched matmul runs ``K @ x`` and, worse,
``K.transpose(-1, -2) @ y`` far slower than the same products written as ``(x^T K^T)^T`` and
``(y^T K)^T`` (what :mod:`minireg.nets.sinkhorn` does since 2026-12-24). Rows: each product at
the training size (batch 32, 512 / 1024 points) for several ``C``, then ``sinkhorn_match``
forward and backward, the direct way and minireg's, and the largest difference of their
results.

    python tests/benchmarks/bench_sinkhorn.py [--threads 1] [--repeats 10] [--out FILE]

Prints a table and writes JSON (default ``results/bench_sinkhorn.json``). Times are the fastest
of ``--repeats`` calls after one warm-up, in ms. Not in the paper.
"""

import argparse
import json
import os
import platform
from pathlib import Path

import torch
from timing import timed

from minireg.nets import sinkhorn

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_sinkhorn.json"


def fastest(f, repeats):
    """The fastest of ``repeats`` calls of ``f`` after one warm-up, ms."""
    return timed(f, repeats, warmup=1)[1]


def direct(K, x):
    return K @ x


def direct_t(K, y):
    return K.transpose(-1, -2) @ y


def match_step(log_alpha, values, iters):
    """Forward and backward of one ``sinkhorn_match``."""
    log_alpha = log_alpha.detach().requires_grad_()
    values = values.detach().requires_grad_()
    sinkhorn.sinkhorn_match(log_alpha, values, iters).square().sum().backward()
    return log_alpha.grad, values.grad


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(0)
    B, N, M = args.batch, 512, 1024
    K = torch.rand(B, N, M, generator=g)
    rows = []
    print(f"batch {B}, N = {N}, M = {M}, {args.threads} thread(s); ms, fastest of {args.repeats}")
    print(f"{'C':>3} | {'K @ x':>7} {'(x^T K^T)^T':>12} | {'K^T @ y':>8} {'(y^T K)^T':>10}")
    for C in (1, 2, 4, 8, 32):
        x, y = torch.rand(B, M, C, generator=g), torch.rand(B, N, C, generator=g)
        row = {"C": C}
        for label, product, vec in (("K_x_direct", direct, x), ("K_x_minireg", sinkhorn._times, x),
                                    ("Kt_y_direct", direct_t, y),
                                    ("Kt_y_minireg", sinkhorn._t_times, y)):
            row[label] = fastest(lambda f=product, v=vec: f(K, v), args.repeats)
        assert torch.allclose(direct(K, x), sinkhorn._times(K, x), rtol=1e-4)
        assert torch.allclose(direct_t(K, y), sinkhorn._t_times(K, y), rtol=1e-4)
        rows.append(row)
        print(f"{C:>3} | {row['K_x_direct']:7.1f} {row['K_x_minireg']:12.1f} | "
              f"{row['Kt_y_direct']:8.1f} {row['Kt_y_minireg']:10.1f}")
    log_alpha = 3 * torch.randn(B, N, M, generator=g)
    values = torch.cat([torch.randn(B, M, 3, generator=g), torch.ones(B, M, 1)], -1)
    minireg_grads = match_step(log_alpha, values, 5)
    ours = fastest(lambda: match_step(log_alpha, values, 5), args.repeats)
    saved = sinkhorn._times, sinkhorn._t_times
    sinkhorn._times, sinkhorn._t_times = direct, direct_t  # the products written directly
    try:
        direct_grads = match_step(log_alpha, values, 5)
        theirs = fastest(lambda: match_step(log_alpha, values, 5), args.repeats)
    finally:
        sinkhorn._times, sinkhorn._t_times = saved
    diff = max(float((a - b).abs().max() / b.abs().max()) for a, b in
               zip(minireg_grads, direct_grads))
    print(f"sinkhorn_match, 5 rounds, forward + backward: direct {theirs:.0f} ms, minireg "
          f"{ours:.0f} ms ({theirs / ours:.1f}x); largest gradient difference {diff:.1e} of its "
          "largest entry")
    out = {"machine": f"{platform.machine()}, {os.cpu_count()} cores, {args.threads} torch "
                      f"threads, torch {torch.__version__}",
           "batch": B, "N": N, "M": M, "products_ms": rows,
           "sinkhorn_match_5_rounds_fwd_bwd_ms": {"direct": theirs, "minireg": ours},
           "largest_relative_gradient_difference": diff}
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
