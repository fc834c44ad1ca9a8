"""The mutation sampler (tools/mutation_sample.py) makes the mutants it says it makes, at the right place."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import mutation_sample as ms  # noqa: E402

SOURCE = '''"""Doc 1 + 2."""
def f(a, b):
    s = "é → ü"  # non-ASCII before the operators: ast columns count UTF-8 bytes
    if a < b and not a:
        raise ValueError(f"{a + 1} < {b}")
    return a * 2 - b
'''


def test_each_kind_of_mutant_at_its_place():
    got = {(m.kind, m.line, m.old, m.new) for m in ms.mutants_of("x.py", SOURCE)}
    # an operator's mutant replaces the text between its operands
    assert got == {("compare", 4, " < ", " <= "), ("logic", 4, " and ", " or "), ("not", 4, "not a", "a"),
                   ("arith", 6, " * ", " / "), ("arith", 6, " - ", " + "), ("number", 6, "2", "3"),
                   ("return", 6, "a * 2 - b", "None")}
    # the raise's message, the docstring and the string literal are never mutated
    assert all(m.line not in (1, 3, 5) for m in ms.mutants_of("x.py", SOURCE))


def test_apply_changes_exactly_the_mutated_text_after_non_ascii():
    m = next(m for m in ms.mutants_of("x.py", SOURCE) if m.kind == "compare")
    out = ms.apply(SOURCE, m)
    assert out == SOURCE.replace("if a < b and", "if a <= b and")
    with pytest.raises(AssertionError):  # the source moved on: the mutant no longer applies
        ms.apply(SOURCE.replace("a < b", "a > b"), m)


def test_the_sample_draws_from_every_module():
    pkg = Path(__file__).resolve().parents[1] / "src" / "skyharvest"
    assert len(ms.modules()) == len(list(pkg.rglob("*.py"))) - len(list(pkg.rglob("__pycache__/*.py")))
    assert {"agents/checkpoint.py", "city_geojson.py", "learn/log.py", "cli/__init__.py"} <= set(ms.modules())
