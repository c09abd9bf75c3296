"""Auto-graders for the course exercises.

Each notebook ends with exercises: the reader fills in a stub ``def student_fn(...)`` and runs a
grader such as :func:`minireg.exercises.ex01_ddpm.check_predict_x0` on it. A grader calls the stub
on random inputs, compares the result with the library's own function and prints one line per
check::

    [1.1 predict_x0] linear schedule: PASSED
    [1.1 predict_x0] cosine schedule: FAILED: <a hint> (largest absolute error 3.2e-01)
    [1.1 predict_x0] these inputs came from seed=2739; check_predict_x0(your_function, seed=2739) repeats them

A failed check raises ``AssertionError`` (so a notebook stops there); a stub that still raises
``NotImplementedError`` prints ``exercise not attempted yet`` and the grader returns ``False``, so a
fresh notebook runs top to bottom. Graders never print the expected values.

What a grader makes sure of, so that only the student's own work passes:

* **Fresh inputs.** Every call draws new random inputs (the seed comes from ``secrets``), so no
  table of answers to earlier inputs helps. The seed of a failed run is printed, and
  ``grader(fn, seed=...)`` replays it (a replay says so when it passes).
* **Expected values after the call.** A grader computes what it compares with only after the
  student's function has returned, from the inputs, in helpers whose frames are gone by then:
  while the student's code runs, no frame on the stack (nor any object alive) holds them. What
  the student's function returns is copied into plain tensors, numbers and containers at once
  (:func:`call_student`), so no code of the student's runs after the expected values exist.
* **No shortcut through the library.** A grader may name the ``minireg`` (or torch, numpy)
  functions the exercise re-implements or says not to use (``grader(label, forbid=...)``). The
  student's function fails when it reaches one of them by any route: by name, as a default
  argument, in a closure, a dict or other container, a class (``staticmethod`` included), a
  ``functools.partial``, a copy of the function (``types.FunctionType(fn.__code__, ...)``, source
  executed again), a reloaded module, or a reference found at run time. The message names the
  function and where it was found: ``exercise 2.2 must not call minireg.lie.so3_log: write it
  yourself (found in student_rotation_angle: lie.so3_log)``. The graders' own modules count as
  library too, and ``importlib.reload`` and ``sys.setprofile`` are refused everywhere. How:
  :mod:`minireg.exercises._guard`.

What no grader can stop: the student's code runs in the grader's own process, so code that
edits the graders themselves (``minireg.exercises.check = ...``, ``torch.allclose = ...``),
switches the call monitor off and on again, works in another thread or process, or reads memory
directly (``ctypes``) can fake a pass. The graders are a check of one's own work, not an exam
proctor.
"""

import functools
import inspect
import math
import secrets

import numpy as np
import torch

from ._guard import ForbiddenCall, guarded

__all__ = ["ForbiddenCall", "NotAttempted", "call_student", "check", "check_close", "fresh_seed",
           "grader", "random_betas"]


class NotAttempted(Exception):
    """Raised by :func:`call_student` when the stub still raises ``NotImplementedError``."""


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


class _NotPlain(Exception):
    """What the student's function returned is not made of tensors, numbers and containers."""


def _plain(value):
    """A copy of ``value`` made of plain tensors, arrays, numbers, strings, tuples, lists and dicts.

    Runs right after the student's function returns (any code of the student's it triggers runs
    before the grader computes its expected values), so nothing the grader later does with the
    copy can run student code.
    """
    if isinstance(value, torch.Tensor):
        if type(value) not in (torch.Tensor, torch.nn.Parameter):
            raise _NotPlain(f"return a plain torch.Tensor, not a {type(value).__name__}")
        return torch.Tensor.detach(value).clone()
    if isinstance(value, (bool, type(None), str)):
        return value
    if isinstance(value, np.ndarray):
        if value.dtype == object:
            raise _NotPlain("return a numeric array, not one of Python objects")
        return np.array(value, copy=True, subok=False)
    if isinstance(value, np.generic):
        return value.dtype.type(value.item())
    if isinstance(value, int):
        return int(value)
    if isinstance(value, float):
        return float(value)
    if isinstance(value, complex):
        return complex(value)
    if isinstance(value, (tuple, list)):
        return (tuple if isinstance(value, tuple) else list)(_plain(v) for v in list(value))
    if isinstance(value, dict):
        return {_plain(k): _plain(v) for k, v in list(dict(value).items())}
    raise _NotPlain(f"return tensors, numbers, tuples, lists or dicts, not {type(value).__name__}")


