"""The job protocol: one progress/cancel interface shared by the CLI (progress bar) and GUI (widget).

A job is any callable `fn(ctx: JobContext, **kwargs) -> result`. It reports progress with
`ctx.report(fraction, message)` and calls `ctx.check()` at safe points, which raises `Cancelled` once
someone called `ctx.cancel()`. `ctx.sub(lo, hi)` hands a sub-range of the progress bar to a sub-step.
"""

from __future__ import annotations

import contextlib
import json
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TextIO

from capture.processes import die_with_parent  # noqa: F401 - re-exported: the pool initializer jobs use

ProgressFn = Callable[[float, str], None]


class Cancelled(Exception):
    """Raised inside a job at a safe point after cancellation was requested."""


def _ignore(fraction: float, message: str) -> None:
    """A progress sink that drops everything."""


@dataclass
class JobContext:
    """Progress sink, cancellation flag and log for one running job."""

    progress: ProgressFn = _ignore
    cancel_event: threading.Event = field(default_factory=threading.Event)
    log: Callable[[dict[str, Any]], None] | None = None
    lo: float = 0.0
    hi: float = 1.0

    def report(self, fraction: float, message: str = "") -> None:
        """Report progress in [0, 1] of this (sub-)job; raises Cancelled when cancelled."""
        self.check()
        f = self.lo + (self.hi - self.lo) * min(max(float(fraction), 0.0), 1.0)
        self.progress(f, message)

    def check(self) -> None:
        """Raise Cancelled if cancellation was requested."""
        if self.cancel_event.is_set():
            raise Cancelled()

    def cancel(self) -> None:
        """Request cancellation (thread-safe)."""
        self.cancel_event.set()

    @property
    def cancelled(self) -> bool:
        """Whether cancellation was requested."""
        return self.cancel_event.is_set()

    def sub(self, lo: float, hi: float) -> JobContext:
        """A context whose [0, 1] maps to [lo, hi] of this one (same cancel flag and log)."""
        span = self.hi - self.lo
        return JobContext(self.progress, self.cancel_event, self.log,
                          self.lo + span * lo, self.lo + span * hi)

    def event(self, **fields: Any) -> None:
        """Write one structured log record (JSON lines) if a log is attached."""
        if self.log is not None:
            self.log({"time": time.time(), **fields})


class TextProgressBar:
    """Progress bar on a text stream (stderr), redrawn at most 10 times a second."""

    def __init__(self, stream: TextIO = sys.stderr, width: int = 30) -> None:
        self.stream = stream
        self.width = width
        self._last = 0.0
        self._start = time.monotonic()
        self._tty = getattr(stream, "isatty", lambda: False)()

    def __call__(self, fraction: float, message: str) -> None:
        now = time.monotonic()
        if now - self._last < 0.1 and fraction < 1.0:
            return
        self._last = now
        n = int(self.width * fraction)
        elapsed = now - self._start
        eta = elapsed / fraction - elapsed if fraction > 1e-3 else 0.0
        line = f"[{'#' * n}{'.' * (self.width - n)}] {100 * fraction:5.1f}% {message[:60]:<60} eta {eta:5.0f}s"
        if self._tty:
            self.stream.write("\r" + line)
        else:
            self.stream.write(line + "\n")
        self.stream.flush()

    def close(self) -> None:
        """End the bar's line."""
        if self._tty:
            self.stream.write("\n")
            self.stream.flush()


def job_lock(args: tuple) -> contextlib.AbstractContextManager:
    """The project lock for a job whose first argument is an open project (GUI jobs), else a no-op."""
    root = getattr(args[0], "root", None) if args else None
    if root is None or not (root / "project.toml").is_file():
        return contextlib.nullcontext()
    from capture.lock import project_lock

    return project_lock(root, f"headpose gui job {getattr(args[0], 'name', '')}".strip())


def jsonl_logger(path: str) -> Callable[[dict[str, Any]], None]:
    """A log sink appending JSON lines to `path`."""
    def write(record: dict[str, Any]) -> None:
        with open(path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(record, default=str) + "\n")
    return write
