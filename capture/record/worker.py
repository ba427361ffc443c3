"""One stream's capture process: open the device, wait for the take's start, write every unit as it comes.

Run by recorder.py, one process per camera or microphone, so a slow encoder never stalls another stream.
The clock is CLOCK_MONOTONIC (time.monotonic), the same in every process: the parent sets the start `t0`
and later the stop time in shared memory; the worker reports live counters and a final summary.

Virtual (lavfi) sources are paced on their own timestamps: unit k is released at t0 + its media time, so
a take of D seconds holds exactly D x rate frames. A unit that comes more than the device buffer late is
dropped and counted (as a camera's driver would), never written twice.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import time
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from capture.record import slots
from capture.record.slots import DROPPED, FRAMES, LATE_S, PEAK, RMS, STATE, FrameSlot

DEVICE_BUFFER_S = 1.0   # how late a unit may be before the "device" drops it
DISK_FULL = {errno.ENOSPC, errno.EDQUOT, errno.EFBIG}


class DiskFull(Exception):
    """The disk (or the file-size limit) refused a write."""


def run_stream(job: dict[str, Any], ctr: Any, slot_bufs: Any, clock: Any, queue: Any) -> None:
    """Process entry: capture one stream per `job` until the stop time; never raises (reports instead)."""
    try:
        _run_stream(job, ctr, slot_bufs, clock, queue)
    except Exception as e:  # noqa: BLE001 - a bug still ends as one line in the parent
        ctr[STATE] = 4
        queue.put(("error", job["name"], f"{job['kind']} {job['name']}: internal error {type(e).__name__}: {e}"))


def _run_stream(job: dict[str, Any], ctr: Any, slot_bufs: Any, clock: Any, queue: Any) -> None:
    """The worker's body (run_stream reports what it raises)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it stops the take cleanly
    _raise_priority(int(job.get("nice", -10)), bool(job.get("realtime", True)))
    from capture.record.devices import open_device, parse_device
    from geometry.errors import InputError

    cpu0 = time.process_time()
    name = job["name"]
    ctr[STATE] = 0
    try:
        spec = parse_device(job["device"])
        container = open_device(spec, f"{job['kind']} {name}")
        streams = container.streams.video if job["kind"] == "camera" else container.streams.audio
        if not streams:
            raise InputError(f"{job['kind']} {name}: device {job['device']!r} gives no "
                             f"{'video' if job['kind'] == 'camera' else 'audio'} stream")
    except InputError as e:
        ctr[STATE] = 4
        queue.put(("error", name, str(e)))
        return
    stream = streams[0]
    slot = FrameSlot(buffers=slot_bufs) if slot_bufs else None
    cap = (_VideoCapture if job["kind"] == "camera" else _AudioCapture)(job, stream, spec.virtual, ctr, slot)
    ctr[STATE] = 1
    queue.put(("ready", name, cap.describe()))
    while clock[0] <= 0 and clock[1] > 1e17:
        time.sleep(0.002)
    if clock[0] <= 0:  # stopped before it started
        cap.close()
        container.close()
        queue.put(("done", name, {**cap.summary(), "error": "aborted before the start"}))
        return
    ctr[STATE] = 2
    summary = cap.run(container, clock)
    container.close()
    summary["cpu_s"] = time.process_time() - cpu0
    ctr[STATE] = 3 if not summary.get("error") else 4
    queue.put(("done", name, summary))


def _raise_priority(nice: int, realtime: bool) -> None:
    """Ask for capture priority where allowed (as audio/video capture software does): round-robin real-time
    scheduling at a low priority (the stream sleeps between units, so it never holds a core for long), else
    a negative nice value; without the right to either, carry on as is."""
    if realtime and hasattr(os, "sched_setscheduler"):
        try:
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(5))
            return
        except (OSError, PermissionError):
            pass
    if nice < 0:
        with contextlib.suppress(OSError):
            os.setpriority(os.PRIO_PROCESS, 0, nice)