def call_student(fn, *args, **kwargs):
    """Call the student's ``fn``; a ``NotImplementedError`` becomes :class:`NotAttempted`.

    Any other exception fails the exercise with its type and message (and no reference values).
    Inputs are cloned, so a function that edits its arguments in place cannot spoil later checks;
    the result is copied by :func:`_plain`.
    """
    args = [a.clone() if isinstance(a, torch.Tensor) else a for a in args]
    name = getattr(fn, "__name__", "the function")
    try:
        return _plain(fn(*args, **kwargs))
    except NotImplementedError as err:
        raise NotAttempted from err
    except (ForbiddenCall, _NotPlain) as err:
        print(f"{name}: FAILED: {err}")
        raise AssertionError(f"{name}: {err}") from err
    except Exception as err:  # report any failure of the student's code as a failed check
        print(f"{name}: FAILED: it raised {type(err).__name__}: {err}")
        raise AssertionError(f"{name} raised {type(err).__name__}: {err}") from err


def fresh_seed():
    """A new seed for a grader's inputs, from the operating system's randomness."""
    return secrets.randbits(31)


def random_betas(generator, T, kind="cosine"):
    """A random ``betas (T + 1,)`` float64 with ``betas[0] = 0``: a schedule of the ``kind`` given
    (``"cosine"``, ``"linear"`` or ``"random"``) with randomly drawn parameters, so that no table
    of known schedules holds it."""
    u = torch.rand(3, generator=generator, dtype=torch.float64)
    if kind == "cosine":  # Nichol & Dhariwal's, with offset s in [0.004, 0.02]
        s = 0.004 + 0.016 * u[0].item()
        t = torch.arange(T + 1, dtype=torch.float64)
        f = torch.cos((t / T + s) / (1 + s) * math.pi / 2) ** 2
        betas = (1 - f[1:] / f[:-1]).clamp(max=0.999)
    elif kind == "linear":  # Ho et al.'s, from beta_1 in [5e-5, 5e-4] to beta_T in [0.01, 0.04]
        betas = torch.linspace(5e-5 + 4.5e-4 * u[0].item(), 0.01 + 0.03 * u[1].item(), T,
                               dtype=torch.float64)
    elif kind == "random":  # increasing, otherwise arbitrary
        betas = (1e-4 + 0.2 * torch.rand(T, generator=generator, dtype=torch.float64)).sort().values
    else:
        raise ValueError(f"unknown kind {kind!r}")
    betas = betas * (1 + 0.02 * (torch.rand(T, generator=generator, dtype=torch.float64) - 0.5))
    return torch.cat([betas.new_zeros(1), betas.clamp(1e-6, 0.999)])


def grader(label, forbid=()):
    """Decorate ``check_x(student_fn, label, seed)``: prefixes messages, draws the seed, guards
    the student's function and handles unattempted stubs.

    The decorated grader ``check_x(student_fn, seed=None)`` returns ``True`` when every check
    passed, ``False`` (after printing ``[label] exercise not attempted yet``) when the stub raises
    ``NotImplementedError``, and raises ``AssertionError`` on the first failed check, after
    printing the seed that replays its inputs. The body draws all its inputs from ``seed``.

    Args:
        label: ``"<exercise number> <name>"``, e.g. ``"2.2 rotation_angle"``.
        forbid: the functions the student's function must not reach: dotted paths
            (``"minireg.lie.so3_log"``, ``"minireg.schedules.NoiseSchedule.respace"``,
            ``"torch.linalg.inv"``) or ``(path, name shown in the message)`` pairs.
    """
    number = label.split()[0]

    def decorate(body):
        takes_seed = len(inspect.signature(body).parameters) >= 3

        @functools.wraps(body)
        def run(student_fn, seed=None):
            if not callable(student_fn):
                raise TypeError(f"[{label}] pass your function itself, got {type(student_fn).__name__}")
            replay = seed is not None
            seed = fresh_seed() if seed is None else int(seed)
            fn = guarded(student_fn, number, forbid)
            try:
                body(fn, f"[{label}]", seed) if takes_seed else body(fn, f"[{label}]")
            except NotAttempted:
                print(f"[{label}] exercise not attempted yet")
                return False
            except AssertionError:
                if takes_seed:
                    print(f"[{label}] these inputs came from seed={seed}; "
                          f"{run.__name__}(your_function, seed={seed}) repeats them")
                raise
            if replay:
                print(f"[{label}] all checks PASSED on the inputs of seed={seed} (a replay: "
                      "without seed= the grader draws fresh inputs)")
            else:
                print(f"[{label}] all checks PASSED")
            return True
        return run
    return decorate
