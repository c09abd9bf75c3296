"""Every grader of every notebook skips an exercise that is still the notebook's stub."""

import importlib
import inspect
import pkgutil

import pytest

import minireg.exercises
from minireg.exercises.selftest import stub as _stub

GRADERS = [
    getattr(module, name)
    for info in pkgutil.iter_modules(minireg.exercises.__path__)
    for module in [importlib.import_module(f"minireg.exercises.{info.name}")]
    for name, fn in inspect.getmembers(module, inspect.isfunction)
    if name.startswith("check_") and fn.__module__ == module.__name__
]


def test_every_notebook_has_graders():
    assert len({g.__module__ for g in GRADERS}) == 11, sorted({g.__module__ for g in GRADERS})


@pytest.mark.parametrize("grader", GRADERS,
                         ids=lambda g: f"{g.__module__.rsplit('.', 1)[1]}.{g.__name__}")
def test_unattempted_stub_is_skipped_gracefully(grader, capsys):
    assert grader(_stub) is False
    assert capsys.readouterr().out.strip().endswith("exercise not attempted yet")
