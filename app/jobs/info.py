"""A project's summary: rig, takes, utterances, per-stage status, pose statistics."""

from __future__ import annotations

from typing import Any

import numpy as np

from app.jobs.stage import plain
from capture.project import Project
from geometry.pose import axis_statistics

POSE_AXES = ("nod", "yaw", "roll", "tx", "ty", "tz")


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


def pose_stats(project: Project, truth: Any = None) -> dict[str, dict[str, dict[str, dict[str, float]]]]:
    """{subject: {role: {axis: {min, max, mean, std}}}} of head pose over speaking and listening frames.

    Uses the reconstructed pose in the store; where a take has none, a demo's ground truth (`truth`, given by
    the caller) stands in. Roles come from the store's utterance table (listener rows derived from the
    speakers'), else the truth's.
    """
    from capture.utterances import read_table, role_frames

    rows = read_table(project.store) or (truth.utterances if truth is not None else [])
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


def summarize(project: Project, truth: Any = None) -> dict[str, Any]:
    """Everything `headpose info` prints (`truth`: a demo's ground truth, for pose not yet reconstructed)."""
    rig = project.config.rig
    try:
        utt = utterance_rows(project)
    except ImportError:
        utt = []
    out: dict[str, Any] = {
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
        "utterances": utt,
        "stages": stage_status(project),
        "results": stage_results(project),
    }
    from capture.ingest import check_media

    out["media_problems"] = check_media(project)
    from app.jobs.calibrate import info_section

    calibration = info_section(project)
    if calibration is not None:
        out["calibration"] = calibration
    stats = pose_stats(project, truth)
    if stats:
        out["pose_stats"] = stats
    from app.jobs.reconstruct_mono import pose_method  # how the pose was made: stereo / monocular

    method = pose_method(project, [(t, s.name) for t in project.config.takes for s in rig.subjects])
    if method is not None:
        out["pose_method"] = method
    return plain(out)
