"""SMPTE timecode: parse/format frame counts, drop-frame (29.97, 59.94) and non-drop rates.

Drop-frame skips frame *numbers* (not frames) 0..k-1 at the start of every minute except each tenth,
k = 2 at 29.97 and 4 at 59.94, so the label tracks wall-clock time. Separator ';' marks drop-frame.
"""

from __future__ import annotations

import re
from fractions import Fraction

from geometry.errors import InputError

_TC = re.compile(r"^(\d{1,2}):(\d{2}):(\d{2})([:;.,])(\d{2,3})$")


def nominal_fps(rate: Fraction) -> int:
    """The integer frame count per timecode second (30 for 29.97, 60 for 59.94)."""
    return int(round(float(rate)))


def drop_count(rate: Fraction) -> int:
    """Frame numbers dropped per minute in drop-frame mode (0 for integer rates)."""
    n = nominal_fps(rate)
    return 0 if rate.denominator == 1 else n // 15


def to_frames(tc: str, rate: Fraction, drop_frame: bool | None = None) -> int:
    """Timecode string -> frame count since 00:00:00:00 (drop-frame inferred from ';' when None)."""
    m = _TC.match(tc.strip())
    if not m:
        raise InputError(f"not a SMPTE timecode: {tc!r}", hint="expected HH:MM:SS:FF or HH:MM:SS;FF")
    hh, mm, ss, sep, ff = int(m[1]), int(m[2]), int(m[3]), m[4], int(m[5])
    n = nominal_fps(rate)
    if drop_frame is None:
        drop_frame = sep in ";,"
    d = drop_count(rate) if drop_frame else 0
    if mm > 59 or ss > 59 or ff >= n:
        raise InputError(f"timecode {tc!r} is out of range at {float(rate):.3f} fps")
    if d and ss == 0 and mm % 10 != 0 and ff < d:
        raise InputError(f"timecode {tc!r} does not exist in drop-frame (numbers 0-{d - 1} are skipped)")
    total_minutes = 60 * hh + mm
    frames = ((hh * 3600 + mm * 60 + ss) * n) + ff
    return frames - d * (total_minutes - total_minutes // 10)


def from_frames(frames: int, rate: Fraction, drop_frame: bool = True) -> str:
    """Frame count -> timecode string (';' before the frames field in drop-frame)."""
    n = nominal_fps(rate)
    d = drop_count(rate) if drop_frame else 0
    frames = int(frames)
    if d:
        per_10min = 10 * 60 * n - 9 * d
        per_min = 60 * n - d
        tens, rem = divmod(frames, per_10min)
        extra = 0 if rem < d else d * ((rem - d) // per_min)
        frames += 9 * d * tens + extra
    ff = frames % n
    ss = (frames // n) % 60
    mm = (frames // (n * 60)) % 60
    hh = frames // (n * 3600)
    return f"{hh:02d}:{mm:02d}:{ss:02d}{';' if d else ':'}{ff:02d}"


def offset_frames(tc: str, reference_tc: str, rate: Fraction, drop_frame: bool | None = None) -> int:
    """How many frames `tc` starts after `reference_tc` (negative when before)."""
    return to_frames(tc, rate, drop_frame) - to_frames(reference_tc, rate, drop_frame)