class _Capture:
    """What video and audio capture share: pacing, start/stop on the take clock, the summary."""

    unit = "frame"

    def __init__(self, job: dict[str, Any], stream: Any, virtual: bool, ctr: Any, slot: FrameSlot | None) -> None:
        self.job, self.stream, self.virtual, self.ctr, self.slot = job, stream, virtual, ctr, slot
        self.folder = Path(job["folder"])
        self.first_pts_s: float | None = None
        self.first_capture_s: float | None = None
        self.last_capture_s = 0.0
        self.written = 0
        self.dropped = 0
        self.max_late_s = 0.0
        self.error = ""
        self.ended_early = ""
        self.parent_pid = int(job.get("parent_pid", os.getppid()))

    def describe(self) -> dict[str, Any]:
        """What the device gives (codec, size, rate)."""
        cc = self.stream.codec_context
        if self.stream.type == "video":
            return {"codec": cc.name, "width": cc.width, "height": cc.height, "rate": str(self.stream.average_rate)}
        return {"codec": cc.name, "rate": str(cc.sample_rate), "channels": cc.channels}

    def _when(self, pts_s: float | None, t0: float) -> tuple[float, float, float]:
        """(media_s, capture_s, late_s) of a unit: virtual ones are released at t0 + media time."""
        now = time.monotonic()
        if pts_s is None:
            pts_s = now - t0
        if self.first_pts_s is None:
            self.first_pts_s = pts_s
        media_s = pts_s - self.first_pts_s
        if not self.virtual:
            return media_s, now, 0.0
        due = t0 + media_s
        if due > now:
            time.sleep(due - now)
            return media_s, due, 0.0
        return media_s, now, now - due

    def run(self, container: Any, clock: Any) -> dict[str, Any]:
        """Demux until the stop time, the device's end, a device error or a full disk."""
        import av

        t0 = clock[0]
        try:
            for packet in container.demux(self.stream):
                if packet.size == 0 and packet.pts is None:
                    continue
                pts_s = float(packet.pts * packet.time_base) if packet.pts is not None else None
                media_s, cap_s, late_s = self._when(pts_s, t0)
                if not self.virtual and cap_s < t0:
                    self.first_pts_s = None  # before the take's start: not kept
                    continue
                start = (t0 + media_s) if self.virtual else cap_s
                if start >= clock[1]:
                    break
                if os.getppid() != self.parent_pid:  # the recording process died: close the files cleanly
                    self.error = "the recording process died; the stream was closed"
                    break
                if late_s > DEVICE_BUFFER_S:
                    self.dropped += 1
                    self.ctr[DROPPED] = self.dropped
                    continue
                self.max_late_s = max(self.max_late_s, late_s)
                self.ctr[LATE_S] = late_s
                if self.first_capture_s is None:
                    self.first_capture_s = cap_s
                self.last_capture_s = cap_s
                self.handle(packet, media_s, cap_s, clock[1] - start)
            else:
                self.ended_early = "the device stopped sending"
        except DiskFull as e:
            self.error = f"disk full ({e}): stopped; everything written so far is kept"
        except av.error.FFmpegError as e:
            self.ended_early = f"the device failed ({e})"
        except OSError as e:
            if e.errno in DISK_FULL:
                self.error = f"disk full ({e.strerror}): stopped; everything written so far is kept"
            else:
                self.ended_early = f"the device failed ({e})"
        finally:
            try:
                self.close()
            except (OSError, av.error.FFmpegError) as e:
                self.error = self.error or f"closing the file failed ({e})"
        if self.ended_early and self.last_capture_s >= clock[1] - 0.1:
            self.ended_early = ""  # it ended because the take ended
        return self.summary()

    def summary(self) -> dict[str, Any]:
        """Counts, measured rate, bytes and problems of the finished stream."""
        span = self.last_capture_s - (self.first_capture_s or 0.0)
        return {"written": self.written, "dropped": self.dropped, "first_capture_s": self.first_capture_s,
                "last_capture_s": self.last_capture_s, "span_s": span, "max_late_s": self.max_late_s,
                "error": self.error, "ended_early": self.ended_early, "bytes": self.size()}

    def handle(self, packet: Any, media_s: float, cap_s: float, left_s: float) -> None:  # pragma: no cover
        raise NotImplementedError

    def close(self) -> None:
        """Close the stream's media file (`sink`) and its timestamp log (`times`)."""
        try:
            self.sink.close()
        finally:
            self.times.close()

    def size(self) -> int:
        """Bytes of the stream's media file."""
        return self.sink.size()


def _guard_disk(fn):
    """Turn a refused write (ENOSPC, EDQUOT, EFBIG) into DiskFull."""
    def wrapped(*a, **k):
        try:
            return fn(*a, **k)
        except OSError as e:
            if e.errno in DISK_FULL:
                raise DiskFull(e.strerror) from None
            raise
    return wrapped


