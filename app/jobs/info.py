"""A project's summary: rig, takes, utterances, per-stage status, pose statistics."""

from __future__ import annotations

from typing import Any

import numpy as np

from capture.project import Project


def stage_status(project: Project) -> dict[str, str]:
    """Per stage 'done' / 'partial' / 'stale' / 'not run' (app/jobs/pipeline.py statuses), and utterances."""
    from app.jobs.pipeline import statuses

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


def pose_stats(project: Project) -> dict[str, Any]:
    """Per subject and role, per axis min/max/mean/std of the ground-truth or reconstructed pose."""
    try:
        from capture import groundtruth
    except ImportError:
        return {}
    fn = getattr(groundtruth, "pose_stats", None)
    return fn(project) if fn else {}


def summarize(project: Project) -> dict[str, Any]:
    """Everything `headpose info` prints."""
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
    stats = pose_stats(project)
    if stats:
        out["pose_stats"] = stats
    return _jsonable(out)


def _jsonable(o: Any) -> Any:
    """Convert numpy values inside nested containers to plain Python."""
    if isinstance(o, dict):
        return {str(k): _jsonable(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return o
