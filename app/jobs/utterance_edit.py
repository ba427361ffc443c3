"""Curating the utterance table without Qt: the rows a corpus would use, filters, planned splits, and
journalled edits of in/out points, include/exclude and role (capture/utterance_edits.py applies them).

Rows shown are the stored table plus, when the table has no listener rows, the listener rows the corpus job
derives from the speaker rows (flag "derived": they follow their speaker row and are not edited alone).
Every edit is in the journal (fsynced) before the in-memory rows change; `flush` applies the journal to
store.h5, which the corpus export reads.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from typing import Any

from capture.project import Project
from capture.utterance_edits import apply_to_rows, clean_changes, find_row
from geometry.errors import InputError

CORPUS_ROLES = ("speaker", "listener")


def uid_of(row: dict[str, Any]) -> str:
    """The corpus uid of a row (`<id>-<subject>-<role>`, as app/jobs/corpus.py names items)."""
    return f"{row['id']}-{row['subject']}-{row['role']}"


def included(row: dict[str, Any]) -> bool:
    """Whether the corpus export takes this row (the rule of app/jobs/corpus.utterance_rows)."""
    return row["role"] in CORPUS_ROLES and not row.get("excluded") and not row.get("neutral")


@dataclass
class Filter:
    """Table filters; None / "" means any."""

    subject: str | None = None
    role: str | None = None
    split: str | None = None
    included: bool | None = None
    text: str = ""

    def accepts(self, row: dict[str, Any]) -> bool:
        """Whether `row` (a view row with "split" and "included") passes every filter."""
        if self.subject and row["subject"] != self.subject:
            return False
        if self.role and row["role"] != self.role:
            return False
        if self.split and row.get("split") != self.split:
            return False
        if self.included is not None and row["included"] != self.included:
            return False
        t = self.text.strip().lower()
        return not t or t in row["transcript"].lower() or t in row["id"].lower() or t in row.get("scene", "").lower()


class UtteranceEditor:
    """The utterance table of one project in memory, edited through the project's journal."""

    def __init__(self, project: Project, rows: list[dict[str, Any]] | None = None) -> None:
        from capture.utterances import read_table

        self.project = project
        self.rows = list(rows) if rows is not None else read_table(project.store)
        self.fps = Fraction(project.config.rig.frame_rate)
        self.subjects = [s.name for s in project.config.rig.subjects]
        self.dirty = False

    # -- views ----------------------------------------------------------------------------------
    def view_rows(self, splits: dict[str, str] | None = None) -> list[dict[str, Any]]:
        """Stored rows plus derived listener rows, each with uid, included, derived and split ("" if none)."""
        from capture.utterances import listener_rows

        out = [{**r, "derived": False} for r in self.rows]
        if not any(r["role"] == "listener" and not r.get("excluded") for r in self.rows):
            speakers = [r for r in self.rows if r["role"] == "speaker" and not r.get("excluded")
                        and not r.get("neutral")]
            out += [{**r, "derived": True} for r in listener_rows(speakers, self.subjects)]
        for r in out:
            r["uid"] = uid_of(r)
            r["included"] = included(r)
            r["split"] = (splits or {}).get(r["id"], "") if r["included"] else ""
        return out

    def groups(self) -> list[str]:
        """Utterance ids that the corpus would hold (a speaker row and its listener rows are one group)."""
        return sorted({r["id"] for r in self.view_rows() if r["included"]})

    def plan_splits(self, seed: int = 0, test_fraction: float = 0.1, val_fraction: float = 0.1) -> dict[str, str]:
        """Utterance id -> split, drawn exactly as the export will draw it for this seed."""
        from learning.corpus import assign_splits

        return assign_splits(self.groups(), int(seed), test_fraction, val_fraction)

    def row(self, uid: str, subject: str) -> dict[str, Any]:
        """The stored row with utterance id `uid` and subject `subject`."""
        i = find_row(self.rows, uid, subject)
        if i < 0:
            raise InputError(f"no utterance {uid} of subject {subject} in the table", path=self.project.store.path)
        return self.rows[i]

    # -- edits ----------------------------------------------------------------------------------
    def validate(self, uid: str, subject: str, **changes: Any) -> list[dict[str, Any]]:
        """The rows after the edit, or InputError saying why it is refused (nothing is written)."""
        row = self.row(uid, subject)
        changes = clean_changes(changes)
        self._check_frames(row, changes)
        return apply_to_rows(self.rows, {"id": uid, "subject": subject, "changes": changes}, self.fps)

    def set(self, uid: str, subject: str, **changes: Any) -> int:
        """Change columns of one row: journalled first, then applied in memory; returns the journal seq."""
        new_rows = self.validate(uid, subject, **changes)
        seq = self.project.journal.append("set_utterance", id=uid, subject=subject, changes=clean_changes(changes))
        self.rows = new_rows
        self.dirty = True
        return seq

    def set_in_out(self, uid: str, subject: str, start_frame: int, end_frame: int) -> int:
        """Move the in and out points (take frames, out exclusive)."""
        return self.set(uid, subject, start_frame=int(start_frame), end_frame=int(end_frame))

    def set_excluded(self, uid: str, subject: str, excluded: bool) -> int:
        """Exclude the row from the corpus (or include it again)."""
        return self.set(uid, subject, excluded=bool(excluded))

    def set_role(self, uid: str, subject: str, role: str) -> int:
        """Change the role (speaker, listener, neutral, chatter)."""
        return self.set(uid, subject, role=role)

    def _check_frames(self, row: dict[str, Any], changes: dict[str, Any]) -> None:
        """In/out points inside the take, out after in."""
        a = changes.get("start_frame", row["start_frame"])
        b = changes.get("end_frame", row["end_frame"])
        take = self.project.config.takes.get(row["take"])
        n = int(take.frames) if take is not None and take.frames else None
        if a < 0 or (n is not None and b > n):
            raise InputError(f"utterance {row['id']}: in/out points {a}-{b} fall outside take {row['take']} "
                             f"(0-{n} frames)", hint="keep the points inside the take")
        if b - a < 2:
            raise InputError(f"utterance {row['id']}: in/out points {a}-{b} leave fewer than 2 frames",
                             hint="move the out point to the right of the in point")

    def flush(self) -> int:
        """Apply the journal to store.h5 (before an export reads the table); returns records applied."""
        n = self.project.checkpoint()
        self.dirty = False
        return n


def counts(rows: list[dict[str, Any]], fps: float = 60000 / 1001) -> dict[tuple[str, str, str], dict[str, float]]:
    """(split, subject, role) -> {utterances, frames, seconds} over the included view rows."""
    out: dict[tuple[str, str, str], dict[str, float]] = {}
    for r in rows:
        if not r["included"]:
            continue
        c = out.setdefault((r.get("split") or "-", r["subject"], r["role"]), {"utterances": 0, "frames": 0})
        c["utterances"] += 1
        c["frames"] += r["end_frame"] - r["start_frame"]
    for c in out.values():
        c["seconds"] = c["frames"] / fps
    return dict(sorted(out.items()))
