"""Checks of the graders themselves, for the tests and for anyone writing a new exercise.

A grader must fail a wrong answer without printing the expected values (:func:`rejects`), and
refuse an answer that calls a library function the exercise re-implements, naming it
(:func:`refuses`); :func:`stub` is an exercise not attempted yet. ``capsys`` is pytest's fixture
(anything with ``readouterr().out`` works).
"""


def stub(*args, **kwargs):
    """An exercise the student has not attempted yet."""
    raise NotImplementedError


def failed_output(grader, fn, capsys):
    """The printout of ``grader(fn)``, which must fail, with a FAILED line and no reference values."""
    try:
        grader(fn)
    except AssertionError:
        pass
    else:
        raise AssertionError(f"the grader passed {getattr(fn, '__name__', fn)!r}")
    out = capsys.readouterr().out
    assert "FAILED" in out, out
    assert "tensor(" not in out and "[[" not in out, out  # no reference values are printed
    return out


def rejects(grader, fn, capsys):
    """Assert ``grader`` fails ``fn`` on its answers (not for calling a forbidden function)."""
    out = failed_output(grader, fn, capsys)
    assert "must not call" not in out, out
    return out


def refuses(grader, fn, forbidden, capsys):
    """Assert ``grader`` fails ``fn`` because it calls ``forbidden`` (a dotted path), and names it."""
    out = failed_output(grader, fn, capsys)
    assert f"must not call {forbidden}" in out, out
    return out
