"""Auto-graders for the course exercises.

Each notebook ends with exercises: the reader fills in a stub ``def student_fn(...)`` and runs a
grader such as :func:`minireg.exercises.ex01_ddpm.check_predict_x0` on it. A grader calls the stub
on random inputs drawn with a fixed seed, compares the result with the library's own function and
prints one line per check::

    [1.1 predict_x0] linear schedule: PASSED
    [1.1 predict_x0] cosine schedule: FAILED: <a hint> (largest absolute error 3.2e-01)

A failed check raises ``AssertionError`` (so a notebook stops there); a stub that still raises
``NotImplementedError`` prints ``exercise not attempted yet`` and the grader returns ``False``, so a
fresh notebook runs top to bottom. Graders never print the expected values.

A grader may name the ``minireg`` (or torch) functions the exercise re-implements or says not to
use (``grader(label, forbid=...)``). While the student's function runs, each of them raises
:class:`ForbiddenCall`, reached through the defining module (or class), any ``minireg`` module
that re-exports it, the student's global names or a closure; handing in the function itself
fails too. The check then fails with ``exercise 2.2 must not call minireg.lie.so3_log``. The
graders compute their expected values outside that window.
"""

import contextlib
import functools
import importlib
import sys
from unittest import mock

import torch

__all__ = ["ForbiddenCall", "NotAttempted", "call_student", "check", "check_close", "grader"]


class NotAttempted(Exception):
    """Raised by :func:`call_student` when the stub still raises ``NotImplementedError``."""


class ForbiddenCall(Exception):
    """Raised when the student's function calls a function its exercise must not use."""


def check(name, passed, hint=""):
    """Print ``name: PASSED`` or ``name: FAILED: hint``; raise ``AssertionError`` on failure.

    Args:
        name: what is checked, e.g. ``"[1.1 predict_x0] values"``.
        passed: the outcome (anything ``bool()`` accepts, e.g. a 0-d bool tensor).
        hint: a nudge for the reader when it fails (never the expected answer).
    Returns:
        ``True`` when it passed.
    """
    if bool(passed):
        print(f"{name}: PASSED")
        return True
    print(f"{name}: FAILED: {hint}")
    raise AssertionError(f"{name}: {hint}")


def check_close(name, actual, expected, hint="", atol=1e-5, rtol=1e-4):
    """Compare a student's tensor with the reference: type, shape, finiteness, then values.

    Prints one line; only the size of a discrepancy is reported, never ``expected`` itself.

    Args:
        name: label printed before each outcome.
        actual: what the student's function returned.
        expected: the reference tensor.
        hint: printed when the values differ.
        atol, rtol: tolerances of :func:`torch.allclose`.
    Returns:
        ``True`` when every check passed.
    """
    if not isinstance(actual, torch.Tensor):
        return check(name, False, f"return a torch.Tensor, not {type(actual).__name__}")
    if tuple(actual.shape) != tuple(expected.shape):
        return check(name, False, f"expected shape {tuple(expected.shape)}, got {tuple(actual.shape)}")
    actual = actual.detach().to(dtype=expected.dtype, device=expected.device)
    if not torch.isfinite(actual).all():
        return check(name, False, "the result has NaN or inf entries; look for 0/0, the sqrt of "
                     "a negative number or arccos of a value outside [-1, 1]")
    err = (actual - expected).abs().max().item() if actual.numel() else 0.0
    close = torch.allclose(actual, expected, atol=atol, rtol=rtol)
    return check(name, close, f"{hint} (largest absolute error {err:.1e})")


def call_student(fn, *args, **kwargs):
    """Call the student's ``fn``; a ``NotImplementedError`` becomes :class:`NotAttempted`.

    Any other exception fails the exercise with its type and message (and no reference values).
    Inputs are cloned, so a function that edits its arguments in place cannot spoil later checks.
    """
    args = [a.clone() if isinstance(a, torch.Tensor) else a for a in args]
    name = getattr(fn, "__name__", "the function")
    try:
        return fn(*args, **kwargs)
    except NotImplementedError as err:
        raise NotAttempted from err
    except ForbiddenCall as err:
        print(f"{name}: FAILED: {err}")
        raise AssertionError(f"{name}: {err}") from err
    except Exception as err:  # report any failure of the student's code as a failed check
        print(f"{name}: FAILED: it raised {type(err).__name__}: {err}")
        raise AssertionError(f"{name} raised {type(err).__name__}: {err}") from err


def _resolve(path):
    """``"minireg.lie.so3_log"`` -> ``(owner, "so3_log")``; the owner is a module or a class."""
    parts = path.split(".")
    for cut in range(len(parts) - 1, 0, -1):
        try:
            owner = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        for part in parts[cut:-1]:
            owner = getattr(owner, part)
        getattr(owner, parts[-1])  # a typo in a grader's list fails loudly
        return owner, parts[-1]
    raise ValueError(f"cannot resolve {path!r}")


