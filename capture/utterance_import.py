"""Importing utterance in/out points from a Praat TextGrid or a CSV into the /utterances table.

TextGrid: one interval tier per subject, named by the subject ("A", "B", or "A utterances", "B-utts"); each
labelled interval is an utterance of that subject with its transcript. A label beginning "<neutral>" marks
a neutral statement (the reconstruction's reference), "<excluded>" or "<x>" an excluded span (chatter,
cross talk, involuntary sounds). CSV columns: take, subject, start_s, end_s (or start_frame, end_frame),
transcript, and optionally scene, role, excluded. Times are on the take's clock (add --offset-s when the
annotation was made against a file that starts elsewhere). Listener rows are derived, never imported.
"""

from __future__ import annotations

import csv
import math
import os
import re
from pathlib import Path
from typing import Any

from capture.lock import project_lock
from capture.project import Project
from capture.textgrid import read_textgrid
from capture.utterances import read_table, write_table
from geometry.errors import InputError

EXCLUDED_MARKS = ("<excluded>", "<x>", "[x]")
NEUTRAL_MARK = "<neutral>"


MAX_TIME_S = 7 * 24 * 3600.0  # a week: no take is longer; bigger numbers are typos (or 1e308)

def _row(project: Project, take: str, subject: str, start_s: float, end_s: float, label: str,
         scene: str, path: Path) -> dict[str, Any]:
    """One table row from an interval (frames from seconds on the rig's exact clock)."""
    fps = float(project.config.rig.frame_rate)
    text = label.strip()
    low = text.lower()
    excluded = any(low.startswith(m) for m in EXCLUDED_MARKS)
    neutral = low.startswith(NEUTRAL_MARK)
    for m in (*EXCLUDED_MARKS, NEUTRAL_MARK):
        if low.startswith(m):
            text = text[len(m):].strip()
    role = "neutral" if neutral else "chatter" if excluded else "speaker"
    return {"take": take, "subject": subject, "voice": subject, "role": role, "start_s": float(start_s),
            "end_s": float(end_s), "start_frame": int(round(start_s * fps)), "end_frame": int(round(end_s * fps)),
            "transcript": text, "scene": scene, "excluded": excluded, "excluded_spans": [], "neutral": neutral,
            "_source": str(path)}


def _subject_of_tier(name: str, subjects: list[str]) -> str | None:
    """The subject a tier belongs to, from its name ("A", "A utterances", "B-utts"), else None."""
    tokens = [t for t in re.split(r"[^A-Za-z0-9]+", name) if t]
    hits = [s for s in subjects if s in tokens or name == s]
    return hits[0] if len(hits) == 1 else None


def from_textgrid(project: Project, path: str | os.PathLike, take: str, offset_s: float = 0.0) -> list[dict]:
    """Rows from a TextGrid with one utterance tier per subject (empty intervals are pauses)."""
    path = Path(path)
    project.take(take)
    tg = read_textgrid(path)
    subjects = [s.name for s in project.config.rig.subjects]
    rows = []
    used = []
    for name, intervals in tg.tiers.items():
        subj = _subject_of_tier(name, subjects)
        if subj is None:
            continue
        used.append(name)
        for a, b, label in intervals:
            if label.strip():
                rows.append(_row(project, take, subj, a + offset_s, b + offset_s, label,
                                 project.take(take).scene, path))
    if not used:
        raise InputError(f"no utterance tier names a subject (tiers: {sorted(tg.tiers)})", path=path,
                         hint=f"name one interval tier per subject: {', '.join(subjects)}")
    return rows


