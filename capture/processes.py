"""Worker processes that never outlive the process that started them (kill -9 of the parent included)."""

from __future__ import annotations

import contextlib
import os
import signal
import sys


def die_with_parent(parent_pid: int | None = None) -> None:
    """Ask Linux to SIGKILL this process when its parent dies (kill -9 included); exit at once when the parent
    (`parent_pid`, where known) is already gone. Elsewhere a no-op. Used as a pool-worker initializer."""
    if sys.platform.startswith("linux"):
        import ctypes

        pr_set_pdeathsig = 1
        with contextlib.suppress(OSError, AttributeError):
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0)
    if parent_pid is not None and os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)
