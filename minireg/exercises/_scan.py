"""The static look at a student's function, before it runs (layer 1 of :mod:`._guard`).

:class:`Scan` walks everything reachable from the function without running any of it: its code
objects (nested ones included), closure cells, default arguments, the globals and attributes its
code names, and, recursively, every function, class (``staticmethod`` and ``classmethod``
included), container, ``functools.partial`` and object reachable from those. It finds a forbidden
function held anywhere there, and a copy of one (:func:`fingerprint`), whatever it is called.
Library functions (minireg's, the standard library's, installed packages') are not entered: what
they call is for the run-time layers; the graders' own modules are entered, and are refused.
"""

import builtins
import collections
import contextlib
import dataclasses
import dis
import functools
import inspect
import os
import sys
import sysconfig
import types

__all__ = ["Scan", "Target", "fingerprint", "internal", "key"]

_HERE = os.path.dirname(os.path.realpath(__file__))


@dataclasses.dataclass
class Target:
    """One forbidden thing: the attribute to patch, the objects that are it, the code to spot."""

    shown: str
    message: str
    owner: object = None
    attr: str = None
    objects: tuple = ()
    codes: tuple = ()
    method: tuple = None  # (class, name) when the owner is a class: ``x.name`` on anything


@functools.cache
def _library_dirs():
    paths = sysconfig.get_paths()
    return tuple({os.path.realpath(paths[k]) + os.sep
                  for k in ("stdlib", "platstdlib", "purelib", "platlib") if k in paths})


@functools.cache
def _is_grader_file(filename):
    path = os.path.realpath(filename)
    return os.path.dirname(path) == _HERE and os.path.basename(path).startswith("ex")


def _is_library_module(module):
    """minireg (but not a grader module), the standard library or an installed package."""
    name = getattr(module, "__name__", None)
    if not isinstance(name, str) or sys.modules.get(name) is not module or name == "__main__":
        return False
    if name.split(".")[0] == "minireg":
        return not _is_grader_file(getattr(module, "__file__", "") or "")
    path = getattr(module, "__file__", None)
    if path is None:
        return name in sys.builtin_module_names
    return os.path.realpath(path).startswith(_library_dirs())


def _is_library_function(fn):
    module = sys.modules.get(getattr(fn, "__module__", None) or "")
    return module is not None and _is_library_module(module) and fn.__globals__ is vars(module)


def _is_library_class(cls):
    module = sys.modules.get(getattr(cls, "__module__", None) or "")
    return module is not None and _is_library_module(module) \
        and getattr(module, cls.__name__, None) is cls


def internal(code):
    """A :class:`Target` for a grader module's own code, or ``None``."""
    if not _is_grader_file(code.co_filename):
        return None
    module = "minireg.exercises." + os.path.basename(code.co_filename).removesuffix(".py")
    shown = f"{module}.{code.co_qualname}"
    return Target(shown, f"must not call {shown}: it is the grader's own code")


def _codes(code):
    yield code
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            yield from _codes(const)


def key(code):
    """A cheap first test of :func:`fingerprint`: names, local names and arity."""
    return code.co_names, code.co_varnames, code.co_argcount


_JUMPS = frozenset(dis.hasjrel) | frozenset(dis.hasjabs)


def _hashable(value):
    try:
        hash(value)
    except TypeError:
        return repr(value)
    return value


def _const(c):
    if isinstance(c, types.CodeType):
        return fingerprint(c)
    if isinstance(c, str) and "\n" in c:  # a docstring, indented as a method or dedented
        return "str", inspect.cleandoc(c)
    return type(c).__name__, c


def fingerprint(code):
    """What a copy of ``code`` keeps: its instructions, names and constants (nested code included).

    The instructions are compared up to what compiling the same source elsewhere changes: in
    Python 3.11 a call of a module's function compiles to ``LOAD_GLOBAL NULL + m; LOAD_ATTR f``
    where ``m`` is imported at the top of the module, and to ``LOAD_GLOBAL m; LOAD_METHOD f`` (or
    with a ``PUSH_NULL``) in source executed on its own, and the jump offsets follow. So
    ``LOAD_METHOD`` counts as ``LOAD_ATTR``, ``PUSH_NULL`` is left out, and a jump is known by the
    index of its target; docstrings are compared without their indentation.
    """
    ins, at = [], {}  # the instructions kept; offset -> index of the next one kept
    for i in dis.get_instructions(code):
        at[i.offset] = len(ins)
        if i.opname != "PUSH_NULL":
            ins.append(i)
    ops = tuple(("LOAD_ATTR" if i.opname == "LOAD_METHOD" else i.opname,
                 at.get(i.argval) if i.opcode in _JUMPS
                 else None if isinstance(i.argval, types.CodeType) else _hashable(i.argval))
                for i in ins)
    return key(code), tuple(_const(c) for c in code.co_consts), ops


