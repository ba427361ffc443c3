"""Ingest as a job: import a take's files through capture.ingest (the CLI, the wizard and the demo use it)."""

from __future__ import annotations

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
