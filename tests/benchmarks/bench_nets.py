"""Timings of the surrogate networks: forward (batch 1, model features cached / not) and a
training step (forward + backward + Adam, batch 32), at the paper's sizes N = 512, M = 1024;
and DCP's attention (``minireg.nets.dcp.attend``) against calling ``nn.MultiheadAttention``.

Usage::

    python tests/benchmarks/bench_nets.py [--threads T] [--repeats R] [--batch B] [--out FILE]
    python tests/benchmarks/bench_nets.py --paper-size   # the papers' layer widths

Prints a table and writes JSON (default ``tests/benchmarks/results/bench_nets.json``). Each
timing is reported as the wall-clock median and minimum over ``--repeats`` runs and the median
process CPU time; on a shared machine the minimum is the better estimate of the uncontended cost,
and ``--threads 1`` is often faster than more threads when other jobs compete for the cores.
"""

import argparse
import json
import os
import statistics
import time
from pathlib import Path

import torch
from torch import nn

from minireg.lie import transform_points
from minireg.lie_sampling import random_se3
from minireg.nets import build_surrogate
from minireg.nets.attention import attend

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "bench_nets.json"
PAPER_SIZES = {
    "dcp": {"k": 20, "edge_channels": (64, 64, 128, 256), "emb_dims": 512, "ff_dims": 1024},
    "rpmnet": {"k": 64, "feat_dim": 96, "annealing_channels": (64, 64, 64, 128, 1024)},
}


def _time(fn, repeats, warmup=2):
    """Wall-clock median and minimum, and the median process CPU time (all threads), in ms."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        fn()
        wall.append(1000 * (time.perf_counter() - start))
        cpu.append(1000 * (time.process_time() - start_cpu))
    return {"median_ms": statistics.median(wall), "min_ms": min(wall),
            "cpu_median_ms": statistics.median(cpu)}


def _pairs(batch, n_source, n_model, generator):
    model = 0.05 * torch.randn(batch, n_model, 3, generator=generator)
    H = random_se3(batch, 0.02, generator=generator)
    source = transform_points(H, model[:, :n_source])
    return source - source.mean(dim=1, keepdim=True), model


def bench(name, kwargs, args):
    generator = torch.Generator().manual_seed(0)
    net = build_surrogate(name, **kwargs)
    result = {"config": net.config(),
              "parameters": sum(p.numel() for p in net.parameters())}
    net.eval()
    source, model = _pairs(1, args.n_source, args.n_model, generator)
    with torch.no_grad():
        features = net.encode_model(model)
        result["forward_cached_b1"] = _time(
            lambda: net(source, model, model_features=features), args.repeats)
        result["forward_uncached_b1"] = _time(lambda: net(source, model), args.repeats)
        result["encode_model_b1"] = _time(lambda: net.encode_model(model), args.repeats)
    if args.no_train:
        return result
    net.train()
    source, model = _pairs(args.batch, args.n_source, args.n_model, generator)
    H_true = random_se3(args.batch, 0.02, generator=generator)
    optimiser = torch.optim.Adam(net.parameters(), lr=1e-4)

    def step():
        optimiser.zero_grad()
        H = net(source, model)
        loss = (transform_points(H_true, source) - transform_points(H, source)).abs().mean()
        loss.backward()
        optimiser.step()

    result[f"train_step_b{args.batch}"] = _time(step, max(3, args.repeats // 4), warmup=1)
    return result


def bench_attention(args, dim=48, heads=2):
    """The compact DCP's attention at batch 1 in inference, self (N x N) and cross (N x M, M x N):
    ``attend`` against the module call, which takes torch's fused fast path for self-attention."""
    generator = torch.Generator().manual_seed(0)
    attn = nn.MultiheadAttention(dim, heads, batch_first=True).eval()
    x = torch.randn(1, args.n_source, dim, generator=generator)
    m = torch.randn(1, args.n_model, dim, generator=generator)
    result = {}
    with torch.inference_mode():
        for name, query, memory in (("self", x, x), ("cross_source_to_model", x, m),
                                    ("cross_model_to_source", m, x)):
            result[f"module_{name}"] = _time(
                lambda q=query, kv=memory: attn(q, kv, kv, need_weights=False), args.repeats)
            result[f"attend_{name}"] = _time(lambda q=query, kv=memory: attend(attn, q, kv),
                                             args.repeats)
    return result


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=torch.get_num_threads())
    parser.add_argument("--repeats", type=int, default=20)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--n-source", type=int, default=512)
    parser.add_argument("--n-model", type=int, default=1024)
    parser.add_argument("--paper-size", action="store_true")
    parser.add_argument("--nets", nargs="+", default=["dcp", "rpmnet"])
    parser.add_argument("--no-train", action="store_true", help="skip the training step")
    parser.add_argument("--no-attention", action="store_true", help="skip the attention rows")
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    report = {"torch": torch.__version__, "threads": args.threads, "cpu_count": os.cpu_count(),
              "load_avg_1min": os.getloadavg()[0], "paper_size": args.paper_size,
              "n_source": args.n_source, "n_model": args.n_model, "nets": {}}
    for name in args.nets:
        kwargs = PAPER_SIZES[name] if args.paper_size else {}
        result = bench(name, kwargs, args)
        report["nets"][name] = result
        print(f"{name}: {result['parameters']} parameters")
        for key, value in result.items():
            if isinstance(value, dict) and "min_ms" in value:
                print(f"  {key:22s} median {value['median_ms']:8.1f} ms   "
                      f"min {value['min_ms']:8.1f} ms   cpu {value['cpu_median_ms']:8.1f} ms")
    if not args.no_attention:
        report["attention_b1"] = bench_attention(args)
        print("attention (d = 48, 2 heads, batch 1, inference)")
        for key, value in report["attention_b1"].items():
            print(f"  {key:34s} median {value['median_ms']:6.2f} ms   min {value['min_ms']:6.2f} ms")
    report["load_avg_1min_end"] = os.getloadavg()[0]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
