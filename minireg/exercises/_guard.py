"""What a grader does to keep the student's function off the library it re-implements.

Three layers, each for what the others cannot see (:func:`guarded` combines them):

1. A static look at the student's function before it runs (:class:`._scan.Scan`): a forbidden
   function held anywhere the function can reach (a default argument, a closure, a dict, a
   class, a ``functools.partial``, ...), or a copy of one (its instructions, names and constants;
   :func:`._scan.fingerprint`), whatever it is called.
2. While it runs, each forbidden function raises :class:`ForbiddenCall` through its module (or
   class), every ``minireg`` module that re-exports it, the student's globals and closure cells.
3. While it runs, a profile hook (``sys.setprofile``) watches every call it makes: a forbidden
   Python function (or a copy of its code) or a forbidden C function reached by a path the
   first two did not see (a module reloaded, code built at run time, a reference fished out of
   a frame) fails the exercise after the call.

A call into the graders' own modules (``minireg/exercises/ex*.py``) is refused the same way: they
hold reference implementations.
"""

import contextlib
import functools
import importlib
import inspect
import sys
import types
from unittest import mock

from ._scan import Scan, Target, fingerprint, internal, key

__all__ = ["ForbiddenCall", "guarded"]

# our own references (in a tuple: patching sys.setprofile for the student must not reach them)
_PROFILE = (sys.setprofile, sys.getprofile)


class ForbiddenCall(Exception):
    """Raised when the student's function calls a function its exercise must not use."""


# the same for every exercise: these would switch off or undo the checks while the function runs
_ALWAYS = (("importlib.reload", "it would undo the grader's checks"),
           ("sys.setprofile", "the grader watches the calls your function makes"))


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


def _layers(obj):
    """``obj`` and what it wraps: ``staticmethod``, ``functools.wraps`` and numpy's dispatchers."""
    seen = []
    while obj is not None and all(obj is not s for s in seen):
        seen.append(obj)
        obj = getattr(obj, "__func__", None) or getattr(obj, "__wrapped__", None) \
            or getattr(obj, "_implementation", None)
    return seen


def targets(forbid, number):
    """:class:`._scan.Target` for each entry of ``forbid`` (a dotted path, or ``(path, shown)``), then
    :data:`_ALWAYS`."""
    out = []
    entries = [(e, e, "write it yourself") if isinstance(e, str) else (*e, "write it yourself")
               for e in forbid] + [(p, p, why) for p, why in _ALWAYS]
    for path, shown, why in entries:
        owner, attr = _resolve(path)
        objects = _layers(inspect.getattr_static(owner, attr) if isinstance(owner, type)
                          else getattr(owner, attr))
        # the innermost Python function only: decorators' wrappers share one code object
        codes = tuple(o.__code__ for o in objects[-1:] if isinstance(o, types.FunctionType))
        if shown != path:  # e.g. NoiseSchedule.__post_init__ shown as NoiseSchedule: the class too
            objects.append(getattr(*_resolve(shown)))
        out.append(Target(shown, f"exercise {number} must not call {shown}: {why}", owner, attr,
                           tuple(objects), codes,
                           (owner, attr) if isinstance(owner, type) else None))
    return out


# --- 2 and 3. while it runs ---------------------------------------------------------------------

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


def _contents(cell):
    try:
        return cell.cell_contents
    except ValueError:  # the captured variable is still unassigned
        return None


def _bindings(target, fn):
    """Context managers that point every name the student's code could reach ``target`` by at
    ``new``: ``minireg`` modules' attributes, the student's globals and closure cells."""
    modules = [m for k, m in list(sys.modules.items()) if k.split(".")[0] == "minireg"]
    for module in modules:
        for name, value in list(vars(module).items()):
            if value is target:
                yield lambda new, module=module, name=name: mock.patch.object(module, name, new)
    student_globals = getattr(fn, "__globals__", {})
    for name, value in list(student_globals.items()):
        if value is target:
            yield lambda new, name=name: _swapped(student_globals, name, new)
    for cell in getattr(fn, "__closure__", None) or ():
        if _contents(cell) is target:
            yield lambda new, cell=cell: _swapped_cell(cell, new)


