"""Frames of several camera streams decoded on worker threads: all views' frames in parallel, and one step ahead.

PyAV decodes with the GIL released, so while the GUI thread paints frame n the workers already decode frame
n + step of every stream; when the key for the next frame arrives its pictures are (usually) ready. Every read
of a reader goes through its lock here, so a reader is never used by two threads at once.
"""

from __future__ import annotations

import threading
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np

from capture.media import VideoReader


class FramePrefetch:
    """Locked, parallel, read-ahead access to a set of VideoReaders keyed by camera (frame indices are local)."""

    def __init__(self, readers: dict[str, VideoReader]) -> None:
        self.readers = readers
        self._locks = {cam: threading.Lock() for cam in readers}
        self._pool = ThreadPoolExecutor(max_workers=max(1, len(readers)), thread_name_prefix="decode")
        self._ahead: dict[str, tuple[int, Future]] = {}

    def __len__(self) -> int:
        return len(self.readers)

    def frames_in(self, cam: str) -> int:
        """Number of frames in a camera's stream."""
        return len(self.readers[cam])

    def read(self, cam: str, index: int) -> np.ndarray:
        """One frame, decoded on the calling thread (waits for a worker using the same reader)."""
        with self._locks[cam]:
            return self.readers[cam].frame(index)

    def get(self, wanted: dict[str, int]) -> dict[str, np.ndarray]:
        """Frames {cam: local index}, decoded in parallel; a frame read ahead is taken as it is."""
        futures = {}
        for cam, index in wanted.items():
            ahead = self._ahead.pop(cam, None)
            if ahead is not None and ahead[0] == index:
                futures[cam] = ahead[1]
            else:
                futures[cam] = self._pool.submit(self.read, cam, index)
        return {cam: f.result() for cam, f in futures.items()}

    def prefetch(self, wanted: dict[str, int]) -> None:
        """Start decoding frames {cam: local index} in the background (indices outside a stream are ignored)."""
        for cam, index in wanted.items():
            if 0 <= index < len(self.readers[cam]):
                self._ahead[cam] = (index, self._pool.submit(self.read, cam, index))

    def close(self) -> None:
        """Finish or cancel background reads, then release the files."""
        self._pool.shutdown(wait=True, cancel_futures=True)
        self._ahead = {}
        for r in self.readers.values():
            r.close()
        self.readers = {}
