"""A project's summary: rig, takes, utterances, per-stage status, pose statistics."""

from __future__ import annotations

from typing import Any

import numpy as np

from app.jobs.stage import plain
from capture.project import Project
from geometry.pose import axis_statistics

POSE_AXES = ("nod", "yaw", "roll", "tx", "ty", "tz")
_SUMMARY_AXES = ("nod_deg", "yaw_deg", "roll_deg", "tx_mm", "ty_mm", "tz_mm")  # app/jobs/summaries.py


def stage_status(project: Project) -> dict[str, str]:
    """Per stage 'not run' / 'running' / 'done' / 'stale' / 'failed' (app/jobs/stage.py statuses, derived from
    each stage's load()), and utterances."""
    from app.jobs.stage import statuses

    with project.store.read() as f:
        utter = "utterances" in f
    out = {name: s.state for name, s in statuses(project).items()}
    return {**out, "utterances": "done" if utter else "not run"}


def stage_results(project: Project) -> dict[str, Any]:
    """What each stage last produced, read through its contract load() (None where it never ran)."""
    from app.jobs.stage import STAGES

    out = {}
    for s in STAGES:
        res = s.module.load(project)
        out[s.name] = None if res is None else res.to_json()
    return out


def utterance_rows(project: Project) -> list[dict[str, Any]]:
    """The /utterances table as a list of dicts (empty when none)."""
    from capture import utterances  # written by the demo-rig / corpus work

    return utterances.read_table(project.store) if hasattr(utterances, "read_table") else []


def axis_stats(values: np.ndarray) -> dict[str, dict[str, float]]:
    """min/max/mean/std per pose axis of frames x 6 values (frames with any NaN left out)."""
    v = values[np.all(np.isfinite(values), axis=1)][:, : len(POSE_AXES)]
    return axis_statistics(v, POSE_AXES[: v.shape[1]]) if len(v) else {}


def pose_stats_scan(project: Project, truth: Any = None, rows: list[dict[str, Any]] | None = None
                    ) -> dict[str, dict[str, dict[str, dict[str, float]]]]:
    """pose_stats by reading every take's pose from the store (the fallback, and the reference the summaries
    are tested against)."""
    from capture.utterances import read_table, role_frames

    rows = (read_table(project.store) if rows is None else rows) or (truth.utterances if truth is not None else [])
    if not rows:
        return {}
    out: dict[str, dict] = {}
    roles = ("speaker", "listener")
    for s in [s.name for s in project.config.rig.subjects]:
        chunks: dict[str, list[np.ndarray]] = {role: [] for role in roles}
        for t in project.config.takes:  # each take's pose read once, for both roles
            pose = project.store.array(f"takes/{t}/{s}/pose")
            if pose is None and truth is not None and t in truth.pose:
                pose = truth.pose[t][s]
            if pose is not None:
                for role in roles:
                    chunks[role].append(pose[role_frames(rows, t, s, role, len(pose))])
        for role in roles:
            stats = axis_stats(np.concatenate(chunks[role])) if chunks[role] else {}
            if stats:
                out.setdefault(s, {})[role] = stats
    return out


def present(project: Project, children: list[str]) -> list[str]:
    """'<take>/<child>' for every take of project.toml and child whose shard is on disk (a directory listing,
    no file opened)."""
    out = []
    for t in project.config.takes:
        have = set(project.store.child_names(t))
        out += [f"{t}/{c}" for c in children if c in have]
    return out


def pose_items(project: Project, rows: list[dict[str, Any]] | None = None):
    """The reconstruct summary's items of every stored pose (app/jobs/summaries.py), with the role split of
    `rows` (default the store's utterance table)."""
    from app.jobs.summaries import read_items, role_rows

    roles = role_rows(project, rows)
    keys = present(project, [s.name for s in project.config.rig.subjects])
    return read_items(project, "reconstruct", keys, roles), roles


def pose_stats(project: Project, truth: Any = None, rows: list[dict[str, Any]] | None = None, got: Any = None
               ) -> dict[str, dict[str, dict[str, dict[str, float]]]]:
    """{subject: {role: {axis: {min, max, mean, std}}}} of head pose over speaking and listening frames.

    Uses the reconstructed pose in the store, through the reconstruct stage's summary (per take and subject
    moments; a take whose pose or role rows changed since is read again); where a take has none, a demo's
    ground truth (`truth`, given by the caller) stands in. Roles come from the store's utterance table
    (`rows` when given; listener rows derived from the speakers'), else the truth's. `got`: pose_items(project,
    the same rows), when the caller has read them already.
    """
    from app.jobs.summaries import merge_moments, moments, statistics

    if rows is None:
        from capture.utterances import read_table

        rows = read_table(project.store)
    rows = rows or (truth.utterances if truth is not None else [])
    if not rows:
        return {}
    got, roles = got if got is not None else pose_items(project, rows)
    out: dict[str, dict] = {}
    for s in [s.name for s in project.config.rig.subjects]:
        parts: dict[str, list[dict[str, Any]]] = {role: [] for role in ("speaker", "listener")}
        for t in project.config.takes:
            item = got.values.get(f"{t}/{s}")
            if item is None and truth is not None and t in truth.pose:
                pose = np.asarray(truth.pose[t][s])
                item = {"roles": {r: moments(pose[roles.mask(t, s, r, len(pose))]) for r in parts}}
            if item is not None:
                for role in parts:
                    parts[role].append(item["roles"][role])
        for role, ps in parts.items():
            merged = merge_moments(ps)
            if merged["frames"]:
                stats = statistics(merged)
                out.setdefault(s, {})[role] = {POSE_AXES[i]: stats[n] for i, n in enumerate(_SUMMARY_AXES)
                                               if n in stats}
    return out


