"""Demo step `ingest`: re-import the demo's takes and score the found sync offsets against the generator's."""

from __future__ import annotations

from typing import Any

from app.jobs import ingest
from app.jobs.base import JobContext
from app.jobs.stage import execute
from capture.project import Project


def demo_step(project: Project, ctx: JobContext, state: dict[str, Any]) -> dict[str, float] | None:
    """Re-import the demo's takes from the files the generator wrote (the ingest stage, one run per take), and
    score the sync against the truth."""
    takes = list(project.config.takes.values())
    if not takes:
        return None
    worst_video, worst_audio_ms = 0, 0.0
    for i, take in enumerate(takes):
        truth_video = {c: r.offset_frames for c, r in take.cameras.items()}
        truth_audio = {s: r.info.get("truth_offset_s") for s, r in take.audio.items()}
        cams = {c: str(project.resolve(r.path)) for c, r in take.cameras.items()}
        audio = {s: str(project.resolve(r.path)) for s, r in take.audio.items()}
        rep = execute("ingest", ctx.sub(i / len(takes), (i + 1) / len(takes)), project,
                      ingest.Settings(take=take.name, cameras=cams, audio=audio, scene=take.scene, replace=True))
        for c, off in rep.video_offsets.items():
            worst_video = max(worst_video, abs(off - truth_video[c]))
        for s, off in rep.audio_offsets_s.items():
            if truth_audio.get(s) is not None:
                worst_audio_ms = max(worst_audio_ms, 1000 * abs(off - truth_audio[s]))
    ctx.report(1.0, "imported")
    return {"takes": len(takes), "video_offset_err_frames_max": worst_video,
            "audio_offset_err_ms_max": worst_audio_ms}
