"""Ingest as a job: import a take's files through capture.ingest (the CLI, the wizard and the demo use it)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from app.jobs.base import JobContext
from app.jobs.stage import StageResult, StageSettings, read_record, save_record
from capture.ingest import import_take
from capture.lock import project_lock
from capture.project import Project


@dataclass
class Settings(StageSettings):
    """One import: the take's name, {camera: video file}, {subject: audio file}, how files are placed
    (reference | copy | link), the scene id, and whether an existing take of that name is replaced;
    project.toml [stages.ingest] may set the mode."""

    TABLE: ClassVar[str] = "ingest"
    take: str = ""
    cameras: dict[str, str] = field(default_factory=dict)
    audio: dict[str, str] = field(default_factory=dict)
    mode: str = "reference"
    scene: str = ""
    replace: bool = False


@dataclass
class Result(StageResult):
    """What the last import found: per-stream offsets (frames), audio offsets (s) with confidence, warnings."""

    take: str = ""
    video_offsets: dict[str, int] = field(default_factory=dict)
    audio_offsets_s: dict[str, float] = field(default_factory=dict)
    audio_confidence: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)


def run(ctx: JobContext, project: Project, settings: Settings) -> Result:
    """The stage contract: import the settings' take, probing and syncing each file, under the project lock
    (InputError when it names no take or camera)."""
    from geometry.errors import InputError

    st = settings
    if not st.take or not st.cameras:
        raise InputError("an import needs a take name and at least one camera file",
                         hint="give --take NAME --camera CAM=FILE")
    ctx.report(0.0, f"importing {st.take}")
    with project_lock(project.root, f"import {st.take}"):
        report = import_take(project, st.take, st.cameras, st.audio, mode=st.mode, scene=st.scene,
                             replace=st.replace)
    ctx.report(1.0, f"imported {st.take}")
    return save_record(project, "ingest", Result(**report.to_dict()))


def load(project: Project) -> Result | None:
    """The last import's report (None when nothing was imported through the stage, or its take is gone)."""
    return read_record(project, "ingest", Result)