_ATTR_OPS = {"LOAD_ATTR", "LOAD_METHOD", "LOAD_SUPER_ATTR", "IMPORT_FROM", "STORE_ATTR"}


def _chains(code):
    """``(head, name, attrs)`` for each dotted name in ``code``: ``head`` is ``"global"``,
    ``"deref"``, ``"import"`` (``name`` a module path) or ``None`` (a local, a call's result)."""
    chains, current, last_import = [], None, None
    for ins in dis.get_instructions(code):
        op = ins.opname
        if op == "IMPORT_FROM":
            chains.append(("import", last_import, [ins.argval]))
            current = None
        elif op in _ATTR_OPS:
            if current is None:
                current = (None, None, [])
                chains.append(current)
            current[2].append(ins.argval)
        elif op in ("LOAD_GLOBAL", "LOAD_NAME"):
            current = ("global", ins.argval, [])
            chains.append(current)
        elif op in ("LOAD_DEREF", "LOAD_CLASSDEREF"):
            current = ("deref", ins.argval, [])
            chains.append(current)
        elif op == "IMPORT_NAME":
            last_import = ins.argval
            current = ("import", ins.argval, [])
            chains.append(current)
        else:
            current = None
    return chains


_LEAVES = (str, bytes, int, float, complex, bool, type(None), range, type(Ellipsis))


