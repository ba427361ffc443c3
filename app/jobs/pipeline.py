"""The project's stages in order, each with one way to run it and one way to read its status.

Used by the GUI's Pipeline page (and usable from a batch script): `STAGES` lists calibration → tracking →
reconstruction → corpus → training → review, each a `Stage` whose `run(ctx, project)` is its module's
contract `run(ctx, project, Settings.for_project(project))` (app/jobs/stage.py) and whose `status(project)`
says `not run`, `partial`, `done` or `stale` (an input stage wrote after it), with a reason. Stage outputs
are dated by the `created` time in their provenance.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from app.jobs.base import JobContext
from app.jobs.corpus import CORPUS
from app.jobs.report import REPORT
from app.jobs.train import RUNS
from capture.project import Project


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
    module: str = ""  # the app/jobs stage module whose contract run() and load() this row uses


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


def _contract_run(module: str) -> Callable[[JobContext, Project], Any]:
    """The stage's contract run with the project's own settings (app/jobs/stage.py)."""
    def run(ctx: JobContext, project: Project) -> Any:
        from app.jobs.stage import run_stage

        return run_stage(module, ctx, project)
    run.__name__ = f"run_{module}"
    return run


STAGES: list[Stage] = [
    Stage("calibration", "Calibration", (), _contract_run("calibrate"), calibration_status, "calibrate"),
    Stage("tracking", "Tracking", (), _contract_run("track"), tracking_status, "track"),
    Stage("reconstruction", "Reconstruction", ("calibration", "tracking"), _contract_run("reconstruct"),
          reconstruction_status, "reconstruct"),
    Stage("corpus", "Corpus", ("reconstruction",), _contract_run("corpus"),
          lambda p: _file_status(p.root / CORPUS, "corpus"), "corpus"),
    Stage("training", "Training", ("corpus",), _contract_run("train"), lambda p: _runs_status(p), "train"),
    Stage("review", "Review", ("training",), _contract_run("report"),
          lambda p: _file_status(p.root / REPORT, "report"), "report"),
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
