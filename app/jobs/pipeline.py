"""The project's stages in order, each with one way to run it and one way to read its status.

Used by the GUI's Pipeline page (and usable from a batch script): `STAGES` lists calibration → tracking →
reconstruction → corpus → training → review, each a `Stage` whose `run(ctx, project)` starts it with the
project's own settings and whose `status(project)` says `not run`, `partial`, `done` or `stale` (an input
stage wrote after it), with a reason. Stage outputs are dated by the `created` time in their provenance.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.jobs.base import JobContext
from capture.project import Project

CORPUS = Path("exports") / "corpus.h5"
RUNS = Path("models") / "runs"
SPEAKER_RUN = "pipeline-blstm"
REPORT = Path("exports") / "report" / "report.html"


@dataclass(frozen=True)
class StageStatus:
    """Where a stage stands: state is 'not run' | 'partial' | 'done' | 'stale'; `detail` says why."""

    state: str
    detail: str = ""
    created: str = ""


@dataclass(frozen=True)
class Stage:
    """One pipeline stage: its name, what it needs first, how to run it and how to read its status."""

    name: str
    title: str
    needs: tuple[str, ...]
    run: Callable[[JobContext, Project], Any]
    status: Callable[[Project], StageStatus]


def _created(f, key: str) -> str:
    """The provenance `created` time of dataset `key` ('' when absent)."""
    try:
        return json.loads(f[key].attrs.get("provenance", "{}")).get("created", "")
    except (KeyError, ValueError, TypeError):
        return ""


def _stamps(project: Project, keys: list[str]) -> list[str]:
    """The `created` times of those keys that exist, each looked up in a read of its own: a read keeps every
    shard it opened until it ends (~0.5 MB each), so one read over a 6 h project's streams held ~200 MB."""
    out = []
    for k in keys:
        with project.store.read() as f:
            if k in f:
                out.append(_created(f, k))
    return out


def _level(have: int, total: int, what: str, times: list[str]) -> StageStatus:
    """A status from how many of `total` outputs exist, dated by the newest."""
    if have == 0:
        return StageStatus("not run", f"no {what} yet")
    newest = max(times) if times else ""
    if have < total:
        return StageStatus("partial", f"{have} of {total} {what}", newest)
    return StageStatus("done", f"{have} {what}", newest)


def calibration_status(project: Project) -> StageStatus:
    """Done when every camera of the rig has a calibration in the store."""
    cams = project.config.rig.camera_names()
    with project.store.read() as f:
        times = [_created(f, f"calibration/{c}/K") for c in cams if f"calibration/{c}/K" in f]
    return _level(len(times), len(cams), "cameras calibrated", times)


def tracking_status(project: Project) -> StageStatus:
    """Done when every (take, camera) stream has tracked landmarks."""
    cams = project.config.rig.camera_names()
    keys = [f"takes/{t}/{c}/landmarks" for t in project.config.takes for c in cams]
    times = _stamps(project, keys)
    return _level(len(times), len(keys), "streams tracked", times)


def reconstruction_status(project: Project) -> StageStatus:
    """Done when every (take, subject) has a pose."""
    subjects = [s.name for s in project.config.rig.subjects]
    keys = [f"takes/{t}/{s}/pose" for t in project.config.takes for s in subjects]
    times = _stamps(project, keys)
    return _level(len(times), len(keys), "take poses", times)


def _file_status(path: Path, what: str) -> StageStatus:
    """Done when the stage's output file exists, dated by its modification time (UTC, ISO)."""
    import time

    if not path.exists():
        return StageStatus("not run", f"no {what} yet")
    return StageStatus("done", str(path), time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(path.stat().st_mtime)))


def _runs_status(project: Project) -> StageStatus:
    """Done when any trained run lies in models/runs (the pipeline's own, or one trained elsewhere)."""
    runs = sorted((project.root / RUNS).glob("*/config.json"), key=lambda p: p.stat().st_mtime)
    if not runs:
        return StageStatus("not run", "no trained run yet")
    newest = _file_status(runs[-1], "trained run")
    return StageStatus("done", f"{len(runs)} run(s), newest {runs[-1].parent.name}", newest.created)


def run_calibration(ctx: JobContext, project: Project) -> dict[str, Any]:
    """Calibrate the rig from the project's calibration footage with its settings."""
    from app.jobs.calibrate import calibrate_project, summary

    sol, det = calibrate_project(ctx, project)
    return summary(sol, det)


def run_tracking(ctx: JobContext, project: Project) -> dict[str, Any]:
    """Track every stream with the project's AAMs (manual edits are kept)."""
    from app.jobs.track import track_project

    return track_project(ctx, project)


def run_reconstruction(ctx: JobContext, project: Project) -> dict[str, Any]:
    """Triangulate, separate pose and deformation, fit the shape PCA, for every take."""
    from app.jobs.reconstruct import run

    return run(project, ctx)


def run_corpus(ctx: JobContext, project: Project) -> dict[str, Any]:
    """Export the corpus to exports/corpus.h5."""
    from app.jobs.corpus import run

    return run(project, ctx, out=project.root / CORPUS)


def run_training(ctx: JobContext, project: Project) -> dict[str, Any]:
    """Train the thesis' speaker BLSTM on the exported corpus (models/runs/pipeline-blstm), with any options
    of project.toml's [stages.training] (e.g. epochs, hidden) over the thesis' defaults."""
    from app.jobs.train import train_job
    from geometry.errors import InputError

    corpus = project.root / CORPUS
    if not corpus.exists():
        raise InputError("no corpus yet", path=str(corpus), hint="run the Corpus stage first")
    options = {"subject": "all", **project.config.stages.get("training", {})}
    return train_job(ctx, corpus, "blstm", project.root / RUNS / SPEAKER_RUN, **options)


def run_review(ctx: JobContext, project: Project) -> dict[str, Any]:
    """Score every trained run beside the nulls and write exports/report/report.html."""
    from app.jobs.report import report_runs
    from geometry.errors import InputError

    runs = {p.parent.name: str(p.parent) for p in sorted((project.root / RUNS).glob("*/config.json"))}
    if not runs:
        raise InputError("no trained run yet", path=str(project.root / RUNS), hint="run the Training stage first")
    return report_runs(ctx, runs, str(project.root / CORPUS), project.root / REPORT)


STAGES: list[Stage] = [
    Stage("calibration", "Calibration", (), run_calibration, calibration_status),
    Stage("tracking", "Tracking", (), run_tracking, tracking_status),
    Stage("reconstruction", "Reconstruction", ("calibration", "tracking"), run_reconstruction,
          reconstruction_status),
    Stage("corpus", "Corpus", ("reconstruction",), run_corpus, lambda p: _file_status(p.root / CORPUS, "corpus")),
    Stage("training", "Training", ("corpus",), run_training, lambda p: _runs_status(p)),
    Stage("review", "Review", ("training",), run_review, lambda p: _file_status(p.root / REPORT, "report")),
]
BY_NAME = {s.name: s for s in STAGES}


def statuses(project: Project) -> dict[str, StageStatus]:
    """Every stage's status, `stale` where a stage it needs wrote after it."""
    raw = {s.name: s.status(project) for s in STAGES}
    out: dict[str, StageStatus] = {}
    for s in STAGES:
        st = raw[s.name]
        newer = [n for n in s.needs if raw[n].created and st.created and raw[n].created > st.created]
        if st.state in ("done", "partial") and newer:
            st = StageStatus("stale", f"{', '.join(newer)} changed since it ran", st.created)
        out[s.name] = st
    return out
