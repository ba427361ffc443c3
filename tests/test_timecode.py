"""SMPTE timecode against known values of drop-frame counting."""

from __future__ import annotations

from fractions import Fraction

import pytest

from capture.timecode import from_frames, offset_frames, to_frames
from geometry.errors import InputError

R5994 = Fraction(60000, 1001)
R2997 = Fraction(30000, 1001)


@pytest.mark.parametrize("tc, rate, frames", [
    ("01:00:00;00", R2997, 107892),      # one hour of 29.97 DF is 107,892 frames
    ("01:00:00;00", R5994, 215784),      # and twice that at 59.94 DF
    ("00:01:00;02", R2997, 1800),        # 00;00 and 00;01 do not exist at minute 1
    ("00:01:00;04", R5994, 3600),
    ("00:10:00;00", R5994, 35964),       # every tenth minute keeps its numbers
    ("00:00:01:00", Fraction(25), 25),
    ("10:00:00:00", Fraction(60), 2160000),
])
def test_known_frame_counts(tc, rate, frames):
    assert to_frames(tc, rate) == frames
    assert from_frames(frames, rate, drop_frame=rate.denominator != 1) == tc


def test_round_trip_every_frame_of_twenty_minutes():
    for f in range(0, 20 * 60 * 60, 1):
        assert to_frames(from_frames(f, R5994), R5994) == f


def test_dropped_numbers_are_refused():
    with pytest.raises(InputError, match="does not exist"):
        to_frames("00:01:00;02", R5994)


def test_offsets_between_streams():
    assert offset_frames("01:00:01;00", "01:00:00;00", R5994) == 60
    assert offset_frames("00:59:59;59", "01:00:00;00", R5994) == -1


def test_garbage_is_refused():
    with pytest.raises(InputError, match="not a SMPTE timecode"):
        to_frames("1:2", R5994)
