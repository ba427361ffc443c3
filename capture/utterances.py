"""The utterance table (/utterances in store.h5): one row per isolated utterance or segment of a take.

Columns (COLUMNS): id (e.g. "T01-u03"), take, subject (whose motion the row describes), role ("speaker",
"listener", "neutral" or "chatter"), voice (the subject whose speech it is), start_frame / end_frame (take
frames, end exclusive), start_s / end_s (take seconds), transcript, scene (e.g. "A-01-0184"), excluded
(never used for training), excluded_spans (JSON list of [start_frame, end_frame) inside the row), neutral,
style (the speaking style a scripted session asked for, '' otherwise).
Stored as one dataset per column under the group, strings UTF-8.
"""

from __future__ import annotations

import json
from typing import Any

import h5py
import numpy as np

COLUMNS: dict[str, type] = {
    "id": str, "take": str, "subject": str, "role": str, "voice": str, "start_frame": int, "end_frame": int,
    "start_s": float, "end_s": float, "transcript": str, "scene": str, "excluded": bool,
    "excluded_spans": list, "neutral": bool, "style": str,
}
GROUP = "utterances"


def _column(rows: list[dict[str, Any]], name: str, kind: type) -> np.ndarray:
    """One column as an HDF5-ready array."""
    vals = [r.get(name, _default(kind)) for r in rows]
    if kind is str:
        return np.array([str(v) for v in vals], dtype=h5py.string_dtype())
    if kind is list:
        return np.array([json.dumps(v) for v in vals], dtype=h5py.string_dtype())
    if kind is bool:
        return np.array(vals, dtype=bool)
    if kind is int:
        return np.array(vals, dtype=np.int64)
    return np.array(vals, dtype=np.float64)


def _default(kind: type) -> Any:
    """The value a missing column takes."""
    return {str: "", list: [], bool: False, int: 0, float: 0.0}[kind]


def write_table(f: h5py.File | h5py.Group, rows: list[dict[str, Any]], key: str = GROUP) -> None:
    """Replace the table at `key` with `rows` (dicts keyed by COLUMNS)."""
    if key in f:
        del f[key]
    g = f.create_group(key)
    g.attrs["n_rows"] = len(rows)
    g.attrs["columns"] = json.dumps(list(COLUMNS))
    g.attrs["units"] = json.dumps({"start_frame": "frame", "end_frame": "frame (exclusive)",
                                   "start_s": "s", "end_s": "s"})
    for name, kind in COLUMNS.items():
        g.create_dataset(name, data=_column(rows, name, kind))


def read_group(g: h5py.Group) -> list[dict[str, Any]]:
    """Rows of a table group (as written by write_table)."""
    n = int(g.attrs.get("n_rows", 0))
    cols: dict[str, list] = {}
    for name, kind in COLUMNS.items():
        if name not in g:
            cols[name] = [_default(kind)] * n
            continue
        raw = g[name][()]
        if kind is str:
            cols[name] = [v.decode() if isinstance(v, bytes) else str(v) for v in raw]
        elif kind is list:
            cols[name] = [json.loads(v.decode() if isinstance(v, bytes) else v) for v in raw]
        else:
            cols[name] = [kind(v) for v in raw]
    return [{name: cols[name][i] for name in COLUMNS} for i in range(n)]


def read_table(store: Any, key: str = GROUP) -> list[dict[str, Any]]:
    """The table from a Store (or an open h5py File/Group); empty when absent."""
    if isinstance(store, h5py.Group):
        return read_group(store[key]) if key in store else []
    with store.read() as f:
        return read_group(f[key]) if key in f else []


def listener_rows(rows: list[dict[str, Any]], subjects: list[str]) -> list[dict[str, Any]]:
    """Listener rows derived from the speakers' rows: same timing, the other subjects (thesis §7.2)."""
    out = []
    for r in rows:
        if r.get("role") != "speaker" or r.get("excluded") or r.get("neutral"):
            continue
        for s in subjects:
            if s != r["subject"]:
                out.append({**r, "subject": s, "role": "listener", "voice": r.get("voice") or r["subject"]})
    return out


def role_mask(rows: list[dict[str, Any]], take: str, subject: str, role: str, n_frames: int) -> np.ndarray:
    """Frames (bool, n_frames) of `take` covered by non-excluded rows of `subject` in `role`."""
    m = np.zeros(n_frames, bool)
    for r in rows:
        if r["take"] == take and r["subject"] == subject and r["role"] == role and not r.get("excluded"):
            m[max(0, r["start_frame"]):max(0, min(n_frames, r["end_frame"]))] = True
            for a, b in r.get("excluded_spans", []):
                m[max(0, a):max(0, min(n_frames, b))] = False
    return m


def role_frames(rows: list[dict[str, Any]], take: str, subject: str, role: str, n: int) -> np.ndarray:
    """Frames of `take` where `subject` is in `role` ("speaker" or "listener"); listener rows derived from the
    speakers' when the table has none."""
    subjects = sorted({r["subject"] for r in rows} | {subject})
    all_rows = rows + (listener_rows(rows, subjects) if not any(r["role"] == "listener" for r in rows) else [])
    return role_mask(all_rows, take, subject, role, n)
