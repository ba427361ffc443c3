"""Praat TextGrid files (short and long text formats) through praatio: words and phones tiers in and out.

Intervals are (start_s, end_s, label); empty intervals (silence) are kept so timing is complete.
A file that does not parse, or lacks the tiers asked for, is refused with an InputError naming it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from geometry.errors import InputError

Interval = tuple[float, float, str]
WORD_TIERS = ("words", "word", "orthography", "transcript")
PHONE_TIERS = ("phones", "phone", "phonemes", "segments")


@dataclass
class TextGridData:
    """The tiers of one TextGrid: every interval tier by name, plus the duration in seconds."""

    path: str
    duration_s: float
    tiers: dict[str, list[Interval]] = field(default_factory=dict)

    def tier(self, names: tuple[str, ...]) -> list[Interval] | None:
        """The first tier whose name (case-insensitive) is in `names`, or None."""
        lower = {k.lower(): k for k in self.tiers}
        for n in names:
            if n in lower:
                return self.tiers[lower[n]]
        return None

    @property
    def words(self) -> list[Interval] | None:
        """The words tier, if there is one."""
        return self.tier(WORD_TIERS)

    @property
    def phones(self) -> list[Interval] | None:
        """The phones tier, if there is one."""
        return self.tier(PHONE_TIERS)


def read_textgrid(path: str | os.PathLike) -> TextGridData:
    """Read a TextGrid (short or long format, UTF-8 or UTF-16) into its interval tiers."""
    from praatio import textgrid

    path = Path(path)
    if not path.is_file():
        raise InputError("TextGrid file not found", path=path, hint="check the path")
    try:
        tg = textgrid.openTextgrid(str(path), includeEmptyIntervals=True, duplicateNamesMode="rename")
    except Exception as e:  # noqa: BLE001 - praatio raises many types for malformed files
        said = " ".join(str(e).split())[:160]  # praatio's messages span lines: one line here
        raise InputError(f"not a readable Praat TextGrid ({type(e).__name__}: {said})", path=path,
                         hint="save it again from Praat as a text TextGrid (intervals in order, none overlapping)"
                         ) from None
    tiers: dict[str, list[Interval]] = {}
    for name in tg.tierNames:
        tier = tg.getTier(name)
        if getattr(tier, "tierType", "") != "IntervalTier":
            continue
        tiers[name] = [(float(e.start), float(e.end), str(e.label)) for e in tier.entries]
    if not tiers:
        raise InputError("the TextGrid has no interval tiers", path=path,
                         hint="it needs a words and/or phones interval tier")
    duration = float(tg.maxTimestamp)
    for name, ivs in tiers.items():
        check_tier(ivs, duration, f"{path}: tier {name!r}")
    return TextGridData(str(path), duration, tiers)


MAX_INTERVALS_PER_S = 50.0  # no speech has more phones than this per second


def check_tier(ivs: list[Interval], duration_s: float, where: str) -> None:
    """Refuse a tier whose times are not finite, run backwards, lie outside the file, or are packed denser
    than any speech (more than MAX_INTERVALS_PER_S labelled intervals per second)."""
    import math

    for s, e, _ in ivs:
        if not (math.isfinite(s) and math.isfinite(e)) or e < s or s < -1e-6 or e > duration_s + 1e-6:
            raise InputError(f"{where}: interval {s:g}-{e:g} s is not inside 0-{duration_s:g} s",
                             hint="fix the interval times in Praat")
    labelled = sum(1 for _, _, lab in ivs if lab.strip())
    if labelled > MAX_INTERVALS_PER_S * max(duration_s, 1.0):
        raise InputError(f"{where}: {labelled} labelled intervals in {duration_s:g} s (at most "
                         f"{MAX_INTERVALS_PER_S:g} per second)", hint="this is not the alignment of this audio")


def write_textgrid(path: str | os.PathLike, tiers: dict[str, list[Interval]], duration_s: float, *,
                   fmt: str = "long") -> Path:
    """Write interval tiers (e.g. {"words": [...], "phones": [...]}) as a long or short text TextGrid."""
    from praatio import textgrid

    if fmt not in ("long", "short"):
        raise InputError(f"unknown TextGrid format '{fmt}'", hint="use 'long' or 'short'")
    path = Path(path)
    tg = textgrid.Textgrid(0.0, float(duration_s))
    for name, intervals in tiers.items():
        entries = [(float(s), float(min(e, duration_s)), lab) for s, e, lab in intervals
                   if lab.strip() and e > s and s < duration_s]
        tg.addTier(textgrid.IntervalTier(name, entries, 0.0, float(duration_s)))
    path.parent.mkdir(parents=True, exist_ok=True)
    tg.save(str(path), format=f"{fmt}_textgrid", includeBlankSpaces=True)
    return path
