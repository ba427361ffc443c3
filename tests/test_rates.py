"""capture/rates.py: the one table of frame rates, exact rationals, and one-line refusals."""

from __future__ import annotations

import ast
from fractions import Fraction
from pathlib import Path

import pytest

from capture.rates import RATES, parse_rate, rate_label
from capture.rig import SMPTE_RATES
from geometry.errors import InputError


@pytest.mark.parametrize("text, exact", [("23.976", Fraction(24000, 1001)), ("24", Fraction(24)), ("25", Fraction(25)),
                                         ("29.97", Fraction(30000, 1001)), ("30", Fraction(30)), ("50", Fraction(50)),
                                         ("59.94", Fraction(60000, 1001)), ("60", Fraction(60)),
                                         ("30000/1001", Fraction(30000, 1001)), (" 25.0 ", Fraction(25)),
                                         (59.94, Fraction(60000, 1001))])
def test_parse_rate_gives_the_exact_table_rate(text, exact):
    assert parse_rate(text) == exact and rate_label(exact) in RATES


@pytest.mark.parametrize("text", ["26", "0", "-25", "abc", "1/0", "120", "59.9"])
def test_parse_rate_refuses_anything_else_in_one_line(text):
    with pytest.raises(InputError, match="is not supported") as e:
        parse_rate(text)
    assert "\n" not in str(e.value) and "59.94" in str(e.value)


def test_the_rig_uses_the_same_table():
    assert SMPTE_RATES is RATES


def test_one_named_default_and_drop_frame():
    from capture.rates import THESIS_FPS, THESIS_RATE, as_fraction, drop_frame_default
    from capture.rig import Rig, dyadic_rig

    assert THESIS_FPS == Fraction(60000, 1001) == parse_rate(THESIS_RATE) and Rig().fps == dyadic_rig().fps == "59.94"
    assert [name for name, r in RATES.items() if drop_frame_default(r)] == ["29.97", "59.94"]
    assert as_fraction(60000 / 1001) == THESIS_FPS and as_fraction(15.0) == 15



ROOT = Path(__file__).resolve().parents[1]
CODE = ("app", "capture", "geometry", "tracking", "learning", "bench")  # the non-test code
ALLOWED = {"capture/rates.py"}                # the one rate table (the thesis presets take THESIS_FPS from it)
BARE = {59.94, 60000, 1001}                   # the thesis rate as a number, or its NTSC numerator/denominator
BARE_TEXT = ("59.94", "60000/1001")


def _docstrings(tree: ast.AST) -> set[int]:
    """ids of the docstring constants of a module, its classes and functions (prose may name the rate)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                out.add(id(first.value))
    return out


def bare_rates(source: str) -> list[tuple[int, object]]:
    """(line, value) of every literal of the thesis rate in code: numbers, and strings holding it (help texts,
    defaults); comments are not in the syntax tree and docstrings are skipped."""
    tree = ast.parse(source)
    skip = _docstrings(tree)
    hits = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Constant) or id(node) in skip or isinstance(node.value, bool):
            continue
        v = node.value
        if (isinstance(v, (int, float)) and v in BARE) or (isinstance(v, str) and any(t in v for t in BARE_TEXT)):
            hits.append((node.lineno, v))
    return sorted(hits, key=lambda h: (h[0], str(h[1])))


def test_the_scan_finds_literals_in_code_not_in_prose():
    src = ('"""Runs at 59.94 fps."""\n# 60000/1001 in a comment\nA = 60000 / 1001\n'
           'def g(fps=59.94, n=1000):\n    """59.94 by default."""\n    return f"{fps} (default 59.94)"\n')
    assert bare_rates(src) == [(3, 1001), (3, 60000), (4, 59.94), (6, " (default 59.94)")]


def test_no_bare_thesis_rate_outside_the_rate_table():
    hits = [f"{p.relative_to(ROOT)}:{line} {v!r}" for top in CODE for p in sorted((ROOT / top).rglob("*.py"))
            if p.relative_to(ROOT).as_posix() not in ALLOWED
            for line, v in bare_rates(p.read_text(encoding="utf-8"))]
    assert not hits, "use capture.rates.THESIS_RATE / THESIS_FPS (or the rig's rate): " + "; ".join(hits)
