"""The frame rates the workstation accepts, as exact rationals (NTSC rates are n·1000/1001), in one table."""

from __future__ import annotations

from fractions import Fraction

from geometry.errors import InputError

RATES: dict[str, Fraction] = {"23.976": Fraction(24000, 1001), "24": Fraction(24), "25": Fraction(25),
                              "29.97": Fraction(30000, 1001), "30": Fraction(30), "50": Fraction(50),
                              "59.94": Fraction(60000, 1001), "60": Fraction(60)}
THESIS_RATE = "59.94"  # the thesis rig's rate: the one default of every clock (features, corpus, rigs, nulls ...)
THESIS_FPS = RATES[THESIS_RATE]
NTSC_DENOMINATOR = 1001  # NTSC rates are n·1000/1001: a measured rate is snapped to a fraction no finer


def parse_rate(text: str | float | Fraction) -> Fraction:
    """'25', '29.97', '30000/1001', 59.94 ... -> the exact table rate; anything else is refused in one line."""
    s = str(text).strip()
    if s in RATES:
        return RATES[s]
    try:
        value = Fraction(s)
    except (ValueError, ZeroDivisionError):
        value = None
    if value is not None:
        for exact in RATES.values():
            if value == exact or abs(float(value) - float(exact)) < 5e-4:
                return exact
    raise InputError(f"frame rate {s!r} is not supported", hint=f"use one of {', '.join(RATES)} (frames per second)")


def rate_label(rate: Fraction) -> str:
    """The table's name of an exact rate ('59.94' for 60000/1001)."""
    for name, exact in RATES.items():
        if exact == rate:
            return name
    return f"{rate.numerator}/{rate.denominator}"


def as_fraction(fps: float | Fraction | str) -> Fraction:
    """Any frame rate (a table rate or not, e.g. a file's) as a Fraction no finer than the NTSC denominator."""
    return Fraction(fps).limit_denominator(NTSC_DENOMINATOR)


def drop_frame_default(rate: Fraction) -> bool:
    """Whether timecode at this rate is drop-frame by default (29.97 and 59.94; 23.976 is counted non-drop)."""
    return rate.denominator == NTSC_DENOMINATOR and round(rate) % 30 == 0
