"""Ingest as a job: import a take's files through capture.ingest (the CLI, the wizard and the demo use it)."""

from __future__ import annotations

from typing import Any

from app.jobs.base import JobContext
from capture.ingest import ImportReport, import_take
from capture.lock import project_lock
from capture.project import Project


def run_import(ctx: JobContext, project: Project, take: str, cameras: dict[str, str],
               audio: dict[str, str] | None = None, mode: str = "reference", scene: str = "",
               replace: bool = False) -> ImportReport:
    """Import one take (probing each file, syncing it) and report offsets and warnings; holds the project lock."""
    ctx.report(0.0, f"importing {take}")
    with project_lock(project.root, f"import {take}"):
        report = import_take(project, take, cameras, audio, mode=mode, scene=scene, replace=replace)
    ctx.report(1.0, f"imported {take}")
    return report


def demo_step(project: Project, ctx: JobContext, state: dict[str, Any]) -> dict[str, float] | None:
    """Re-import the demo's takes from the files the generator wrote, and score the sync against the truth."""
    takes = list(project.config.takes.values())
    if not takes:
        return None
    worst_video, worst_audio_ms = 0, 0.0
    for i, take in enumerate(takes):
        ctx.report(i / len(takes), f"importing {take.name}")
        truth_video = {c: r.offset_frames for c, r in take.cameras.items()}
        truth_audio = {s: r.info.get("truth_offset_s") for s, r in take.audio.items()}
        cams = {c: str(project.resolve(r.path)) for c, r in take.cameras.items()}
        audio = {s: str(project.resolve(r.path)) for s, r in take.audio.items()}
        rep = import_take(project, take.name, cams, audio, scene=take.scene, replace=True)
        for c, off in rep.video_offsets.items():
            worst_video = max(worst_video, abs(off - truth_video[c]))
        for s, off in rep.audio_offsets_s.items():
            if truth_audio.get(s) is not None:
                worst_audio_ms = max(worst_audio_ms, 1000 * abs(off - truth_audio[s]))
    ctx.report(1.0, "imported")
    return {"takes": len(takes), "video_offset_err_frames_max": worst_video,
            "audio_offset_err_ms_max": worst_audio_ms}
