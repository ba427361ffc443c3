"""A session script (the lines the speakers read) and its prompt log (when each line was on the prompter).

Script, CSV with a header `vignette,speaker,text,style` (style may be empty), or TOML:

    [[line]]
    vignette = "V01"
    speaker = "S1"            # a rig subject
    text = "Did you lock the door?"
    styles = ["neutral", "question", "angry"]   # or style = "neutral"; styles repeat the line once per style

The prompt log is JSON lines, one event per prompter action: {"event": "start" | "end" | "retake" | "skip",
"line": i, "t_s": seconds on the take clock, "monotonic_s": ..., "timecode": "HH:MM:SS:FF" (no-device mode)}.
`utterance_rows` turns a log into utterance rows: each line's last attempt, in at its start, out at its end.
"""

from __future__ import annotations

import csv
import json
import os
import tomllib
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from geometry.errors import InputError


@dataclass(frozen=True)
class ScriptLine:
    """One line to read: vignette id, speaker (a rig subject), text, style."""

    vignette: str
    speaker: str
    text: str
    style: str = ""

    def to_dict(self) -> dict[str, str]:
        """Plain form (for logs)."""
        return asdict(self)


def read_script(path: str | os.PathLike, subjects: list[str] | None = None) -> list[ScriptLine]:
    """The lines of a .csv or .toml script; unknown speakers and empty lines are one line naming the file."""
    path = Path(path)
    if not path.is_file():
        raise InputError("script not found", path=path)
    try:
        if path.suffix.lower() == ".toml":
            raw = tomllib.loads(path.read_text(encoding="utf-8")).get("line", [])
        elif path.suffix.lower() == ".csv":
            with open(path, newline="", encoding="utf-8-sig") as fh:
                raw = list(csv.DictReader(fh))
        else:
            raise InputError("a script is a .csv or .toml file", path=path)
    except (OSError, UnicodeDecodeError, csv.Error, tomllib.TOMLDecodeError) as e:
        raise InputError(f"cannot read the script ({e})", path=path) from None
    lines = []
    for n, rec in enumerate(raw, start=1):
        if not isinstance(rec, dict):
            raise InputError(f"line {n} is not a table", path=path)
        speaker, text = str(rec.get("speaker") or "").strip(), str(rec.get("text") or "").strip()
        if not speaker or not text:
            raise InputError(f"script line {n} needs a speaker and a text", path=path,
                             hint="columns: vignette, speaker, text, style")
        if subjects is not None and speaker not in subjects:
            raise InputError(f"script line {n}: speaker {speaker!r} is not a rig subject", path=path,
                             hint=f"subjects are {sorted(subjects)}")
        styles = rec.get("styles") or [rec.get("style") or ""]
        for style in styles if isinstance(styles, list) else [styles]:
            lines.append(ScriptLine(str(rec.get("vignette") or f"L{n:02d}").strip(), speaker, text, str(style).strip()))
    if not lines:
        raise InputError("the script has no lines", path=path)
    return lines


def read_log(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The events of a prompt log (a torn last line, from a crash, is skipped)."""
    out = []
    try:
        with open(path, encoding="utf-8") as fh:
            for line in fh:
                try:
                    out.append(json.loads(line))
                except ValueError:
                    break
    except OSError as e:
        raise InputError(f"cannot read the prompt log ({e.strerror})", path=path) from None
    return out


def attempts(events: list[dict[str, Any]], key: str = "t_s") -> dict[int, tuple[float, float]]:
    """{line: (start, end)} of each line's last completed attempt; a retake or skip discards the open one."""
    done: dict[int, tuple[float, float]] = {}
    open_: dict[int, float] = {}
    for ev in events:
        i = int(ev.get("line", -1))
        kind = ev.get("event")
        if kind == "start":
            open_[i] = float(ev[key])
        elif kind == "end" and i in open_:
            done[i] = (open_.pop(i), float(ev[key]))
        elif kind in ("retake", "skip"):
            open_.pop(i, None)
            if kind == "skip":
                done.pop(i, None)
    return done


def utterance_rows(events: list[dict[str, Any]], take: str, fps: float, offset_s: float = 0.0,
                   key: str = "t_s") -> list[dict[str, Any]]:
    """Utterance rows (capture/utterances.py columns) of every completed line, times + `offset_s` on the take."""
    lines = {int(e["line"]): e for e in events if e.get("event") == "start"}
    rows = []
    for i, (a, b) in sorted(attempts(events, key).items()):
        ev = lines[i]
        a, b = a + offset_s, b + offset_s
        fa, fb = int(round(a * fps)), int(round(b * fps))
        rows.append({"take": take, "subject": ev["speaker"], "voice": ev["speaker"], "role": "speaker",
                     "start_s": a, "end_s": b, "start_frame": fa, "end_frame": max(fb, fa + 1),
                     "transcript": ev["text"], "scene": ev.get("vignette", ""), "style": ev.get("style", ""),
                     "excluded": False, "excluded_spans": [], "neutral": False, "_source": f"prompt line {i + 1}"})
    return rows