def _refuser(message, calls):
    def refused(*args, **kwargs):
        calls.append(message)
        raise ForbiddenCall(message)
    return refused


class _Monitor:
    """The profile hook: records the first forbidden call it sees (it never raises)."""

    def __init__(self, forbidden, exempt):
        self.by_code = {fingerprint(c): t for t in forbidden for c in t.codes}
        self.keys = {key(c) for t in forbidden for c in t.codes}
        self.by_id = {id(o): t for t in forbidden for o in t.objects if not inspect.isclass(o)}
        self.by_method = {t.method[1]: t for t in forbidden if t.method}
        self.cache = {id(c): (c, None) for c in exempt}
        self.found = None
        self.previous = None
        self.installed = self.hook  # one bound method, so that `is` can find it again
        self.active = False

    def classify(self, code):
        target = self.by_code.get(fingerprint(code)) if key(code) in self.keys else None
        target = target or internal(code)
        self.cache[id(code)] = (code, target)  # keeps code alive: its id stays unique
        return target

    def hook(self, frame, event, arg):
        if self.active and self.found is None:
            target = None
            if event == "call":
                entry = self.cache.get(id(frame.f_code))
                target = entry[1] if entry is not None else self.classify(frame.f_code)
            elif event == "c_call":
                target = self.by_id.get(id(arg))
                if target is None and getattr(arg, "__name__", None) in self.by_method:
                    t = self.by_method[arg.__name__]
                    if isinstance(getattr(arg, "__self__", None), t.method[0]):
                        target = t
            if target is not None:
                self.found = target
        if self.previous is not None:
            self.previous(frame, event, arg)

    @contextlib.contextmanager
    def watching(self):
        setprofile, getprofile = _PROFILE
        self.previous = getprofile()
        self.active = True
        setprofile(self.installed)
        try:
            yield
        finally:
            self.active = False
            switched = getprofile() is not self.installed
            setprofile(self.previous)
            if switched and self.found is None:
                self.found = Target("sys.setprofile", "must not switch off the grader's call "
                                     "monitor (sys.setprofile)")


def guarded(student_fn, number, forbid):
    """``student_fn`` run under the three checks above; any of them raises :class:`ForbiddenCall`."""
    forbidden = targets(forbid, number)
    verdict = []  # the static look, done once, at the first call

    @functools.wraps(student_fn)
    def run(*args, **kwargs):
        if not verdict:
            verdict.append(Scan(forbidden).run(student_fn))
        if verdict[0] is not None:
            target, where = verdict[0]
            raise ForbiddenCall(_message(target, number, f"found in {where}"))
        calls = []
        monitor = _Monitor(forbidden, exempt=[_refuser("", calls).__code__])
        with contextlib.ExitStack() as stack:
            for target in forbidden:
                refused = _refuser(f"{target.message} (it was called while your function ran)",
                                   calls)
                stack.enter_context(mock.patch.object(target.owner, target.attr, refused))
                for binding in list(_bindings(target.objects[0], student_fn)):
                    stack.enter_context(binding(refused))
            try:
                with monitor.watching():
                    out = student_fn(*args, **kwargs)
            except ForbiddenCall:
                raise
            except Exception:
                if not (calls or monitor.found):
                    raise  # then the refusal below explains the failure better
        if calls:  # the student's code caught the ForbiddenCall and went on
            raise ForbiddenCall(calls[0])
        if monitor.found is not None:
            raise ForbiddenCall(_message(monitor.found, number, "it was called while your "
                                                               "function ran"))
        return out
    if not isinstance(getattr(student_fn, "__name__", None), str):  # a functools.partial
        run.__name__ = "your function"
    return run


def _message(target, number, where):
    text = target.message if target.message.startswith("exercise") \
        else f"exercise {number} {target.message}"
    return f"{text} ({where})"
