"""Helpers shared by the CLI commands: JSON on stdout, progress on stderr, opening projects."""

from __future__ import annotations

import json
import sys
from typing import Any

import numpy as np

from app.jobs.base import JobContext, TextProgressBar


def emit_json(obj: Any) -> None:
    """Print one JSON object on stdout (numpy values converted)."""
    print(json.dumps(obj, default=_default, indent=None))
    sys.stdout.flush()


def _default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    return str(o)


def cli_context(quiet: bool = False) -> tuple[JobContext, TextProgressBar | None]:
    """A job context that draws a progress bar on stderr (or nothing when quiet)."""
    if quiet:
        return JobContext(), None
    bar = TextProgressBar(sys.stderr)
    return JobContext(progress=bar), bar


def open_project(path: str):
    """Open a project for a command (errors become one-line messages in app.cli)."""
    from capture.project import Project

    return Project.open(path)