class _VideoCapture(_Capture):
    """A camera: frames placed on the take's frame grid, passed through or encoded, previews every 1/10 s."""

    def __init__(self, *a: Any) -> None:
        super().__init__(*a)
        from capture.record.sinks import PASSTHROUGH, TimestampLog, VideoSink

        self.fps = Fraction(self.job["fps"])
        cc = self.stream.codec_context
        keep = self.job.get("passthrough", True) and cc.name in PASSTHROUGH
        self.sink = VideoSink(self.folder / f"{self.job['name']}.mkv", self.fps, codec=self.job["codec"],
                              crf=int(self.job.get("crf", 18)), template=self.stream if keep else None,
                              width=cc.width, height=cc.height)
        self.times = TimestampLog(self.folder / f"{self.job['name']}.times.csv",
                                  f"camera {self.job['name']} device {self.job['device']} fps {self.fps}")
        self.last_index = -1
        self.gaps: list[list[int]] = []
        self.preview_every = max(1, round(float(self.fps) / float(self.job.get("preview_hz", 10))))

    @_guard_disk
    def handle(self, packet: Any, media_s: float, cap_s: float, left_s: float) -> None:
        """Write one device packet (its frames) at its grid position."""
        index = int(round(media_s * float(self.fps)))
        if index <= self.last_index:
            index = self.last_index + 1
        if index > self.last_index + 1:
            self.gaps.append([self.last_index + 1, index])
            self.dropped += index - self.last_index - 1
            self.ctr[DROPPED] = self.dropped
        if self.sink.passthrough:
            frames = packet.decode() if self.slot is not None and index % self.preview_every == 0 else []
            self.sink.write_packet(packet, index)
        else:
            frames = packet.decode()
            for fr in frames:
                self.sink.write_frame(fr, index)
        if self.slot is not None and index % self.preview_every == 0:
            for fr in frames[:1]:
                self.slot.put(fr.reformat(width=slots.PREVIEW_W, height=slots.PREVIEW_H,
                                          format="rgb24").to_ndarray())
        self.times.add(index, media_s, cap_s)
        self.last_index = index
        self.written += 1
        self.ctr[FRAMES] = self.written
        self.ctr[slots.SEQ] += 1

    def summary(self) -> dict[str, Any]:
        """The common summary plus the grid gaps."""
        return {**super().summary(), "gaps": self.gaps, "frames": self.last_index + 1}


class _AudioCapture(_Capture):
    """A microphone: blocks as 16-bit mono WAV at the device's rate, cut at the stop time to the sample."""

    unit = "block"

    def __init__(self, *a: Any) -> None:
        super().__init__(*a)
        import av

        from capture.record.sinks import TimestampLog, WavSink

        self.rate_hz = int(self.stream.codec_context.sample_rate)
        self.resampler = av.AudioResampler(format="s16", layout="mono", rate=self.rate_hz)
        self.sink = WavSink(self.folder / f"{self.job['name']}.wav", self.rate_hz)
        self.times = TimestampLog(self.folder / f"{self.job['name']}.times.csv",
                                  f"audio {self.job['name']} device {self.job['device']} rate {self.rate_hz}")

    @_guard_disk
    def handle(self, packet: Any, media_s: float, cap_s: float, left_s: float) -> None:
        """Decode one packet, meter its level, write it (only the samples before the stop time)."""
        for fr in packet.decode():
            for out in self.resampler.resample(fr):
                pcm = out.to_ndarray().reshape(-1)
                keep = int(round(left_s * self.rate_hz)) if math.isfinite(left_s) else pcm.size
                pcm = pcm[:max(0, keep)]
                if not pcm.size:
                    continue
                self._meter(pcm)
                self.times.add(self.sink.samples, media_s, cap_s)
                self.sink.write(pcm)
                left_s -= pcm.size / self.rate_hz
        self.written = self.sink.samples
        self.ctr[FRAMES] = self.written

    def _meter(self, pcm: np.ndarray) -> None:
        """Peak and RMS (dBFS-ready, 0..1) of the block; count clipped blocks."""
        x = np.abs(pcm.astype(np.float32)) / 32768.0
        self.ctr[PEAK] = float(x.max())
        self.ctr[RMS] = float(np.sqrt(np.mean(x * x)))
        if x.max() >= 0.999:
            self.ctr[slots.CLIPPED] += 1
        self.ctr[slots.SEQ] += 1

    def summary(self) -> dict[str, Any]:
        """The common summary plus samples, rate and seconds."""
        return {**super().summary(), "samples": self.sink.samples, "rate_hz": self.rate_hz,
                "seconds": self.sink.samples / self.rate_hz}
