"""minireg.timing.fastest: the fastest of a few timed calls, after untimed warm-up calls."""

import itertools

import numpy as np
import pytest

from minireg import timing


class FakeClock:
    """``time.perf_counter`` replaced by a clock whose calls take the given durations in turn."""

    def __init__(self, durations):
        self.now, self.durations, self.started = 0.0, iter(durations), False

    def __call__(self):
        if self.started:  # the end of a timed call: the clock moved by its duration
            self.now += next(self.durations)
        self.started = not self.started
        return self.now


def test_returns_the_shortest_timed_call(monkeypatch):
    monkeypatch.setattr(timing.time, "perf_counter", FakeClock([0.3, 0.1, 0.2]))
    calls = []
    assert timing.fastest(lambda: calls.append(1), repeats=3, warmup=2) == pytest.approx(0.1)
    assert len(calls) == 5  # 2 untimed + 3 timed


def test_warmup_calls_are_not_timed(monkeypatch):
    clock = FakeClock(itertools.repeat(0.5))
    monkeypatch.setattr(timing.time, "perf_counter", clock)
    assert timing.fastest(lambda: None, repeats=1, warmup=0) == pytest.approx(0.5)
    assert timing.fastest(lambda: None, repeats=2, warmup=3) == pytest.approx(0.5)


def test_real_clock_gives_a_finite_non_negative_time():
    seconds = timing.fastest(lambda: sum(range(100)), repeats=2)
    assert np.isfinite(seconds) and seconds >= 0.0


@pytest.mark.parametrize("repeats", [0, -1])
def test_too_few_repeats_are_refused(repeats):
    with pytest.raises(ValueError, match="'repeats' must be at least 1"):
        timing.fastest(lambda: None, repeats=repeats)


@pytest.mark.parametrize("repeats", [2.0, True, "3", None])
def test_repeats_must_be_an_int(repeats):
    with pytest.raises(TypeError, match="'repeats' must be an int"):
        timing.fastest(lambda: None, repeats=repeats)


def test_negative_warmup_is_refused():
    with pytest.raises(ValueError, match="'warmup' must be at least 0"):
        timing.fastest(lambda: None, warmup=-1)


def test_fn_must_be_callable():
    with pytest.raises(TypeError, match="'fn' must be callable, got float"):
        timing.fastest(1.5)


def test_numpy_ints_are_accepted(monkeypatch):
    monkeypatch.setattr(timing.time, "perf_counter", FakeClock([0.2, 0.4]))
    assert timing.fastest(lambda: None, repeats=np.int64(2), warmup=np.int32(0)) \
        == pytest.approx(0.2)
