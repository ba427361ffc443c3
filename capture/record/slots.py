"""Non-blocking hand-over from a capture process to its previews: a latest-frame slot and live counters.

The writer never waits: it overwrites the slot under a sequence counter (odd while writing), and a reader
that finds the counter odd or changed during its copy simply skips that tick. Both live in shared memory
(multiprocessing RawArray), created by the parent and handed to the stream's process.
"""

from __future__ import annotations

import multiprocessing as mp
from typing import Any

import numpy as np

PREVIEW_W, PREVIEW_H = 160, 120
# live counters of one stream (float64 slots)
SEQ, FRAMES, DROPPED, PEAK, RMS, CLIPPED, LATE_S, STATE = range(8)
N_COUNTERS = 8
STATES = {0: "opening", 1: "ready", 2: "recording", 3: "stopped", 4: "failed"}


class FrameSlot:
    """The latest preview frame of one camera (RGB, PREVIEW_H x PREVIEW_W), shared between processes."""

    def __init__(self, ctx: Any = None, buffers: tuple[Any, Any] | None = None) -> None:
        ctx = ctx or mp.get_context("spawn")
        self.seq, self.data = buffers or (ctx.RawArray("q", 1), ctx.RawArray("B", PREVIEW_W * PREVIEW_H * 3))

    @property
    def buffers(self) -> tuple[Any, Any]:
        """The shared arrays (what a child process is given to rebuild the slot)."""
        return self.seq, self.data

    def put(self, rgb: np.ndarray) -> None:
        """Overwrite the slot (never blocks)."""
        self.seq[0] += 1
        np.frombuffer(self.data, np.uint8)[:] = rgb.reshape(-1)
        self.seq[0] += 1

    def get(self, last_seq: int = -1) -> tuple[np.ndarray | None, int]:
        """(a copy of the latest frame, its sequence number); (None, seq) when unchanged or mid-write."""
        s = int(self.seq[0])
        if s == last_seq or s % 2 or s == 0:
            return None, last_seq
        img = np.frombuffer(self.data, np.uint8).copy().reshape(PREVIEW_H, PREVIEW_W, 3)
        return (img, s) if int(self.seq[0]) == s else (None, last_seq)


def counters(ctx: Any = None) -> Any:
    """A stream's live counters (frames, dropped, peak and RMS level, clipped blocks, lateness, state)."""
    return (ctx or mp.get_context("spawn")).RawArray("d", N_COUNTERS)
