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
