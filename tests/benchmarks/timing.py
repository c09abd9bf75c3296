"""The timers the benchmark scripts share."""

import statistics
import time


def timed(fn, repeats, warmup=3):
    """Run ``fn`` ``warmup`` times untimed, then ``repeats`` times; returns (median, min) in ms."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times), 1e3 * min(times)


def alternating(fn_a, fn_b, repeats):
    """Time ``fn_a`` and ``fn_b`` in alternation (after one warm-up each), so that both see the
    same load on a shared machine; returns the seconds of each run of either and the per-round
    ratios ``a / b``."""
    fn_a(), fn_b()
    a, b = [], []
    for _ in range(repeats):
        for fn, out in ((fn_a, a), (fn_b, b)):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
    return a, b, [x / y for x, y in zip(a, b, strict=True)]


def add_train_step_args(parser):
    """The flags of the training-step benchmarks: threads, repeats, batch and points per pair."""
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--n-source", type=int, default=512)
    parser.add_argument("--n-model", type=int, default=1024)


def train_step_row(step, network, batch, repeats, **fields):
    """Time one training ``step`` (2 warm-ups, then the fastest of ``repeats``): a result row with
    ``fields``, the ``network``'s config and size, the step's seconds (min, median) and pairs per
    second."""
    median_ms, min_ms = timed(step, repeats, warmup=2)
    return {**fields, "config": network.config(),
            "parameters": sum(p.numel() for p in network.parameters()),
            "step_min_s": min_ms / 1e3, "step_median_s": median_ms / 1e3,
            "pairs_per_s": batch / (min_ms / 1e3)}
