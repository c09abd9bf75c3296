"""A wall-clock timer for the notebooks: the fastest of a few runs.

On a shared machine every run is slowed by whatever else runs; the fastest run is the one least
disturbed, so it is the better estimate of the cost itself. (The benchmark scripts keep their own
timers, with medians, in ``tests/benchmarks/timing.py``.)
"""

import numbers
import time


def fastest(fn, repeats=5, warmup=1):
    """Seconds taken by the fastest of ``repeats`` calls of ``fn()``, after ``warmup`` untimed calls.

    Args:
        fn: a callable taking no arguments (its result is discarded).
        repeats: timed calls, an int >= 1.
        warmup: untimed calls first (caches, lazy initialisation), an int >= 0.
    Returns:
        the shortest wall time of one call, in seconds (``time.perf_counter``).
    Raises:
        TypeError: ``fn`` is not callable, or ``repeats`` / ``warmup`` is not an int.
        ValueError: ``repeats < 1`` or ``warmup < 0``.
    """
    if not callable(fn):
        raise TypeError(f"fastest: 'fn' must be callable, got {type(fn).__name__}")
    repeats = _count(repeats, "repeats", 1)
    for _ in range(_count(warmup, "warmup", 0)):
        fn()
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def _count(value, name, minimum):
    """``value`` as an int >= ``minimum``; bools, floats and other types raise, naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"fastest: '{name}' must be an int, got {value!r}")
    if value < minimum:
        raise ValueError(f"fastest: '{name}' must be at least {minimum}, got {value}")
    return int(value)
