"""Runs jobs off the GUI thread with progress and cancel (the same JobContext the CLI uses)."""

from __future__ import annotations

import traceback
from collections.abc import Callable
from typing import Any

from PySide6.QtCore import QObject, QThread, Signal, Slot
from PySide6.QtWidgets import QHBoxLayout, QLabel, QProgressBar, QPushButton, QWidget

from app.jobs.base import Cancelled, JobContext, job_lock


class _Worker(QObject):
    """Executes one job function in a worker thread and reports back through signals."""

    progress = Signal(float, str)
    finished = Signal(object)
    failed = Signal(object, str)
    cancelled = Signal()

    def __init__(self, fn: Callable[..., Any], args: tuple, kwargs: dict) -> None:
        super().__init__()
        self.fn, self.args, self.kwargs = fn, args, kwargs
        self.ctx = JobContext(progress=lambda f, m: self.progress.emit(f, m))

    def run(self) -> None:
        """Call the job; exactly one of finished / failed / cancelled is emitted."""
        try:
            with job_lock(self.args):  # a job on a project writes it: one writer at a time with the CLI
                result = self.fn(self.ctx, *self.args, **self.kwargs)
        except Cancelled:
            self.cancelled.emit()
        except Exception as e:  # noqa: BLE001 - shown to the user as a dialog, never a traceback
            self.failed.emit(e, traceback.format_exc())
        else:
            self.finished.emit(result)


class JobRunner(QWidget):
    """Status-bar widget: title, progress bar and a Cancel button for the job in flight (one at a time)."""

    job_started = Signal(str)
    job_finished = Signal(str, object)
    job_failed = Signal(str, object)
    job_progress = Signal(str, float, str)     # title, fraction in [0, 1], message

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        lay = QHBoxLayout(self)
        lay.setContentsMargins(0, 0, 0, 0)
        self.label = QLabel("")
        self.bar = QProgressBar()
        self.bar.setRange(0, 1000)
        self.bar.setMaximumWidth(220)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setToolTip("Cancel the running job (Esc)")
        self.cancel_button.clicked.connect(self.cancel)
        for w in (self.label, self.bar, self.cancel_button):
            lay.addWidget(w)
        self._thread: QThread | None = None
        self._worker: _Worker | None = None
        self._title = ""
        self._set_idle()

    @property
    def busy(self) -> bool:
        """Whether a job is running."""
        return self._thread is not None

    def start(self, fn: Callable[..., Any], *args: Any, title: str = "job",
              on_done: Callable[[Any], None] | None = None,
              on_error: Callable[[Exception], None] | None = None, **kwargs: Any) -> bool:
        """Run `fn(ctx, *args, **kwargs)` in a worker thread; False when another job is still running."""
        if self.busy:
            return False
        self._title = title
        self._thread = QThread(self)
        self._worker = _Worker(fn, args, kwargs)
        self._worker.moveToThread(self._thread)
        self._thread.started.connect(self._worker.run)
        self._on_done, self._on_error = on_done, on_error
        # bound slots of this (GUI-thread) object, so Qt queues the calls onto the GUI thread
        self._worker.progress.connect(self._on_progress)
        self._worker.finished.connect(self._finished)
        self._worker.failed.connect(self._failed)
        self._worker.cancelled.connect(self._cancelled)
        self.label.setText(title)
        self.bar.setValue(0)
        self.setVisible(True)
        self.job_started.emit(title)
        self._thread.start()
        return True

    def cancel(self) -> None:
        """Ask the running job to stop at its next safe point."""
        if self._worker is not None:
            self._worker.ctx.cancel()
            self.label.setText(f"{self._title}: cancelling…")

    def wait(self, ms: int = 30000) -> bool:
        """Block until the worker thread ends (used by tests and on close)."""
        return self._thread.wait(ms) if self._thread is not None else True

    @Slot(object)
    def _finished(self, result: Any) -> None:
        self._done(result, self._on_done)

    @Slot(object, str)
    def _failed(self, error: Exception, tb: str) -> None:
        self._fail(error, self._on_error)

    @Slot()
    def _cancelled(self) -> None:
        self._done(None, None, cancelled=True)

    @Slot(float, str)
    def _on_progress(self, fraction: float, message: str) -> None:
        self.bar.setValue(int(1000 * fraction))
        self.job_progress.emit(self._title, fraction, message)
        if message:
            self.label.setText(f"{self._title}: {message}")

    def _cleanup(self) -> None:
        if self._thread is not None:
            self._thread.quit()
            self._thread.wait()
            self._thread.deleteLater()
        self._thread, self._worker = None, None
        self._set_idle()

    def _done(self, result: Any, on_done: Callable[[Any], None] | None, cancelled: bool = False) -> None:
        title = self._title
        self._cleanup()
        self.job_finished.emit(title + (" (cancelled)" if cancelled else ""), result)
        if on_done is not None and not cancelled:
            on_done(result)

    def _fail(self, error: Exception, on_error: Callable[[Exception], None] | None) -> None:
        title = self._title
        self._cleanup()
        self.job_failed.emit(title, error)
        if on_error is not None:
            on_error(error)

    def _set_idle(self) -> None:
        self.label.setText("")
        self.bar.setValue(0)
        self.setVisible(False)
