"""GUI command objects: RunStageCommand starts a stage through its contract (every panel's run button and
the Pipeline page use it); the undoable edits (QUndoCommand) do their work through the TrackingSession
(journalled)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from PySide6.QtGui import QUndoCommand

from app.jobs.tracking_session import TrackingSession

Notify = Callable[[str, int, int], None]  # (camera, frame, journal seq)
TORCH_STAGES = ("train", "evaluate", "report")
FIGURE_STAGES = ("evaluate", "report")  # stages that draw with matplotlib (Agg)


def run_in_subprocess(ctx: Any, project: Any, name: str, settings: Any) -> Any:
    """A JobRunner job: run stage `name` in a child process (app/commands/_stage_worker.py, the registry's
    one path), relaying its progress to `ctx` and killing it on cancel; returns the stage's load() once the
    child wrote its record, raises InputError with the child's reason when it failed or died. The runner
    holds the project lock meanwhile, so the child writes what the CLI would, and a crash stays in the child."""
    import dataclasses
    import json
    import os
    import subprocess
    import sys

    from app.jobs.base import Cancelled
    from app.jobs.stage import stage
    from geometry.errors import InputError

    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    child = subprocess.Popen([sys.executable, "-m", "app.commands._stage_worker", str(project.root), name,
                              json.dumps(dataclasses.asdict(settings), default=str)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    error = ""
    try:
        for line in child.stdout:
            if ctx.cancelled:
                raise Cancelled()
            try:
                msg = json.loads(line)
            except ValueError:
                continue
            if "error" in msg:
                error = str(msg["error"])
            else:
                ctx.report(float(msg.get("fraction", 0.0)), str(msg.get("message", "")))
        code = child.wait()
    except BaseException:
        child.kill()
        child.wait()
        raise
    if code != 0:
        tail = (child.stderr.read() or "").strip().splitlines()
        raise InputError(f"{name} failed: {error or (tail[-1] if tail else f'exit status {code}')}")
    ctx.check()
    return stage(name).module.load(project)


@dataclass
class RunStageCommand:
    """Run one stage (app/jobs/stage.py STAGES) as a background job through the registry's one path
    (stage.execute), on the window's JobRunner with progress and cancel; `settings` None takes the project's
    own with `overrides` laid over them (deep-merged: an override for subject A keeps subject B's settings).
    `isolated` runs it in a child process instead (run_in_subprocess: crash isolation, e.g. training)."""

    stage: str
    settings: Any = None
    overrides: dict[str, Any] = field(default_factory=dict)
    title: str = ""
    isolated: bool = False

    def resolve(self, project: Any) -> Any:
        """The settings the stage will run with."""
        from app.jobs.stage import stage

        mod = stage(self.stage).module
        return self.settings if self.settings is not None else mod.Settings.for_project(project, **self.overrides)

    def execute(self, runner: Any, project: Any, on_done: Callable[[Any], None] | None = None,
                on_error: Callable[[Exception], None] | None = None) -> bool:
        """Start it on `runner` (app.gui.job_runner.JobRunner); False when another job is running. `on_done`
        gets the stage's Result (what its load() reads back afterwards)."""
        from app.jobs.stage import stage

        info = stage(self.stage)
        title = self.title or info.title
        if self.isolated:
            return runner.start(run_in_subprocess, project, info.name, self.resolve(project), title=title,
                                on_done=on_done, on_error=on_error)
        if info.name in TORCH_STAGES:
            # torch's first import must happen on the GUI thread: importing it first inside a worker thread
            # can deadlock on its import-time initialisation (seen offscreen with the event loop waiting)
            import torch  # noqa: F401
        if info.name in FIGURE_STAGES:
            # likewise matplotlib's font manager: built and first queried on the GUI thread, never first in a
            # worker (a report job once hung in findfont while the event loop waited)
            from matplotlib import font_manager

            font_manager.fontManager.findfont("DejaVu Sans")
        from app.commands._common import run_stage

        def job(ctx: Any, project: Any, settings: Any) -> Any:
            return run_stage(info.name, project, settings, ctx=ctx)  # the CLI's one path, in the worker thread

        return runner.start(job, project, self.resolve(project), title=title, on_done=on_done, on_error=on_error)


class MovePointsCommand(QUndoCommand):
    """Move landmarks of one frame of one camera; undo puts them back with their old provenance."""

    def __init__(self, session: TrackingSession, camera: str, frame: int, points: list[int], xy: np.ndarray,
                 notify: Notify, text: str = "move landmarks") -> None:
        super().__init__(f"{text} ({camera} frame {frame})")
        s = session.streams[camera]
        self.session, self.camera, self.frame = session, camera, int(frame)
        self.points = [int(p) for p in points]
        self.new_xy = np.asarray(xy, float).reshape(-1, 2)
        self.old_xy = s.landmarks[frame, self.points].copy()
        self.old_src = s.point_source[frame, self.points].copy()
        self.old_status = int(s.status[frame])
        self.notify = notify

    def redo(self) -> None:
        seq = self.session.move_points(self.camera, self.frame, self.points, self.new_xy)
        self.notify(self.camera, self.frame, seq)

    def undo(self) -> None:
        seq = self.session.restore_points(self.camera, self.frame, self.points, self.old_xy, self.old_src,
                                          self.old_status)
        self.notify(self.camera, self.frame, seq)


class AnnotationCommand(QUndoCommand):
    """Add a frame to (or remove it from) a stream's training set."""

    def __init__(self, session: TrackingSession, camera: str, frame: int, notify: Notify, add: bool = True) -> None:
        super().__init__(f"{'add' if add else 'remove'} training frame ({camera} frame {frame})")
        self.session, self.camera, self.frame, self.add, self.notify = session, camera, int(frame), add, notify

    def _do(self, add: bool) -> None:
        fn = self.session.add_annotation if add else self.session.remove_annotation
        self.notify(self.camera, self.frame, fn(self.camera, self.frame))

    def redo(self) -> None:
        self._do(self.add)

    def undo(self) -> None:
        self._do(not self.add)


class ExclusionCommand(QUndoCommand):
    """Exclude a span of the take from everything downstream."""

    def __init__(self, session: TrackingSession, start: int, stop: int, reason: str, notify: Notify) -> None:
        super().__init__(f"exclude frames {start}-{stop}")
        self.session, self.start, self.stop, self.reason, self.notify = session, start, stop, reason, notify

    def redo(self) -> None:
        self.notify("", self.start, self.session.set_exclusion(self.start, self.stop, self.reason, True))

    def undo(self) -> None:
        self.notify("", self.start, self.session.set_exclusion(self.start, self.stop, self.reason, False))
