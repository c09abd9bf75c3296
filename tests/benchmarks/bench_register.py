"""Inference cost at the paper's sizes (N = 512, M = 1024, batch 1) on this machine.

Measures, for each surrogate: one surrogate call (model features cached), a full registration for
1..5 reverse steps (the paper's Fig. 3 table), and the reverse-process bookkeeping (Exp/Log,
transforming the source) as a share of the surrogate calls it makes. The bookkeeping is timed
directly, as the 5-step loop around a surrogate that returns a fixed pose, in alternation with the
surrogate calls of one registration, so that both see the same load on a shared machine; the share
is the median of the per-round ratios. The difference between the full run and its network calls
is printed as a (noisier) cross-check.

    python tests/benchmarks/bench_register.py [--repeats 40] [--checkpoints] [--out FILE]
"""

import argparse
import json
import platform
import statistics
from pathlib import Path

import torch
from timing import alternating, timed

from minireg.diffusion import register
from minireg.nets import build_surrogate
from minireg.schedules import cosine_schedule


def time_s(fn, repeats):
    """``(median, fastest)`` wall time of ``fn`` in seconds; the fastest run is the better estimate
    of the uncontended cost on a shared machine."""
    median, fastest = timed(fn, repeats, warmup=1)
    return median / 1e3, fastest / 1e3


class ConstantSurrogate:
    """Returns a fixed ``H_{t->0}``: ``register`` with it costs exactly its own bookkeeping."""

    def __init__(self, H):
        self.H = H

    def __call__(self, source, model):
        return self.H


def surrogate_calls(net, source, model, kw, steps=5):
    """The network calls of one ``steps``-step registration, without its bookkeeping."""
    with torch.inference_mode():  # as in register
        feats, graph = net.encode_model(model), net.encode_source(source)
        for _ in range(steps):
            net(source, model, model_features=feats, source_graph=graph, **kw)


def bench(name, net, repeats, n_source=512, n_model=1024):
    g = torch.Generator().manual_seed(0)
    source = 0.05 * torch.randn(1, n_source, 3, generator=g)
    model = 0.05 * torch.randn(1, n_model, 3, generator=g)
    net.eval()
    kw = net.reverse_kwargs(5)  # the surrogate call as the 5-step registration makes it
    with torch.inference_mode():  # as register runs them
        feats, graph = net.encode_model(model), net.encode_source(source)
        step = time_s(lambda: net(source, model, model_features=feats), repeats)[0]
        step5 = time_s(lambda: net(source, model, model_features=feats, source_graph=graph, **kw),
                       repeats)
        uncached = time_s(lambda: net(source, model), repeats)[0]
        encode = time_s(lambda: net.encode_model(model), repeats)
        encode_src = time_s(lambda: net.encode_source(source), repeats)
        H = net(source, model)
    row = {"surrogate_step_ms": 1e3 * step, "surrogate_step_uncached_ms": 1e3 * uncached,
           "surrogate_step_in_reverse_ms": 1e3 * step5[0], "encode_model_ms": 1e3 * encode[0],
           "encode_source_ms": 1e3 * encode_src[0], "register_ms": {}}
    for steps in range(1, 6):
        s = cosine_schedule(steps)
        row["register_ms"][steps] = 1e3 * time_s(
            lambda s=s, n=steps: register(net, source, model, s,
                                          surrogate_kwargs=net.reverse_kwargs(n)), repeats)[0]
    # bookkeeping measured directly: the same 5-step loop around a surrogate that costs nothing
    constant, schedule = ConstantSurrogate(H), cosine_schedule(5)  # built once, as a Registrar does
    bookkeeping, network, share = alternating(
        lambda: register(constant, source, model, schedule),
        lambda: surrogate_calls(net, source, model, kw), repeats)
    row["bookkeeping_ms"] = 1e3 * statistics.median(bookkeeping)
    row["bookkeeping_min_ms"] = 1e3 * min(bookkeeping)
    row["surrogate_calls_ms"] = 1e3 * statistics.median(network)
    row["bookkeeping_share_of_surrogate_calls"] = statistics.median(share)
    row["bookkeeping_share_min"] = min(bookkeeping) / min(network)
    # cross-check (noisy: a difference of medians): what the full run spends beyond the calls
    calls = 5 * step5[0] + encode[0] + encode_src[0]
    row["residual_share_of_surrogate_calls"] = (row["register_ms"][5] / 1e3 - calls) / calls
    print(f"{name:8s} step {row['surrogate_step_ms']:.1f} ms ({step5[0] * 1e3:.1f} as called in the "
          f"reverse process, uncached {uncached * 1e3:.1f}), 5-step register "
          f"{row['register_ms'][5]:.1f} ms, bookkeeping {row['bookkeeping_ms']:.2f} ms = "
          f"{100 * row['bookkeeping_share_of_surrogate_calls']:.1f}% of the surrogate calls "
          f"({row['surrogate_calls_ms']:.1f} ms; median of per-round ratios) "
          f"({100 * row['bookkeeping_share_min']:.1f}% from the fastest runs; residual of the full "
          f"run {100 * row['residual_share_of_surrogate_calls']:+.1f}%)")
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=40)
    ap.add_argument("--checkpoints", action="store_true", help="time the shipped checkpoints")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "bench_register.json"))
    args = ap.parse_args()
    nets = {}
    if args.checkpoints:
        from minireg.checkpoint import load_checkpoint

        for name in ["diff-dcp", "diff-rpmnet"]:
            nets[name] = load_checkpoint(name)[0]
    else:
        nets = {"dcp": build_surrogate("dcp"), "rpmnet": build_surrogate("rpmnet")}
    res = {"machine": platform.processor() or platform.machine(), "threads": torch.get_num_threads(),
           "torch": torch.__version__, "results": {k: bench(k, v, args.repeats) for k, v in nets.items()}}
    print("| surrogate | 1 | 2 | 3 | 4 | 5 steps (ms) |\n|---|---|---|---|---|---|")
    for k, r in res["results"].items():
        print(f"| {k} | " + " | ".join(f"{r['register_ms'][s]:.0f}" for s in range(1, 6)) + " |")
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1))
    print(f"saved {args.out}")


if __name__ == "__main__":
    main()
