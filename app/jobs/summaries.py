"""Stage summaries: the few numbers `headpose info` and the GUI show, kept in each stage's record.

`save_record` (app/jobs/stage.py) ends every stage's run; for the stages below it also stores, under the
record's `_summary` key, one *item* per stream or per take and subject, each the numbers read from the store
right after the run plus the `stamp` of what they were read from (the shard file's mark, file_stamp; for
pose also the utterance rows that split it into roles):

    track        "<take>/<camera>": frames, status_frames {tracked, uncertain, ...: frames with that status}
    reconstruct  "<take>/<subject>": frames, method (stereo / monocular / ...), roles {speaker, listener:
                 {frames, axes {nod_deg ... tz_mm: {mean, m2 (sum of squared deviations, unit²), min, max}}}}
    calibrate    "rig": the calibration section of info (σ of each camera's intrinsics, pairs' baselines mm)

`read_items` gives the numbers of the items asked for: from the summary where the stamp still holds, read
from the store again (the same `scan` function that wrote the item) where it does not (a manual edit, a
re-run of part of a stage, a changed utterance table) or where there is no summary (a stage that ran before
summaries were kept: the project is described by scanning, and `Items.source` says so). Nothing here writes
except `write_summary`, called by save_record; `info` stays read-only.
"""

from __future__ import annotations

import hashlib
import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from app.jobs.stage import META, _raw, file_stamp, same_stamp

SUMMARY = "_summary"   # the record's key holding its summary
FORMAT = 1             # the summary layout; another value is read as no summary
ROLES = ("speaker", "listener")
POSE_AXES = ("nod_deg", "yaw_deg", "roll_deg", "tx_mm", "ty_mm", "tz_mm")


@dataclass(frozen=True)
class Summarizer:
    """How one stage's items are named (from its Result), marked and read from the store."""

    keys: Callable[[Any, Any], list[str]]                  # (project, result) -> item keys
    scan: Callable[[Any, str, Any], dict[str, Any] | None]  # (project, key, context) -> numbers (None: absent)
    stamp: Callable[[Any, str, Any], str | None]            # (project, key, context) -> mark of the sources
    context: Callable[[Any, Any], Any] = lambda project, rows: None  # shared by one pass over many items


@dataclass
class Items:
    """The numbers of the items asked for and where they came from."""

    values: dict[str, dict[str, Any]] = field(default_factory=dict)  # key -> numbers (absent items left out)
    summarised: int = 0            # items read from the stage's summary
    rescanned: list[str] = field(default_factory=list)  # keys read from the store again (their stamp changed)
    no_summary: str = ""           # why the stage has no summary to read ("" when it has one)

    @property
    def source(self) -> str:
        """'summary', 'summary and store' (some items re-read) or 'store' (no summary: scanned)."""
        if self.no_summary:
            return "store"
        return "summary and store" if self.rescanned else "summary"

    def note(self) -> dict[str, Any]:
        """What info says about it."""
        out: dict[str, Any] = {"source": self.source, "items": len(self.values), "from_summary": self.summarised}
        if self.rescanned:
            out["rescanned"] = self.rescanned
        if self.no_summary:
            out["fell_back"] = self.no_summary
        return out


# -- track: status counts per stream --------------------------------------------------------------------
def _shard_stamp(project: Any, key: str) -> str | None:
    """The mark of the shard of takes/<take>/<child> (key '<take>/<child>')."""
    return file_stamp(project.store.shard_path(f"takes/{key}"))


def scan_stream(project: Any, key: str, context: Any = None) -> dict[str, Any] | None:
    """One stream's frames and frames per status code, read from its status array (None when untracked)."""
    from capture.store import STATUS

    with project.store.read() as f:
        k = f"takes/{key}/status"
        if k not in f:
            return None
        status = np.asarray(f[k][()]).astype(np.int64).ravel()
    counts = np.bincount(status, minlength=max(STATUS.values()) + 1)
    return {"frames": int(status.size), "status_frames": {n: int(counts[c]) for n, c in STATUS.items()}}


def _track_keys(project: Any, result: Any) -> list[str]:
    return [f"{s['take']}/{s['camera']}" for s in getattr(result, "streams", [])]