class Scan:
    """Everything reachable from the student's function, checked against the forbidden targets."""

    LIMIT = 20_000  # objects looked at, at most

    def __init__(self, forbidden):
        self.by_id = {id(o): t for t in forbidden for o in t.objects}
        self.by_code = {fingerprint(c): t for t in forbidden for c in t.codes}
        self.keys = {key(c) for t in forbidden for c in t.codes}
        self.by_method = {t.method[1]: t for t in forbidden if t.method}
        self.queue, self.seen, self.keep = collections.deque(), set(), []
        # attributes of objects the scan cannot know, and string constants: name -> where
        self.modules, self.classes, self.loose, self.strings = [], [], {}, {}
        self.found = self.internal = None

    def run(self, fn):
        """``(target, where)`` of the first forbidden thing found, else ``None``."""
        self.push(fn, "the function you handed in")
        while not self.found:
            while self.queue and not self.found and len(self.seen) < self.LIMIT:
                self.visit(*self.queue.popleft())
            if self.found or not self._resolve_loose():
                break
        return self.found or self.internal

    def push(self, obj, where):
        if id(obj) in self.seen or isinstance(obj, _LEAVES):
            return
        self.seen.add(id(obj))
        self.keep.append(obj)  # alive until the scan ends: ids stay unique
        target = self.by_id.get(id(obj))
        if target is None:
            self.queue.append((obj, where))
        elif self.found is None:
            self.found = (target, where)

    def visit(self, obj, where):
        if isinstance(obj, types.FunctionType):
            self.function(obj, where)
        elif isinstance(obj, types.MethodType):
            self.push(obj.__func__, where)
            self.push(obj.__self__, f"{where}, its object")
        elif isinstance(obj, (functools.partial, functools.partialmethod)):
            self.push(obj.func, where)
            for i, a in enumerate(obj.args):
                self.push(a, f"{where}, its argument {i}")
            for k, v in obj.keywords.items():
                self.push(v, f"{where}, its argument {k}")
        elif isinstance(obj, (staticmethod, classmethod)):
            self.push(obj.__func__, where)
        elif isinstance(obj, property):
            for f in (obj.fget, obj.fset, obj.fdel):
                self.push(f, where)
        elif isinstance(obj, types.ModuleType):
            self.modules.append(obj)
        elif isinstance(obj, type):
            self.cls(obj, where)
        elif isinstance(obj, (dict, types.MappingProxyType)):
            for k, v in list(obj.items())[:self.LIMIT]:
                self.push(k, f"{where}, a key")
                self.push(v, f"{where}[{k!r}]" if isinstance(k, (str, int)) else f"{where}, a value")
        elif isinstance(obj, (list, tuple, set, frozenset, collections.deque)):
            for i, v in enumerate(list(obj)[:self.LIMIT]):
                self.push(v, f"{where}[{i}]")
        elif isinstance(obj, types.CellType):
            with contextlib.suppress(ValueError):
                self.push(obj.cell_contents, where)
        elif not callable(obj) and type(obj).__module__.split(".")[0] in ("torch", "numpy"):
            return  # tensors, arrays, dtypes
        else:  # any other object: its class (``__call__``) and, unless a library's, its attributes
            if type(obj).__module__ != "builtins":
                self.push(type(obj), f"{where}, its class")
            if not _is_library_class(type(obj)):
                with contextlib.suppress(TypeError):
                    for k, v in vars(obj).items():
                        self.push(v, f"{where}.{k}")

    def cls(self, cls, where):
        if cls.__module__ == "builtins":
            return
        if _is_library_class(cls):
            self.classes.append(cls)
            return
        for klass in cls.__mro__:
            if klass.__module__ == "builtins" or _is_library_class(klass):
                self.classes.append(klass)
                continue
            for k, v in vars(klass).items():
                self.push(v, f"{where}, attribute {k}")

    def function(self, fn, where):
        name = getattr(fn, "__qualname__", "a function")
        for code in _codes(fn.__code__):
            target = self.by_code.get(fingerprint(code)) if key(code) in self.keys else None
            if target is not None:
                self.found = self.found or (target, f"{where}: a copy of its code")
                return
            if self.internal is None and (found := internal(code)):
                self.internal = (found, where)
        if _is_library_function(fn):
            return
        self.push(getattr(fn, "__wrapped__", None), where)
        code = fn.__code__
        defaults = fn.__defaults__ or ()
        for arg, v in zip(code.co_varnames[code.co_argcount - len(defaults):code.co_argcount],
                          defaults):
            self.push(v, f"{name}: the default of {arg}")
        for k, v in (fn.__kwdefaults__ or {}).items():
            self.push(v, f"{name}: the default of {k}")
        cells = dict(zip(fn.__code__.co_freevars, fn.__closure__ or ()))
        for k, cell in cells.items():
            self.push(cell, f"{name}: the variable {k} it captured")
        for k, v in vars(fn).items():
            self.push(v, f"{name}.{k}")
        for code in _codes(fn.__code__):
            for const in code.co_consts:
                if isinstance(const, str):  # getattr(module, "name"), import_module("name")
                    self.strings.setdefault(const, f"{name}: the string {const!r}")
                    if const in sys.modules:
                        self.push(sys.modules[const], where)
            for head, head_name, attrs in _chains(code):
                self.chain(fn, code, cells, head, head_name, attrs, name)

    def chain(self, fn, code, cells, head, head_name, attrs, name):
        """Follow ``head.attr1.attr2`` as far as it resolves without running code."""
        value, known = None, False
        if head == "global":
            scope = fn.__globals__ if head_name in fn.__globals__ else vars(builtins)
            value, known = scope.get(head_name), head_name in scope
        elif head == "deref" and code is fn.__code__ and head_name in cells:
            with contextlib.suppress(ValueError):
                value, known = cells[head_name].cell_contents, True
        elif head == "import" and head_name:
            parts = head_name.split(".")
            for i in range(1, len(parts) + 1):  # `import a.b` also binds the package a
                if (module := sys.modules.get(".".join(parts[:i]))) is not None:
                    self.push(module, f"{name}: import {head_name}")
            value = sys.modules.get(head_name)
            known = value is not None
        shown = head_name if head in ("global", "deref", "import") else ""
        if known and head != "import":
            self.push(value, f"{name}: {head_name}")
        for attr in attrs:
            if known:
                value, known = _static_getattr(value, attr)
                shown = f"{shown}.{attr}" if shown else attr
                if known:
                    self.push(value, f"{name}: {shown}")
                    continue
            self.loose.setdefault(attr, f"{name}: .{attr}")

    def _resolve_loose(self):
        """Attributes taken of objects the scan cannot know: try every module and class reached,
        then the forbidden methods by name. ``True`` when that reached something new."""
        before = len(self.seen)
        for owner in self.modules + self.classes:
            for attr, where in list(self.loose.items()) + list(self.strings.items()):
                value, known = _static_getattr(owner, attr)
                if known:
                    self.push(value, where)
                    if self.found:
                        return True
        for attr, where in self.loose.items():
            if attr in self.by_method and self.found is None:
                self.found = (self.by_method[attr], f"{where}, a method of that name")
                return True
        return len(self.seen) > before


def _static_getattr(owner, attr):
    """``(owner.attr, True)`` for modules and classes without running code, else ``(None, False)``."""
    try:
        if isinstance(owner, types.ModuleType):
            d = vars(owner)
            return (d[attr], True) if attr in d else (None, False)
        return inspect.getattr_static(owner, attr), True
    except (AttributeError, TypeError):
        return None, False