def from_csv(project: Project, path: str | os.PathLike, offset_s: float = 0.0) -> list[dict]:
    """Rows from a CSV (see the module doc for the columns)."""
    path = Path(path)
    fps = float(project.config.rig.frame_rate)
    try:
        with open(path, newline="", encoding="utf-8-sig") as fh:
            records = list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise InputError(f"cannot read the CSV ({e})", path=path) from None
    rows = []
    for n, rec in enumerate(records, start=2):
        try:
            take, subject = rec["take"].strip(), rec["subject"].strip()
            if rec.get("start_s"):
                a, b = float(rec["start_s"]) + offset_s, float(rec["end_s"]) + offset_s
            else:
                a, b = int(rec["start_frame"]) / fps + offset_s, int(rec["end_frame"]) / fps + offset_s
        except (KeyError, ValueError, TypeError, AttributeError) as e:
            raise InputError(f"line {n}: needs take, subject and start_s/end_s (or start_frame/end_frame) ({e})",
                             path=path) from None
        if not all(math.isfinite(v) and abs(v) <= MAX_TIME_S for v in (a, b)):
            raise InputError(f"line {n}: times {a:g} and {b:g} s are not finite times within {MAX_TIME_S:g} s",
                             path=path, hint="give start_s and end_s in seconds from the take's start")
        project.take(take)
        label = rec.get("transcript", "") or ""
        role = (rec.get("role") or "").strip().lower()
        if role == "neutral":
            label = f"{NEUTRAL_MARK} {label}"
        if (rec.get("excluded") or "").strip().lower() in ("1", "true", "yes", "y", "x") or role == "chatter":
            label = f"{EXCLUDED_MARKS[0]} {label}"
        rows.append(_row(project, take, subject, a, b, label, rec.get("scene", "") or project.take(take).scene, path))
    return rows


def validate(project: Project, rows: list[dict]) -> None:
    """Refuse rows with unknown subjects, empty or out-of-take spans, or overlapping utterances of one subject."""
    subjects = {s.name for s in project.config.rig.subjects}
    for r in rows:
        where = r.get("_source")
        if r["subject"] not in subjects:
            raise InputError(f"utterance of unknown subject {r['subject']!r}", path=where,
                             hint=f"subjects are {sorted(subjects)}")
        if r["end_frame"] <= r["start_frame"]:
            raise InputError(f"utterance {r['start_s']:.3f}-{r['end_s']:.3f} s of {r['subject']} is empty or reversed",
                             path=where)
        frames = project.take(r["take"]).frames
        if r["start_frame"] < 0 or (frames and r["end_frame"] > frames):
            raise InputError(f"utterance {r['start_s']:.3f}-{r['end_s']:.3f} s lies outside take {r['take']} "
                             f"(0-{frames / float(project.config.rig.frame_rate):.3f} s)", path=where,
                             hint="check the time offset (--offset-s) of the annotation")
    spoken = sorted((r for r in rows if not r["excluded"]), key=lambda r: (r["take"], r["subject"], r["start_s"]))
    for a, b in zip(spoken, spoken[1:]):
        if (a["take"], a["subject"]) == (b["take"], b["subject"]) and b["start_s"] < a["end_s"]:
            raise InputError(f"utterances of {a['subject']} overlap: {a['start_s']:.3f}-{a['end_s']:.3f} s and "
                             f"{b['start_s']:.3f}-{b['end_s']:.3f} s", path=a.get("_source"),
                             hint="fix the in/out points so one subject's utterances do not overlap")


def import_rows(project: Project, rows: list[dict], *, replace: bool = False) -> list[dict]:
    """Validate, number (take-u01, ...) and store rows in one transaction, holding the project lock.

    Only the (take, subject) pairs the rows carry are touched: another subject's rows (speaker, neutral
    and chatter alike) stay. Existing rows of a carried pair are replaced only with `replace`."""
    validate(project, rows)
    scope = {(r["take"], r["subject"]) for r in rows}
    with project_lock(project.root):
        table = read_table(project.store)
        hit = [r for r in table if (r["take"], r["subject"]) in scope]
        if hit and not replace:
            pairs = ", ".join(sorted({f"{r['take']}/{r['subject']}" for r in hit}))
            raise InputError(f"{len(hit)} utterance rows already exist for {pairs}", path=rows[0].get("_source"),
                             hint="pass --replace to replace those subjects' rows; nothing was changed")
        kept = [r for r in table if (r["take"], r["subject"]) not in scope]
        new = _numbered(rows, kept)
        with project.store.transaction() as f:
            write_table(f, kept + new)
    return new


def _numbered(rows: list[dict], kept: list[dict]) -> list[dict]:
    """New rows with ids take-uNN in time order, skipping the ids that kept rows of the take still use."""
    used = {r["id"] for r in kept}
    new = []
    for take in sorted({r["take"] for r in rows}):
        mine = sorted((r for r in rows if r["take"] == take), key=lambda r: (r["start_s"], r["subject"]))
        k = 0
        for r in mine:
            k += 1
            while f"{take}-u{k:02d}" in used:
                k += 1
            new.append({**{key: v for key, v in r.items() if not key.startswith("_")}, "id": f"{take}-u{k:02d}"})
    return new
