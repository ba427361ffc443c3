"""Journalled edits of the utterance table (/utterances): in/out points, include/exclude, role, transcript.

One edit kind, "set_utterance", with args {"id", "subject", "changes": {column: value}}: the row is the one
with that utterance id and subject (a speaker row and the listener rows made from it share the id, never the
subject). The same function updates a list of rows in memory (the GUI) and the table in store.h5 (replay),
so what the panel shows is exactly what a replay writes.
"""

from __future__ import annotations

import logging
from fractions import Fraction
from typing import Any

import h5py

from capture.rates import THESIS_FPS
from geometry.errors import InputError

log = logging.getLogger("headpose.utterances")

ROLES = ("speaker", "listener", "neutral", "chatter")
EDITABLE: dict[str, type] = {"start_frame": int, "end_frame": int, "excluded": bool, "role": str,
                             "transcript": str, "excluded_spans": list, "voice": str}
FPS = THESIS_FPS


def clean_changes(changes: dict[str, Any]) -> dict[str, Any]:
    """The changes with JSON-safe, typed values; InputError for an unknown column or role."""
    out: dict[str, Any] = {}
    for name, value in changes.items():
        if name not in EDITABLE:
            raise InputError(f"utterance column {name!r} cannot be edited", hint=f"editable: {sorted(EDITABLE)}")
        kind = EDITABLE[name]
        if kind is list:
            out[name] = [[int(a), int(b)] for a, b in value]
        else:
            out[name] = kind(value)
    if "role" in out and out["role"] not in ROLES:
        raise InputError(f"unknown role {out['role']!r}", hint=f"use one of {', '.join(ROLES)}")
    return out


def find_row(rows: list[dict[str, Any]], uid: str, subject: str) -> int:
    """Index of the row with utterance id `uid` and subject `subject`, or -1."""
    for i, r in enumerate(rows):
        if r["id"] == uid and r["subject"] == subject:
            return i
    return -1


def apply_to_rows(rows: list[dict[str, Any]], args: dict[str, Any], fps: Fraction = FPS) -> list[dict[str, Any]]:
    """Rows with one set_utterance edit applied (a new list; the edited row is a new dict)."""
    i = find_row(rows, args["id"], args["subject"])
    if i < 0:
        raise KeyError(f"no utterance {args['id']} of subject {args['subject']}")
    changes = clean_changes(args["changes"])
    row = {**rows[i], **changes}
    if row["end_frame"] <= row["start_frame"]:
        raise InputError(f"utterance {args['id']}: out point {row['end_frame']} is not after the in point "
                         f"{row['start_frame']}", hint="drag the out point to the right of the in point")
    if "start_frame" in changes:
        row["start_s"] = float(row["start_frame"] / fps)
    if "end_frame" in changes:
        row["end_s"] = float(row["end_frame"] / fps)
    if "role" in changes:
        row["neutral"] = row["role"] == "neutral"
    out = list(rows)
    out[i] = row
    return out


def apply_set_utterance(f: h5py.File, args: dict[str, Any]) -> None:
    """Replay one utterance edit into the store's table (an edit of a row no longer there is skipped)."""
    from capture.utterances import GROUP, read_group, write_table  # the table module; imported on use

    if GROUP not in f:
        log.warning("journal: utterance edit of %s skipped, the store has no utterance table", args.get("id"))
        return
    rows = read_group(f[GROUP])
    try:
        rows = apply_to_rows(rows, args)
    except KeyError as e:
        log.warning("journal: %s; edit skipped", e)
        return
    write_table(f, rows)


APPLIERS = {"set_utterance": apply_set_utterance}  # the journal's edit kind of this module
