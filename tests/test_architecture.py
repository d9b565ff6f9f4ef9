"""docs/architecture.md's equation table is true of the code: every row names exactly one function, which exists
and carries a docstring, and a test that is defined where the row says."""

from __future__ import annotations

import importlib
import re

from tests.support import REPO

DOC = REPO / "docs" / "architecture.md"


def _equation_rows() -> list[list[str]]:
    text = DOC.read_text(encoding="utf-8")
    section = text.split("## Equations → functions → tests", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in section.splitlines() if ln.startswith("| ") and not ln.startswith("| equation")]
    return [[c.strip() for c in re.split(r"(?<!\\)\|", ln)[1:-1]] for ln in rows]


def test_every_row_names_one_existing_function_and_a_defined_test():
    rows = _equation_rows()
    assert len(rows) >= 20
    for equation, function, test in rows:
        names = re.findall(r"`([^`]+)`", function)
        assert len(names) == 1, f"{equation}: {function} must name exactly one function"
        module, _, name = names[0].rpartition(".")
        obj = getattr(importlib.import_module(module), name)
        assert callable(obj) and (obj.__doc__ or "").strip(), f"{names[0]} has no docstring"
        (ref,) = re.findall(r"`([^`]+)`", test)
        path, _, test_name = ref.partition("::")
        source = (REPO / path).read_text(encoding="utf-8")
        assert re.search(rf"^def {re.escape(test_name)}\(", source, re.M), f"{ref} is not defined"


def test_paper_equations_are_named_in_the_docstrings():
    """A row that cites a paper equation "(N)" points at a function whose docstring names that equation."""
    missing = []
    for equation, function, _ in _equation_rows():
        cited = re.match(r"\((\d)\)", equation)
        if not cited:
            continue
        module, _, name = re.findall(r"`([^`]+)`", function)[0].rpartition(".")
        doc = getattr(importlib.import_module(module), name).__doc__
        n = cited.group(1)
        if not re.search(rf"[Ee]qs?\.? ?\(?(\d\)?[-–,] ?\(?)?{n}\b|\({n}\)", doc):
            missing.append(f"{module}.{name}: eq. ({n})")
    assert not missing, missing