# -- reconstruct: pose statistics per take, subject and role ------------------------------------------
class RoleRows:
    """The utterance rows that split a take's frames into speaking and listening, per (take, subject): the
    table's rows plus listener rows derived from the speakers' when it has none (as capture.utterances
    role_frames derives them), grouped once so each take and subject costs only its own rows."""

    def __init__(self, rows: list[dict[str, Any]], subjects: list[str]) -> None:
        from capture.utterances import listener_rows

        everyone = sorted({r["subject"] for r in rows} | set(subjects))
        derived = listener_rows(rows, everyone) if not any(r["role"] == "listener" for r in rows) else []
        self.by_key: dict[tuple[str, str], list[dict[str, Any]]] = {}
        for r in [*rows, *derived]:
            if r["role"] in ROLES:
                self.by_key.setdefault((r["take"], r["subject"]), []).append(r)

    def rows(self, take: str, subject: str) -> list[dict[str, Any]]:
        """The speaker and listener rows of one take and subject."""
        return self.by_key.get((take, subject), [])

    def mask(self, take: str, subject: str, role: str, n_frames: int) -> np.ndarray:
        """Frames (bool) of the take where the subject is in `role` (capture.utterances.role_mask)."""
        from capture.utterances import role_mask

        return role_mask(self.rows(take, subject), take, subject, role, n_frames)

    def digest(self, take: str, subject: str) -> str:
        """A hash of what the role split of one take and subject depends on."""
        rows = sorted((r["role"], int(r["start_frame"]), int(r["end_frame"]), bool(r.get("excluded")),
                       [list(map(int, s)) for s in r.get("excluded_spans", [])]) for r in self.rows(take, subject))
        return hashlib.sha1(json.dumps(rows).encode()).hexdigest()[:16]


def role_rows(project: Any, rows: list[dict[str, Any]] | None = None) -> RoleRows:
    """The role split of the project's utterance table (or of `rows`, e.g. a demo's truth)."""
    from capture.utterances import read_table

    table = read_table(project.store) if rows is None else rows
    return RoleRows(table, [s.name for s in project.config.rig.subjects])


def moments(values: np.ndarray) -> dict[str, Any]:
    """Frames and per-axis mean, m2 (sum of squared deviations), min and max of frames x 6 pose values
    (deg, deg, deg, mm, mm, mm); rows with any NaN left out, as info's statistics leave them."""
    v = np.asarray(values, float)
    v = v[np.all(np.isfinite(v), axis=1)][:, : len(POSE_AXES)] if v.size else v.reshape(0, len(POSE_AXES))
    axes = {}
    for i, name in enumerate(POSE_AXES[: v.shape[1]]):
        c = v[:, i]
        axes[name] = ({"mean": float(c.mean()), "m2": float(((c - c.mean()) ** 2).sum()), "min": float(c.min()),
                       "max": float(c.max())} if c.size else None)
    return {"frames": int(len(v)), "axes": axes}


def merge_moments(parts: list[dict[str, Any]]) -> dict[str, Any]:
    """The moments of the concatenated frames of several parts (Chan et al.'s pairwise update)."""
    n, axes = 0, {}
    for p in parts:
        m = int(p["frames"])
        if not m:
            continue
        for name, a in p["axes"].items():
            if a is None:
                continue
            b = axes.get(name)
            if b is None:
                axes[name] = dict(a)
                continue
            delta = a["mean"] - b["mean"]
            total = n + m
            b["m2"] += a["m2"] + delta * delta * n * m / total
            b["mean"] += delta * m / total
            b["min"], b["max"] = min(b["min"], a["min"]), max(b["max"], a["max"])
        n += m
    return {"frames": n, "axes": axes}


def statistics(m: dict[str, Any]) -> dict[str, dict[str, float]]:
    """{axis: {min, max, mean, std}} of merged moments (std over all frames, as geometry.pose computes it)."""
    return {name: {"min": a["min"], "max": a["max"], "mean": a["mean"],
                   "std": float(np.sqrt(max(a["m2"], 0.0) / m["frames"]))}
            for name, a in m["axes"].items() if a is not None}


def pose_item(pose: np.ndarray, roles: RoleRows, take: str, subject: str, method: str) -> dict[str, Any]:
    """One take and subject's item from its pose (frames x 6): frames, method, moments per role."""
    return {"frames": int(len(pose)), "method": method,
            "roles": {r: moments(pose[roles.mask(take, subject, r, len(pose))]) for r in ROLES}}


def scan_pose(project: Any, key: str, roles: RoleRows) -> dict[str, Any] | None:
    """One take and subject's item read from its stored pose (None when it has none)."""
    take, subject = key.split("/", 1)
    with project.store.read() as f:
        k = f"takes/{key}/pose"
        if k not in f:
            return None
        ds = f[k]
        pose, method = np.asarray(ds[()]), str(ds.attrs.get("method", "stereo"))
    return pose_item(pose, roles, take, subject, method)


