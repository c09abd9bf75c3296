"""Shared helpers for the exercise-grader tests (``tests/test_exercises_*.py``)."""

import pytest


def _stub(*args, **kwargs):
    """An exercise the student has not attempted yet."""
    raise NotImplementedError


def _failed_output(grader, fn, capsys):
    """The printout of ``grader(fn)``, which must fail, with a FAILED line and no reference values."""
    with pytest.raises(AssertionError):
        grader(fn)
    out = capsys.readouterr().out
    assert "FAILED" in out
    assert "tensor(" not in out and "[[" not in out  # no reference values are printed
    return out


def _rejects(grader, fn, capsys):
    """Assert ``grader`` fails ``fn`` on its answers (not for calling a forbidden function)."""
    out = _failed_output(grader, fn, capsys)
    assert "must not call" not in out, out
    return out


def _refuses(grader, fn, forbidden, capsys):
    """Assert ``grader`` fails ``fn`` because it calls ``forbidden`` (a dotted path), and names it."""
    out = _failed_output(grader, fn, capsys)
    assert f"must not call {forbidden}" in out, out
    return out
