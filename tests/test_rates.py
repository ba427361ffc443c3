"""capture/rates.py: the one table of frame rates, exact rationals, and one-line refusals."""

from __future__ import annotations

from fractions import Fraction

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