def _pose_stamp(project: Any, key: str, roles: RoleRows) -> str | None:
    shard = _shard_stamp(project, key)
    return None if shard is None else f"{shard}|{roles.digest(*key.split('/', 1))}"


def _same_pose(project: Any, key: str, roles: RoleRows, recorded: str | None) -> bool:
    """Whether a pose item's stamp still holds: the same shard, the same role rows."""
    if not recorded or "|" not in recorded:
        return False
    shard, _, digest = recorded.rpartition("|")
    return digest == roles.digest(*key.split("/", 1)) and \
        same_stamp(project.store.shard_path(f"takes/{key}"), shard)


def _reconstruct_keys(project: Any, result: Any) -> list[str]:
    return [f"{t}/{s}" for t, subs in getattr(result, "takes", {}).items() for s in subs]


# -- calibrate: the calibration section ------------------------------------------------------------------
def scan_calibration(project: Any, key: str = "rig", context: Any = None) -> dict[str, Any] | None:
    """info's calibration section, read from the store (None when never calibrated)."""
    from app.jobs.calibrate import info_section

    return info_section(project)


def _calibration_stamp(project: Any, key: str, context: Any = None) -> str | None:
    """The live calibration's id (a new solve or re-solve saves a new one)."""
    from capture.calibration_store import current_id

    return current_id(project.store)


SUMMARIZERS: dict[str, Summarizer] = {
    "track": Summarizer(_track_keys, scan_stream, lambda p, k, c: _shard_stamp(p, k)),
    "reconstruct": Summarizer(_reconstruct_keys, scan_pose, _pose_stamp, lambda p, rows: role_rows(p, rows)),
    "calibrate": Summarizer(lambda p, r: ["rig"], scan_calibration, _calibration_stamp),
}


def _holds(project: Any, stage: str, key: str, context: Any, recorded: str | None) -> bool:
    """Whether an item's recorded stamp still holds."""
    if stage == "reconstruct":
        return _same_pose(project, key, context, recorded)
    if stage == "track":
        return same_stamp(project.store.shard_path(f"takes/{key}"), recorded)
    return recorded is not None and SUMMARIZERS[stage].stamp(project, key, context) == recorded


# -- writing (save_record) and reading (info, the GUI) ---------------------------------------------------
def write_summary(project: Any, stage: str, result: Any, previous: dict[str, Any] | None) -> dict[str, Any] | None:
    """The summary of a stage's run, read from the store it just wrote (None for a stage without one); items
    of an earlier run that this one did not redo are kept while their stamp holds (a re-track of one stream
    keeps the others')."""
    s = SUMMARIZERS.get(stage)
    if s is None:
        return None
    context = s.context(project, None)
    items: dict[str, dict[str, Any]] = {}
    for key in s.keys(project, result):
        mark = s.stamp(project, key, context)  # before the read: a write in between leaves it stale, not wrong
        numbers = s.scan(project, key, context)
        if numbers is not None:
            items[key] = {"stamp": mark, **numbers}
    if previous and previous.get("format") == FORMAT:
        for key, item in previous.get("items", {}).items():
            if key not in items and _holds(project, stage, key, context, item.get("stamp")):
                items[key] = item
    return {"format": FORMAT, "saved": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "items": dict(sorted(items.items()))}


def stored_summary(project: Any, stage: str) -> tuple[dict[str, Any] | None, str]:
    """A stage's summary items from its record, or None and why there is none."""
    raw = _raw(project, stage)
    if raw is None:
        return None, f"{stage} has no record (never run, or run before records were kept)"
    summary = raw.get(SUMMARY)
    if not isinstance(summary, dict) or summary.get("format") != FORMAT or META not in raw:
        return None, f"the {stage} record predates stage summaries"
    return summary.get("items", {}), ""


def read_items(project: Any, stage: str, keys: list[str], context: Any = None) -> Items:
    """The numbers of `keys` for stage `stage`: from its summary where each item's stamp holds, else scanned
    from the store (and listed in `rescanned`, or the whole stage marked `no_summary`)."""
    s = SUMMARIZERS[stage]
    stored, why = stored_summary(project, stage)
    out = Items(no_summary=why)
    for key in keys:
        item = (stored or {}).get(key)
        if item is not None and _holds(project, stage, key, context, item.get("stamp")):
            out.values[key] = {k: v for k, v in item.items() if k != "stamp"}
            out.summarised += 1
            continue
        numbers = s.scan(project, key, context)
        if numbers is not None:
            out.values[key] = numbers
            if stored is not None:
                out.rescanned.append(key)
    return out
