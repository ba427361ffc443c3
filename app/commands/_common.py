"""Helpers shared by the CLI commands: JSON on stdout, progress on stderr, opening projects, checked
arguments (argparse `type=` helpers that refuse NaN and out-of-range numbers with one usage line) and
output paths that never clobber an input."""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from app.jobs.base import JobContext, TextProgressBar


def emit_json(obj: Any) -> None:
    """Print one JSON object on stdout (numpy values and paths converted: app/jobs/stage.py plain)."""
    from app.jobs.stage import to_json_text

    print(to_json_text(obj))
    sys.stdout.flush()


def cli_context(quiet: bool = False) -> tuple[JobContext, TextProgressBar | None]:
    """A job context that draws a progress bar on stderr (or nothing when quiet)."""
    if quiet:
        return JobContext(), None
    bar = TextProgressBar(sys.stderr)
    return JobContext(progress=bar), bar


def run_job(fn: Callable[..., Any], *args: Any, quiet: bool = False, **kwargs: Any) -> Any:
    """Call the job `fn(ctx, *args, **kwargs)` with a progress bar on stderr (none when quiet), the bar's
    line ended whatever happens."""
    ctx, bar = cli_context(quiet)
    try:
        return fn(ctx, *args, **kwargs)
    finally:
        if bar is not None:
            bar.close()


def run_stage(name: str, project: Any, settings: Any, *, quiet: bool = False, ctx: JobContext | None = None) -> Any:
    """Start stage `name` through the registry's one path (app/jobs/stage.py execute: its contract run, the
    running / failed markers) with a demo project's extra inputs (app/demo/truth.py stage_inputs); returns its
    Result. The CLI's commands run it under a progress bar on stderr; the GUI's RunStageCommand passes the
    job's own `ctx` (its worker thread's progress and cancel)."""
    from app.demo.truth import stage_inputs
    from app.jobs.stage import execute

    def job(c: JobContext) -> Any:
        return execute(name, c, project, settings, **stage_inputs(name, project))

    return job(ctx) if ctx is not None else run_job(job, quiet=quiet)


def emit(args: argparse.Namespace, obj: Any, text: Callable[[Any], None], code: int = 0) -> int:
    """The command's output: `obj` as one JSON object with --json (a stage Result as its to_json()), else
    `text(obj)`; returns the exit code."""
    if getattr(args, "json", False):
        emit_json(obj.to_json() if hasattr(obj, "to_json") else obj)
    else:
        text(obj)
    return code


def open_project(path: str, *, replay: bool = True, read_only: bool = False):
    """Open a project for a command (errors become one-line messages in app.cli); read-only commands pass
    read_only=True so they never write the project (no migration, replay, recovery or lock files)."""
    from capture.project import Project

    return Project.open(path, replay=replay, read_only=read_only)


# -- argparse type helpers: each refuses bad text with argparse's one-line usage error (exit 2) --------
def _number(text: str, kind: Callable[[str], float]) -> float:
    """Parse `text` as int or float; NaN and infinities are refused."""
    try:
        value = kind(text)
    except ValueError:
        word = "a whole number" if kind is int else "a number"
        raise argparse.ArgumentTypeError(f"{text!r} is not {word}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def bounded(kind: Callable[[str], float], lo: float | None = None, hi: float | None = None, *,
            lo_open: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite int/float in [lo, hi] (or (lo, hi] with lo_open)."""
    def parse(text: str) -> float:
        value = _number(text, kind)
        if lo is not None and (value < lo or (lo_open and value == lo)):
            raise argparse.ArgumentTypeError(f"{text} must be {'>' if lo_open else '>='} {lo:g}")
        if hi is not None and value > hi:
            raise argparse.ArgumentTypeError(f"{text} must be <= {hi:g}")
        return value
    parse.__name__ = kind.__name__  # argparse names the type in its messages
    return parse


positive_int = bounded(int, 1)
nonneg_int = bounded(int, 0)
positive_float = bounded(float, 0.0, lo_open=True)
nonneg_float = bounded(float, 0.0)
finite_float = bounded(float)
unit_interval = bounded(float, 0.0, 1.0)


def existing_file(text: str) -> str:
    """An argparse type: a path to an existing regular file."""
    p = Path(text).expanduser()
    if p.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder, not a file")
    if not p.is_file():
        raise argparse.ArgumentTypeError(f"{text}: no such file")
    return text


def check_output(out: str | os.PathLike, inputs: Iterable[str | os.PathLike | None], *, force: bool = False,
                 what: str = "--out", suffix: str | None = None, parents: bool = False) -> Path:
    """The final `out` (with the `suffix` a writer adds) once it is safe to write: the one output rule of
    capture/outputs.py (never a managed project path, never an input, an existing file only with `force`)."""
    from capture.outputs import resolve_output

    return resolve_output(out, inputs, force=force, suffix=suffix, what=what, parents=parents)


def add_force(p: argparse.ArgumentParser) -> None:
    """The --force flag of every command with --out."""
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
