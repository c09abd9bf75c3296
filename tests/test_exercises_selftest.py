"""The graders' own checks (minireg.exercises.selftest) catch a grader that lets a wrong answer by."""

import pytest

from minireg.exercises import selftest


def _lenient_grader(fn):
    print("[0.0 demo] PASSED")
    return True


def _leaky_grader(fn):
    print("[0.0 demo] FAILED: expected tensor([1., 2.])")
    raise AssertionError


def test_a_grader_that_passes_everything_is_caught(capsys):
    with pytest.raises(AssertionError, match="the grader passed 'stub'"):
        selftest.rejects(_lenient_grader, selftest.stub, capsys)


def test_a_grader_that_prints_the_expected_values_is_caught(capsys):
    with pytest.raises(AssertionError, match="tensor"):
        selftest.rejects(_leaky_grader, selftest.stub, capsys)
