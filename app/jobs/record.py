"""Live recording as a stage-like job: every camera and microphone of a take, captured into the project.

`Capture` is the running recording (the Capture page and the session drive it: open, start, live
counters and previews, stop, finish); `run(ctx, project, settings)` records for a fixed duration (the CLI).
The project's lock is held from open to finish and refused at once when another writer holds it, so two
recordings never go into one project. A recording whose process was killed is made a take by `recover`.
"""

from __future__ import annotations

import contextlib
import json
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

from app.jobs.base import Cancelled, JobContext
from app.jobs.stage import StageResult, StageSettings, read_record, save_record
from capture.lock import project_lock
from capture.project import Project
from capture.project_schema import check_name
from geometry.errors import InputError

CODECS = ("h264", "ffv1", "mjpeg", "rawvideo")


@dataclass
class Settings(StageSettings):
    """One recording: take name, {camera: device}, {subject: device}, duration (0: until stopped), the codec
    for uncompressed device frames (h264 at `crf`, ffv1, mjpeg or rawvideo; compressed device frames are
    stored as they come when `passthrough`), whether the sync is checked by a clap in the first seconds, and
    whether an existing take of that name is replaced; project.toml [stages.record] may set the codec, crf,
    passthrough, preview_hz and clap_check."""

    TABLE: ClassVar[str] = "record"
    take: str = ""
    cameras: dict[str, str] = field(default_factory=dict)
    audio: dict[str, str] = field(default_factory=dict)
    duration_s: float = 0.0
    codec: str = "h264"
    crf: int = 18
    passthrough: bool = True
    preview_hz: float = 10.0
    clap_check: bool = True
    replace: bool = False
    scene: str = ""


@dataclass
class Result(StageResult):
    """What a recording produced: per-stream counts, measured rates and sync residuals, the disk rate."""

    take: str = ""
    folder: str = ""
    duration_s: float = 0.0
    frames: int = 0
    cameras: dict[str, dict] = field(default_factory=dict)
    audio: dict[str, dict] = field(default_factory=dict)
    disk_mb_per_s: float = 0.0
    warnings: list[str] = field(default_factory=list)


class Capture:
    """A recording in progress, holding the project lock (open -> start -> stop -> finish)."""

    def __init__(self, project: Project, settings: Settings) -> None:
        from capture.record.recorder import Recorder

        check(project, settings)
        self.project, self.settings = project, settings
        self.folder = project.root / "media" / settings.take
        self._lock = contextlib.ExitStack()
        self.recorder = Recorder(self.folder, settings.cameras, settings.audio, fps=project.config.rig.frame_rate,
                                 codec=settings.codec, crf=settings.crf, passthrough=settings.passthrough,
                                 preview_hz=settings.preview_hz)
        self.started = False

    def open(self) -> None:
        """Take the lock (refused at once if another writer holds it), clear the take's folder, open devices."""
        self._lock.enter_context(project_lock(self.project.root, f"record {self.settings.take}", timeout_s=0.0))
        try:
            _clear_folder(self.project, self.folder, self.settings.replace)
            self.recorder.open()
        except BaseException:
            with contextlib.suppress(OSError):
                for p in self.folder.glob("*"):   # what the streams made before one failed to open
                    p.unlink()
                self.folder.rmdir()
            self._lock.close()
            raise

    def start(self) -> float:
        """Start the take; returns t0 (CLOCK_MONOTONIC s)."""
        self.started = True
        t0 = self.recorder.start()
        if self.settings.duration_s > 0:
            self.recorder.stop_at(t0 + self.settings.duration_s)
        return t0

    def now_s(self) -> float:
        """Seconds on the take clock."""
        return self.recorder.now_s()

    def stop(self) -> None:
        """End the take now (units after this instant are not kept)."""
        self.recorder.stop()

    def faults(self) -> list[str]:
        """Streams that stopped before the take's end, with why (a disk-full error stops the take)."""
        out = []
        for name in self.recorder.procs:
            live = self.recorder.live(name)
            if live["problem"]:
                out.append(f"{name}: {live['problem']}")
        return out

    def finish(self, ctx: JobContext | None = None) -> Result:
        """Wait for every stream, register the take, save the record, release the lock."""
        from capture.record.take import register

        try:
            summaries = self.recorder.wait()
            take, sync = register(self.project, self.settings.take, self.folder, replace=self.settings.replace,
                                  scene=self.settings.scene, clap=self.settings.clap_check)
            res = _result(self.project, self.settings, take, summaries, sync, self.recorder)
            return save_record(self.project, "record", res)
        finally:
            self._lock.close()

    def abandon(self) -> None:
        """Stop without registering a take (the files stay in the take's folder), release the lock."""
        try:
            self.recorder.stop()
            self.recorder.wait(timeout_s=10)
        finally:
            self._lock.close()


def check(project: Project, st: Settings) -> None:
    """Refuse unknown cameras / subjects, bad names, a bad codec, or an existing take without replace."""
    check_name("take", st.take)
    if not st.cameras and not st.audio:
        raise InputError("a recording needs at least one --camera NAME=DEVICE or --audio SUBJECT=DEVICE")
    for cam in st.cameras:
        project.config.rig.camera(cam)
    subjects = {s.name for s in project.config.rig.subjects}
    for subj in st.audio:
        if subj not in subjects:
            raise InputError(f"audio given for unknown subject {subj!r}", hint=f"subjects are {sorted(subjects)}")
    from capture.record.devices import check_device, parse_device

    for kind, table in (("camera", st.cameras), ("microphone", st.audio)):
        for name, dev in table.items():
            check_device(parse_device(dev), f"{kind} {name}")
    if st.codec not in CODECS:
        raise InputError(f"unknown codec {st.codec!r}", hint=f"use one of {', '.join(CODECS)}")
    if st.take in project.config.takes and not st.replace:
        raise InputError(f"take {st.take!r} already exists", path=project.root / "project.toml",
                         hint="pass --replace to record it again, or choose another take name")