def tracking(project: Project) -> tuple[dict[str, Any], Any]:
    """Per stream frames and frames per status (from the track stage's summary; streams edited or re-tracked
    since are read again), and their totals."""
    from app.jobs.summaries import read_items

    items = read_items(project, "track", present(project, project.config.rig.camera_names()))
    totals: dict[str, int] = {}
    for v in items.values.values():
        for k, n in v["status_frames"].items():
            totals[k] = totals.get(k, 0) + n
    return {"streams": items.values, "frames": sum(v["frames"] for v in items.values.values()),
            "status_frames": totals}, items


def pending(project: Project) -> dict[str, Any] | None:
    """Journalled edits not yet applied to the store (a read-only open applies none): how many, and the
    streams and takes they touch; None when there are none."""
    if not project.pending_edits():
        return None
    done = int(project.store.attrs("/").get("journal_seq", 0))
    n, streams, ops = 0, set(), set()
    for rec in project.journal.records(after=done):
        n += 1
        ops.add(rec.get("op", ""))
        a = rec.get("args", {})
        if isinstance(a, dict) and "take" in a and "camera" in a:
            streams.add(f"{a['take']}/{a['camera']}")
    return {"records": n, "ops": sorted(ops), "streams": sorted(streams)}


def outline(project: Project, utterances: list[dict[str, Any]] | None = None) -> dict[str, Any]:
    """The project at a glance, what the GUI's project browser shows: rig, takes, utterances, stage status
    (nothing read per stream beyond a file's stat)."""
    rig = project.config.rig
    if utterances is None:
        try:
            utterances = utterance_rows(project)
        except ImportError:
            utterances = []
    return {
        "project": str(project.root.resolve()),
        "name": project.name,
        "rig": {
            "fps": rig.fps, "drop_frame": rig.drop_frame, "audio_rate_hz": rig.audio_rate_hz,
            "subjects": [{"name": s.name, "cameras": s.cameras} for s in rig.subjects],
            "pairs": [f"{a}-{b}" for a, b in rig.pairs],
            "board": vars(project.config.board),
        },
        "takes": {n: {"frames": t.frames, "scene": t.scene, "cameras": sorted(t.cameras),
                      "audio": sorted(t.audio)} for n, t in project.config.takes.items()},
        "utterances": utterances,
        "stages": stage_status(project),
    }


def summarize(project: Project, truth: Any = None) -> dict[str, Any]:
    """Everything `headpose info` prints (`truth`: a demo's ground truth, for pose not yet reconstructed).

    Per-stream and per-take numbers come from the summaries the stages wrote (app/jobs/summaries.py);
    `summaries` says for each stage whether they did, which items were read from the store again because
    they changed since, and where there was no summary to read (a stage run before summaries were kept: its
    numbers were scanned from the store). `pending_edits`: journalled edits the store has not applied yet
    (a read-only open applies none), whose streams' numbers are those before the edits."""
    from app.jobs.summaries import read_items

    try:
        utt = utterance_rows(project)
    except ImportError:
        utt = []
    out: dict[str, Any] = {**outline(project, utt), "results": stage_results(project)}
    notes: dict[str, Any] = {}
    track, items = tracking(project)
    notes["track"] = items.note()
    if track["streams"]:
        out["tracking"] = track
    from capture.ingest import check_media

    out["media_problems"] = check_media(project)
    calibration = read_items(project, "calibrate", ["rig"])
    notes["calibrate"] = calibration.note()
    if "rig" in calibration.values:
        out["calibration"] = calibration.values["rig"]
    rows = utt or (truth.utterances if truth is not None else [])
    got, roles = pose_items(project, rows)
    notes["reconstruct"] = got.note()
    stats = pose_stats(project, truth, rows, (got, roles))
    if stats:
        out["pose_stats"] = stats
    methods = {v["method"] for v in got.values.values()}  # how the pose was made: stereo / monocular
    if methods:
        out["pose_method"] = methods.pop() if len(methods) == 1 else "mixed"
    out["summaries"] = notes
    waiting = pending(project)
    if waiting is not None:
        out["pending_edits"] = waiting
    return plain(out)
