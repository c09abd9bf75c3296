"""Every number a notebook's prose quotes is either computed in the notebook or cites its source.

Issue 34: a student must be able to tell what was measured in front of them. A quoted number is a
decimal (``0.65``, ``-0.22``) or a percentage (``33%``) in a markdown cell, outside code spans and
math-free section labels (``Section 4.1``, ``Eq. 8``, ``exercise 5.1``, a heading's ``2.3``).
Integers are not checked: they are mostly counts, equation and section numbers.

A quoted number is backed when the same digits (up to a sign) appear in
- an output of the notebook (text and ``text/plain``; not HTML, whose scene data holds every
  digit string there is) or the source of one of its code cells (a constant the code sets), or
- a repository file whose path the same markdown cell names (a results file, the library module
  that holds the paper's table or a schedule's constants, a doc).
A percentage is also backed by a fraction that rounds to it (``0.33`` for ``33%``).
"""

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))

CODE_SPAN = re.compile(r"```.*?```|`[^`]*`", re.DOTALL)
HEADING_NUMBER = re.compile(r"(?m)^(#+\s*)\d+(?:\.\d+)*")
QUOTED = re.compile(r"(?<![\w.^])[+\-−]?\d+\.\d+(?!\w|\.\d)(?:\s?%)?|(?<![\w.^])\d+\s?%")
LABEL = re.compile(r"(exercises?|ex|§|sections?|eqs?|equations?|table|fig|figure|alg|algorithm|"
                   r"cells?|notebook|python|torch|version)\.?\s*$", re.IGNORECASE)
PATH = re.compile(r"(?:[\w.-]+/)+[\w.-]+\.(?:md|json|py|txt|csv)")
NUMBER = re.compile(r"\d+(?:\.\d+)?")


def quoted_numbers(markdown):
    """``[(number, context)]``: the numbers a markdown text quotes (see the module docstring)."""
    text = HEADING_NUMBER.sub(r"\1", CODE_SPAN.sub(" ", markdown))
    found = []
    for m in QUOTED.finditer(text):
        if LABEL.search(text[max(0, m.start() - 20):m.start()]):
            continue
        found.append((m.group(0).strip(), " ".join(text[max(0, m.start() - 60):m.end() + 20].split())))
    return found


def backed(number, digits):
    """Whether the quoted ``number`` (a string) is in ``digits``, a set of digit strings."""
    value = number.rstrip("%").strip().lstrip("+-−")
    if value in digits:
        return True
    if number.endswith("%"):
        fraction = float(value) / 100
        return any("." in d and abs(float(d) - fraction) < 5e-3 for d in digits if len(d) < 12)
    return False


def notebook_digits(cells):
    """The digit strings of a notebook's code and its text outputs."""
    texts = []
    for cell in cells:
        if cell["cell_type"] != "code":
            continue
        texts.append("".join(cell["source"]))
        for output in cell.get("outputs", []):
            texts.append("".join(output.get("text", "")))
            texts.append("".join(output.get("data", {}).get("text/plain", "")))
    return set(NUMBER.findall("\n".join(texts)))


def unbacked(path):
    """``[(cell index, number, context)]`` of ``path``'s quoted numbers that nothing backs."""
    cells = json.loads(path.read_text())["cells"]
    own = notebook_digits(cells)
    missing = []
    for i, cell in enumerate(cells):
        if cell["cell_type"] != "markdown":
            continue
        markdown = "".join(cell["source"])
        cited = set()
        for name in PATH.findall(markdown):
            if (ROOT / name).is_file():
                cited |= set(NUMBER.findall((ROOT / name).read_text()))
        missing += [(i, n, c) for n, c in quoted_numbers(markdown) if not backed(n, own | cited)]
    return missing


def test_quoted_numbers_finds_what_it_should():
    md = ("## 2.3 Heading\nDiff-DCP reaches 0.65 at 5° (Section 4.1, Eq. 8, exercise 5.1), 33% "
          "of the time; `lr = 0.001` is code; 2 steps.")
    assert [n for n, _ in quoted_numbers(md)] == ["0.65", "33%"]
    assert backed("0.65", {"0.65"}) and backed("+0.65", {"0.65"}) and not backed("0.65", {"0.650"})
    assert backed("33%", {"0.331"}) and not backed("33%", {"0.34"})


def test_unbacked_sees_outputs_and_citations(tmp_path):
    def nb(cells):
        path = tmp_path / "nb.ipynb"
        path.write_text(json.dumps({"cells": cells}))
        return path

    code = {"cell_type": "code", "source": ["x = 1\n"],
            "outputs": [{"output_type": "stream", "text": ["score 0.42\n"]}]}
    assert unbacked(nb([code, {"cell_type": "markdown", "source": ["It scores 0.42."]}])) == []
    missing = unbacked(nb([code, {"cell_type": "markdown", "source": ["It scores 0.43."]}]))
    assert [(i, n) for i, n, _ in missing] == [(1, "0.43")]
    cite = {"cell_type": "markdown", "source": ["Cosine: s = 0.008 (`minireg/schedules.py`)."]}
    assert unbacked(nb([cite])) == []


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_every_quoted_number_is_computed_or_cited(path):
    missing = unbacked(path)
    assert not missing, f"{path.name}: numbers in markdown that no output, code cell or cited " \
        "file holds (compute them in the notebook or name the file they come from):\n" + \
        "\n".join(f"  cell {i}: {n!r} in '...{c}...'" for i, n, c in missing)
