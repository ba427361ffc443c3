"""A take's recording: one capture process per stream, all on one CLOCK_MONOTONIC start and stop.

    rec = Recorder(folder, {"cam1": "lavfi:testsrc2=..."}, {"S1": "lavfi:sine=..."}, fps=30)
    rec.open()          # every device opened (one line naming the first that is missing or busy)
    rec.start()         # t0 set a moment ahead; every stream keeps units from t0 on
    rec.now_s()         # seconds on the take clock (what the prompter logs against)
    rec.stop(); summary = rec.wait()

`preview(name)` and `levels(name)` read the latest frame / audio level without ever blocking a stream.
A manifest (recording.json) is written before the start, so a recording cut short by kill -9 can be
turned into a take later (take.py `recover`).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import queue as queue_mod
import time
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from capture.rates import NTSC_DENOMINATOR
from capture.record import slots
from capture.record.slots import FrameSlot
from geometry.errors import InputError

START_LEAD_S = 0.3
OPEN_TIMEOUT_S = 60.0
NEVER = 1e18
MANIFEST = "recording.json"


class Recorder:
    """The streams of one take, each in its own process."""

    def __init__(self, folder: Path, cameras: dict[str, str], audio: dict[str, str], *, fps: Fraction | float,
                 codec: str = "h264", crf: int = 18, passthrough: bool = True, preview_hz: float = 10.0) -> None:
        self.folder = Path(folder)
        self.cameras, self.audio = dict(cameras), dict(audio)
        self.fps = Fraction(fps).limit_denominator(NTSC_DENOMINATOR)
        self.settings = {"codec": codec, "crf": int(crf), "passthrough": bool(passthrough), "preview_hz": preview_hz}
        self._ctx = mp.get_context("spawn")
        self.clock = self._ctx.RawArray("d", 2)
        self.clock[1] = NEVER
        self.queue = self._ctx.Queue()
        self.procs: dict[str, Any] = {}
        self.counters: dict[str, Any] = {}
        self.slots: dict[str, FrameSlot] = {}
        self.devices: dict[str, dict] = {}
        self.summaries: dict[str, dict] = {}
        self.failures: list[str] = []
        self.t0 = 0.0
        self.stopped_at = 0.0

    # -- lifecycle -------------------------------------------------------------------------------
    def jobs(self) -> list[dict[str, Any]]:
        """One job per stream (what its process is told)."""
        out = [{"name": n, "kind": "camera", "device": d} for n, d in self.cameras.items()]
        out += [{"name": n, "kind": "microphone", "device": d} for n, d in self.audio.items()]
        for j in out:
            j.update(folder=str(self.folder), fps=str(self.fps), parent_pid=os.getpid(), **self.settings)
        return out

    def open(self) -> None:
        """Start every stream's process and wait until each has opened its device (InputError otherwise)."""
        from capture.record.worker import run_stream

        self.folder.mkdir(parents=True, exist_ok=True)
        for job in self.jobs():
            ctr = slots.counters(self._ctx)
            slot = FrameSlot(self._ctx) if job["kind"] == "camera" else None
            p = self._ctx.Process(target=run_stream, name=f"capture-{job['name']}", daemon=True,
                                  args=(job, ctr, slot.buffers if slot else None, self.clock, self.queue))
            p.start()
            self.procs[job["name"]], self.counters[job["name"]] = p, ctr
            if slot:
                self.slots[job["name"]] = slot
        deadline = time.monotonic() + OPEN_TIMEOUT_S
        while len(self.devices) + len(self.failures) < len(self.procs):
            msg = self._next(min(deadline, time.monotonic() + 0.5))
            dead = [n for n, p in self.procs.items() if not p.is_alive() and n not in self.devices]
            if msg is None and (dead or time.monotonic() >= deadline):
                while self._next(time.monotonic() + 0.1) is not None:
                    pass
                if len(self.devices) + len(self.failures) < len(self.procs):
                    late = dead or [n for n in self.procs if n not in self.devices]
                    self.failures.append(f"the capture process of {late[0]} "
                                         f"{'ended' if dead else 'did not open its device within a minute'}")
                break
        if self.failures:
            self.abort()
            raise InputError(self.failures[0])

    def _next(self, deadline: float) -> tuple | None:
        """The next message from a stream (None at the deadline), filed where it belongs."""
        try:
            msg = self.queue.get(timeout=max(0.01, deadline - time.monotonic()))
        except queue_mod.Empty:
            return None
        kind, name, body = msg
        if kind == "ready":
            self.devices[name] = body
        elif kind == "error":
            self.failures.append(body)
        elif kind == "done":
            self.summaries[name] = body
        return msg

    def start(self) -> float:
        """Set the take's start a moment ahead (every stream keeps units from then on); returns t0."""
        self.t0 = time.monotonic() + START_LEAD_S
        self._write_manifest()
        self.clock[0] = self.t0
        return self.t0

    def stop_at(self, when: float) -> None:
        """Set the take's end (CLOCK_MONOTONIC seconds); units from then on are not kept."""
        self.stopped_at = when
        self.clock[1] = when

    def stop(self) -> None:
        """End the take now (never later than an end already set)."""
        self.stop_at(min(max(time.monotonic(), self.t0), self.clock[1]))

    def abort(self) -> None:
        """Stop every process without a take (after a failed open)."""
        self.clock[1] = 0.0
        for p in self.procs.values():
            p.join(timeout=5)
            if p.is_alive():
                p.kill()

    def wait(self, timeout_s: float = 30.0) -> dict[str, dict]:
        """Wait for every stream's summary after the stop; a process that died is reported as failed."""
        deadline = time.monotonic() + max(timeout_s, self.stopped_at - time.monotonic() + timeout_s)
        while len(self.summaries) < len(self.procs):
            if self._next(min(deadline, time.monotonic() + 0.5)) is None:
                dead = [n for n, p in self.procs.items() if not p.is_alive() and n not in self.summaries]
                if time.monotonic() >= deadline or dead:
                    time.sleep(0.2)
                    while self._next(time.monotonic() + 0.05) is not None:
                        pass
                    for n in dead if time.monotonic() < deadline else self.procs:
                        self.summaries.setdefault(n, {"error": "the capture process died", "written": 0,
                                                      "dropped": 0, "bytes": 0})
        for p in self.procs.values():
            p.join(timeout=5)
        self._write_manifest()
        return self.summaries

    def ended(self) -> bool:
        """Whether every stream has finished (after a stop, a device end or a fault)."""
        while self._next(time.monotonic()) is not None:
            pass
        return len(self.summaries) >= len(self.procs)

    # -- live view -------------------------------------------------------------------------------
    def now_s(self) -> float:
        """Seconds since the take's start on the capture clock."""
        return time.monotonic() - self.t0

    def preview(self, name: str, last_seq: int = -1) -> tuple[np.ndarray | None, int]:
        """The camera's latest preview frame (RGB, 120 x 160) if newer than `last_seq`."""
        return self.slots[name].get(last_seq)

    def live(self, name: str) -> dict[str, Any]:
        """A stream's live counters: written, dropped, peak, rms, clipped, late_s, state."""
        c = self.counters[name]
        while self._next(time.monotonic()) is not None:
            pass
        return {"written": int(c[slots.FRAMES]), "dropped": int(c[slots.DROPPED]), "peak": float(c[slots.PEAK]),
                "rms": float(c[slots.RMS]), "clipped": int(c[slots.CLIPPED]), "late_s": float(c[slots.LATE_S]),
                "state": slots.STATES.get(int(c[slots.STATE]), "?"), "ended": name in self.summaries,
                "problem": (self.summaries.get(name) or {}).get("error")
                or (self.summaries.get(name) or {}).get("ended_early", "")}

    def _write_manifest(self) -> None:
        """recording.json: streams, devices, settings, the clock and (once known) each stream's summary."""
        doc = {"t0_monotonic_s": self.t0, "stop_monotonic_s": self.stopped_at or None, "fps": str(self.fps),
               "cameras": self.cameras, "audio": self.audio, "settings": self.settings, "devices": self.devices,
               "summaries": self.summaries, "wall_start": time.time() - (time.monotonic() - self.t0)}
        tmp = self.folder / f".{MANIFEST}.tmp"
        tmp.write_text(json.dumps(doc, indent=1), encoding="utf-8")
        tmp.replace(self.folder / MANIFEST)