def _clear_folder(project: Project, folder: Path, replace: bool) -> None:
    """An empty media/<take>/ to record into; earlier files move to media/.replaced/ (never deleted)."""
    project.inside(folder)
    if folder.exists() and any(folder.iterdir()):
        if not replace:
            raise InputError("the take's media folder already holds files", path=folder,
                             hint="pass --replace (the old files move to media/.replaced/), or another take name")
        dest = folder.parent / ".replaced" / f"{folder.name}-{time.strftime('%Y%m%d-%H%M%S')}"
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(folder), str(dest))
    folder.mkdir(parents=True, exist_ok=True)


def _result(project: Project, st: Settings, take: Any, summaries: dict[str, dict], sync: dict[str, Any],
            rec: Any) -> Result:
    """Per-stream numbers: written, dropped, measured rate, bytes, sync residual; the disk rate."""
    dur = max(1e-9, (rec.stopped_at or time.monotonic()) - rec.t0)
    cams, mics, warnings = {}, {}, []
    total = 0
    for name in st.cameras:
        s = summaries.get(name, {})
        ref = take.cameras[name]
        n = int(ref.info["frames"])
        cams[name] = {"device": st.cameras[name], "frames": n, "written": int(s.get("written", 0)),
                      "dropped": int(s.get("dropped", 0)), "measured_fps": sync[name]["measured_rate"],
                      "bytes": int(s.get("bytes", 0)),
                      "gaps": ref.info.get("gaps", []), "cpu_s": s.get("cpu_s", 0.0), "sync": sync[name],
                      "codec": "passthrough" if rec.devices.get(name, {}).get("codec") in ("mjpeg", "h264", "hevc")
                      and st.passthrough else st.codec}
        total += int(s.get("bytes", 0))
    for name in st.audio:
        s = summaries.get(name, {})
        ref = take.audio[name]
        mics[name] = {"device": st.audio[name], "seconds": float(ref.info["duration_s"]),
                      "rate_hz": int(ref.info["rate"]), "dropped": int(s.get("dropped", 0)),
                      "measured_rate_hz": sync[name]["measured_rate"], "bytes": int(s.get("bytes", 0)),
                      "cpu_s": s.get("cpu_s", 0.0), "sync": sync[name]}
        total += int(s.get("bytes", 0))
    for name, s in summaries.items():
        for key in ("error", "ended_early"):
            if s.get(key):
                warnings.append(f"{name}: {s[key]}")
    return Result(take=st.take, folder=project.relative(rec.folder), duration_s=dur, frames=int(take.frames),
                  cameras=cams, audio=mics, disk_mb_per_s=total / dur / 1e6, warnings=warnings)


def run(ctx: JobContext, project: Project, settings: Settings | None = None) -> Result:
    """The stage contract: record the settings' take for `duration_s` (until cancelled when 0)."""
    st = settings if settings is not None else Settings.for_project(project)
    cap = Capture(project, st)
    ctx.report(0.0, f"opening {len(st.cameras)} cameras and {len(st.audio)} microphones")
    cap.open()
    try:
        cap.start()
        _follow(ctx, cap, st.duration_s)
    except (Cancelled, KeyboardInterrupt):
        cap.stop()
    except BaseException:
        cap.abandon()
        raise
    ctx.report(1.0, f"writing take {st.take}")
    return cap.finish(ctx)


def _follow(ctx: JobContext, cap: Capture, duration_s: float) -> None:
    """Report progress until every stream ended; a full disk stops the whole take."""
    while not cap.recorder.ended():
        time.sleep(0.25)
        t = max(0.0, cap.now_s())
        if any("disk full" in f for f in cap.faults()):
            cap.stop()
        frac = t / duration_s if duration_s > 0 else 0.0
        ctx.report(min(frac, 0.99), f"recording {t:5.1f} s" + ("" if duration_s > 0 else " (Ctrl-C stops)"))


def recover(project: Project, take: str, replace: bool = False) -> Result:
    """Make a take of a recording cut short (kill -9, power loss): whatever its files hold."""
    from capture.record.recorder import MANIFEST
    from capture.record.take import recover_manifest, register

    folder = project.root / "media" / take
    if not (folder / MANIFEST).exists():
        raise InputError(f"no recording of take {take!r} to recover", path=folder / MANIFEST)
    with project_lock(project.root, f"record --recover {take}", timeout_s=0.0):
        recover_manifest(folder)
        tk, sync = register(project, take, folder, replace=replace)
    man = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    cams = {c: {"frames": tk.cameras[c].info["frames"], "sync": sync[c]} for c in tk.cameras}
    mics = {s: {"seconds": tk.audio[s].info["duration_s"], "sync": sync[s]} for s in tk.audio}
    res = Result(take=take, folder=project.relative(folder), frames=tk.frames, cameras=cams, audio=mics,
                 duration_s=tk.frames / float(project.config.rig.frame_rate),
                 warnings=["recovered after an interrupted recording"] if man.get("recovered") else [])
    return save_record(project, "record", res)


def load(project: Project) -> Result | None:
    """The last recording's report (None when nothing was recorded)."""
    return read_record(project, "record", Result)
