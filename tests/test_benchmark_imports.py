"""Every name the benchmarks and scripts import from ``minireg`` exists.

The benchmarks do not run in CI (they take minutes to hours), so a renamed or moved library name
would break them unseen: ``bench_perturbations.py`` imported ``TABLE2_KEYS`` from
``minireg.experiments`` for a while after it had moved to ``minireg.paper``. The files are read
with ``ast``, nothing in them runs.
"""

import ast
import importlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FILES = sorted([*(ROOT / "tests" / "benchmarks").glob("*.py"), *(ROOT / "scripts").glob("*.py"),
                *(ROOT / "data_scripts").glob("*.py")])


def _guarded(tree):
    """The import statements inside a ``try`` that catches ``ImportError``, and in its handlers (a
    script that also runs at older commits, such as ``bench_train_step.py``, tries the new
    place first and the old one after)."""
    guarded = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Try) and any(
                isinstance(h.type, ast.Name) and h.type.id in ("ImportError", "ModuleNotFoundError")
                for h in node.handlers):
            guarded.update(id(n) for part in (node.body, node.handlers) for stmt in part
                           for n in ast.walk(stmt))
    return guarded


def minireg_imports(path):
    """``(module, name, line)`` of each unguarded ``from minireg... import name`` in ``path``."""
    tree = ast.parse(path.read_text(), str(path))
    guarded = _guarded(tree)
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and \
                node.module.split(".")[0] == "minireg" and id(node) not in guarded:
            yield from ((node.module, alias.name, node.lineno) for alias in node.names)


@pytest.mark.parametrize("path", FILES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_imported_minireg_name_exists(path):
    missing = []
    for module, name, line in minireg_imports(path):
        mod = importlib.import_module(module)
        if not hasattr(mod, name):
            try:  # a submodule: from minireg.data import perturb
                importlib.import_module(f"{module}.{name}")
            except ModuleNotFoundError:
                missing.append(f"line {line}: {name} from {module}")
    assert not missing, f"{path.name} imports names that minireg does not have: {missing}"


def test_the_walk_finds_the_imports_and_leaves_the_guarded_ones():
    found = {(m, n) for m, n, _ in minireg_imports(ROOT / "tests" / "benchmarks" /
                                                   "bench_perturbations.py")}
    assert ("minireg.paper", "TABLE2_KEYS") in found
    guarded = {(m, n) for m, n, _ in minireg_imports(ROOT / "tests" / "benchmarks" /
                                                     "bench_train_step.py")}
    assert ("minireg.lie_sampling", "random_se3") not in guarded
    assert ("minireg.diffusion", "DiffusionConfig") in guarded