def _layers(fn):
    """``fn`` and what it wraps (``functools.partial`` and ``functools.wraps`` layers)."""
    while fn is not None:
        yield fn
        fn = fn.func if isinstance(fn, functools.partial) else getattr(fn, "__wrapped__", None)


@contextlib.contextmanager
def _swapped(namespace, name, new):
    """Bind ``namespace[name] = new`` (a plain dict, e.g. a notebook's globals) for a while."""
    old = namespace[name]
    namespace[name] = new
    try:
        yield
    finally:
        namespace[name] = old


@contextlib.contextmanager
def _swapped_cell(cell, new):
    """Rebind a closure cell (a variable a nested student function captured) for a while."""
    old = cell.cell_contents
    cell.cell_contents = new
    try:
        yield
    finally:
        cell.cell_contents = old


def _bindings(target, layers):
    """Context managers that point every name the student's code could reach ``target`` by at
    ``new``: ``minireg`` modules' attributes, the student's globals and closure cells."""
    modules = [m for k, m in list(sys.modules.items()) if k.split(".")[0] == "minireg"]
    for module in modules:
        for name, value in list(vars(module).items()):
            if value is target:
                yield lambda new, module=module, name=name: mock.patch.object(module, name, new)
    student_globals = getattr(layers[-1], "__globals__", {})
    for name, value in list(student_globals.items()):
        if value is target:
            yield lambda new, name=name: _swapped(student_globals, name, new)
    for layer in layers:
        for cell in getattr(layer, "__closure__", None) or ():
            if _contents(cell) is target:
                yield lambda new, cell=cell: _swapped_cell(cell, new)


def _contents(cell):
    """A closure cell's value, ``None`` while the captured variable is still unassigned."""
    try:
        return cell.cell_contents
    except ValueError:
        return None


def _refuser(message, calls):
    def refused(*args, **kwargs):
        calls.append(message)
        raise ForbiddenCall(message)
    return refused


def _targets(forbid, number):
    """``(owner, attr, function, message)`` for each entry of ``forbid``: a dotted path, or a pair
    ``(path, what the message calls it)``."""
    out = []
    for entry in forbid:
        path, shown = (entry, entry) if isinstance(entry, str) else entry
        owner, attr = _resolve(path)
        out.append((owner, attr, getattr(owner, attr),
                    f"exercise {number} must not call {shown}: write it yourself"))
    return out


def _guarded(student_fn, number, forbid):
    """``student_fn`` run while each function of ``forbid`` raises :class:`ForbiddenCall`."""
    targets = _targets(forbid, number)
    layers = list(_layers(student_fn))

    @functools.wraps(student_fn)
    def run(*args, **kwargs):
        for _, _, target, message in targets:
            if any(layer is target for layer in layers):  # the library function handed in
                raise ForbiddenCall(message)
        calls = []
        with contextlib.ExitStack() as stack:
            for owner, attr, target, message in targets:
                refused = _refuser(message, calls)
                stack.enter_context(mock.patch.object(owner, attr, refused))
                for binding in list(_bindings(target, layers)):
                    stack.enter_context(binding(refused))
            out = student_fn(*args, **kwargs)
        if calls:  # the student's code caught the ForbiddenCall and went on
            raise ForbiddenCall(calls[0])
        return out
    return run


def grader(label, forbid=()):
    """Decorate ``check_x(student_fn)``: prefixes messages, handles unattempted stubs.

    The decorated grader returns ``True`` when every check passed, ``False`` (after printing
    ``[label] exercise not attempted yet``) when the stub raises ``NotImplementedError``, and raises
    ``AssertionError`` on the first failed check.

    Args:
        label: ``"<exercise number> <name>"``, e.g. ``"2.2 rotation_angle"``.
        forbid: the functions that raise while the student's function runs: dotted paths
            (``"minireg.lie.so3_log"``, ``"minireg.schedules.NoiseSchedule.respace"``,
            ``"torch.linalg.inv"``) or ``(path, name shown in the message)`` pairs.
    """
    number = label.split()[0]

    def decorate(body):
        @functools.wraps(body)
        def run(student_fn):
            if not callable(student_fn):
                raise TypeError(f"[{label}] pass your function itself, got {type(student_fn).__name__}")
            fn = _guarded(student_fn, number, forbid) if forbid else student_fn
            try:
                body(fn, f"[{label}]")
            except NotAttempted:
                print(f"[{label}] exercise not attempted yet")
                return False
            print(f"[{label}] all checks PASSED")
            return True
        return run
    return decorate
