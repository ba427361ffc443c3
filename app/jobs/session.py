"""A scripted session: the prompter steps through a script while the take records; lines become utterances.

`Prompter` is the state machine the operator drives (begin, next, retake, skip, finish); each action is
logged against the capture clock in the take's prompt log (capture/record/script.py). `SessionRun` ties
it to a recording (`app.jobs.record.Capture`) and, at the end, writes the take's utterances (speaker,
text, style, vignette as scene, in/out at each line's last attempt), so `align` needs no hand-made TextGrid.

Without devices (external recorders, the thesis' case) the clock is the wall clock plus an offset typed
in by hand, each event also carries its time-of-day timecode, and `rows_from_timecode_log` later cuts an
imported take's utterances from that log by the take's start timecode.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any, ClassVar

from app.jobs.base import JobContext
from app.jobs.stage import StageResult, StageSettings, read_record, save_record
from capture.project import Project
from capture.record.script import ScriptLine, read_log, read_script, utterance_rows
from geometry.errors import InputError

LOG = "prompts.jsonl"


class Prompter:
    """Which line is up, and the log of every prompter action against `clock()` (take seconds)."""

    def __init__(self, lines: list[ScriptLine], clock: Callable[[], float], log_path: Path,
                 timecode: Callable[[], tuple[float, str]] | None = None) -> None:
        self.lines, self.clock, self.timecode = lines, clock, timecode
        self.log_path = Path(log_path)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.log_path, "a", encoding="utf-8")  # noqa: SIM115 - appended to for the session
        self.index = -1
        self.active = False
        self.events: list[dict[str, Any]] = []

    @property
    def current(self) -> ScriptLine | None:
        """The line on the prompter (None before the start and after the last)."""
        return self.lines[self.index] if 0 <= self.index < len(self.lines) else None

    @property
    def done(self) -> bool:
        """Whether every line has been read or skipped."""
        return self.index >= len(self.lines)

    def _log(self, event: str) -> dict[str, Any]:
        """Append one event for the current line (flushed at once: a crash loses nothing logged)."""
        line = self.current
        ev = {"event": event, "line": self.index, "t_s": self.clock(), "monotonic_s": time.monotonic(),
              **(line.to_dict() if line else {})}
        if self.timecode is not None:
            ev["tc_s"], ev["timecode"] = self.timecode()
        self.events.append(ev)
        self._fh.write(json.dumps(ev) + "\n")
        self._fh.flush()
        return ev

    def _show(self, index: int) -> None:
        """Put line `index` up and log its start."""
        self.index = index
        self.active = self.current is not None
        if self.active:
            self._log("start")

    def begin(self) -> None:
        """Show the first line."""
        if self.index < 0:
            self._show(0)

    def next(self) -> None:
        """The current line is done: log its end and show the next."""
        if self.active:
            self._log("end")
        self._show(self.index + 1)

    def retake(self) -> None:
        """Read the current line again: its open attempt is discarded and a new one starts now."""
        if self.active:
            self._log("retake")
            self._log("start")
        elif self.index > 0 and self.done:  # after the last line: take that one again
            self._show(len(self.lines) - 1)

    def skip(self) -> None:
        """Leave the current line out (no utterance) and show the next."""
        if self.active:
            self._log("skip")
        self._show(self.index + 1)

    def finish(self) -> None:
        """End the session: a line still up ends now."""
        if self.active:
            self._log("end")
            self.active = False
        self._fh.close()


@dataclass
class Settings(StageSettings):
    """A session: the script, the take, its devices (as `record`), the recording codec; or no devices
    (`no_devices`) with the timecode read from LTC on the audio input `ltc` (e.g. alsa:hw:1), else the wall
    clock plus `timecode_offset_s`."""

    TABLE: ClassVar[str] = "session"
    script: str = ""
    take: str = ""
    cameras: dict[str, str] = field(default_factory=dict)
    audio: dict[str, str] = field(default_factory=dict)
    codec: str = "h264"
    crf: int = 18
    no_devices: bool = False
    timecode_offset_s: float = 0.0
    ltc: str = ""
    replace: bool = False


@dataclass
class Result(StageResult):
    """What a session produced: the take, its prompt log, the utterances written, lines read / skipped."""

    take: str = ""
    log: str = ""
    utterances: int = 0
    lines_read: int = 0
    lines_skipped: int = 0
    recording: dict[str, Any] = field(default_factory=dict)


class SessionRun:
    """One session in progress: recording (or a timecode clock) plus the prompter."""

    def __init__(self, project: Project, settings: Settings) -> None:
        from app.jobs import record

        self.project, self.settings = project, settings
        subjects = [s.name for s in project.config.rig.subjects]
        if not settings.script and settings.no_devices:
            raise InputError("a session without devices needs a script", hint="give the script's .csv or .toml")
        self.lines = read_script(settings.script, subjects) if settings.script else []  # none: just record
        self.fps = Fraction(project.config.rig.frame_rate)
        self.capture: record.Capture | None = None
        if not settings.no_devices:
            rst = record.Settings.for_project(project, take=settings.take, cameras=settings.cameras,
                                              audio=settings.audio, codec=settings.codec, crf=settings.crf,
                                              replace=settings.replace)
            self.capture = record.Capture(project, rst)
        self.prompter: Prompter | None = None
        self.ltc: Any = None

    @property
    def log_path(self) -> Path:
        """Where the prompt log goes: the take's folder, or media/sessions/ without devices."""
        media = self.project.root / "media"
        return media / self.settings.take / LOG if self.capture else media / "sessions" / f"{self.settings.take}.{LOG}"

    def start(self) -> None:
        """Open the devices, start the take, show the first line."""
        if self.capture is not None:
            self.capture.open()
            self.capture.start()
            clock, tc = self.capture.now_s, None
            while clock() < 0:
                time.sleep(0.005)  # the take starts a moment after start(): the first line starts on it
        else:
            from capture.project_schema import check_name

            check_name("take", self.settings.take)
            if self.log_path.exists() and not self.settings.replace:
                raise InputError("a prompt log for this take exists", path=self.log_path,
                                 hint="pass --replace, or choose another take name")
            self.log_path.unlink(missing_ok=True)
            t0 = time.monotonic()
            clock, tc = (lambda: time.monotonic() - t0), self._wall_timecode
            if self.settings.ltc:
                from capture.record.ltc import LtcClock

                self.ltc = LtcClock(self.settings.ltc, float(self.fps))
                tc = self.ltc.now
        self.prompter = Prompter(self.lines, clock, self.log_path, tc)
        self.prompter.begin()

    def _wall_timecode(self) -> tuple[float, str]:
        """(seconds of the day, HH:MM:SS:FF) of the wall clock plus the typed-in offset."""
        from capture.timecode import from_frames

        lt = time.localtime()
        sod = lt.tm_hour * 3600 + lt.tm_min * 60 + lt.tm_sec + (time.time() % 1.0) + self.settings.timecode_offset_s
        return sod, from_frames(int(sod * float(self.fps)), self.fps, drop_frame=False)

    def finish(self) -> Result:
        """End the last line, stop the take, write the utterances; returns the session's result."""
        from capture.utterance_import import import_rows

        self.prompter.finish()
        if self.ltc is not None:
            self.ltc.close()
        events = read_log(self.log_path)
        read = len({e["line"] for e in events if e["event"] == "end"})
        skipped = len({e["line"] for e in events if e["event"] == "skip"})
        rec: dict[str, Any] = {}
        n = 0
        if self.capture is not None:
            self.capture.stop()
            res = self.capture.finish()
            rec = res.to_json()
            rows = [r for r in utterance_rows(events, self.settings.take, float(self.fps))
                    if r["end_frame"] <= res.frames]
            if rows:
                written = import_rows(self.project, rows, replace=True)
                n = len(written)
                write_line_clips(self.project, self.settings.take, written)
        out = Result(take=self.settings.take, log=self.project.relative(self.log_path), utterances=n,
                     lines_read=read, lines_skipped=skipped, recording=rec)
        return save_record(self.project, "session", out)


def write_line_clips(project: Project, take: str, rows: list[dict[str, Any]]) -> list[Path]:
    """Each utterance's speech as media/<take>/lines/<id>.wav (the speaker's microphone, cut at its in/out
    points) beside <id>.lab (its text): what `headpose align CLIP.wav CLIP.lab` reads."""
    import soundfile as sf

    tk = project.take(take)
    out_dir = project.root / "media" / take / "lines"
    out = []
    for r in rows:
        ref = tk.audio.get(r["subject"])
        if ref is None:
            continue
        path = project.resolve(ref.path)
        rate = sf.info(str(path)).samplerate
        a = max(0, int(round((r["start_s"] - ref.start_s(project.config.rig.frame_rate)) * rate)))
        b = max(a, int(round((r["end_s"] - ref.start_s(project.config.rig.frame_rate)) * rate)))
        clip, _ = sf.read(str(path), start=a, stop=b, dtype="int16")
        out_dir.mkdir(parents=True, exist_ok=True)
        sf.write(str(out_dir / f"{r['id']}.wav"), clip, rate, subtype="PCM_16")
        (out_dir / f"{r['id']}.lab").write_text(r["transcript"] + "\n", encoding="utf-8")
        out.append(out_dir / f"{r['id']}.wav")
    return out


def rows_from_timecode_log(project: Project, log: str | Path, take: str) -> list[dict[str, Any]]:
    """Utterance rows for an imported take from a no-device session's log, placed by the take's start timecode."""
    from capture.timecode import to_frames

    tk = project.take(take)
    fps = Fraction(project.config.rig.frame_rate)
    starts = [r.start_timecode for r in tk.cameras.values() if r.start_timecode]
    if not starts:
        raise InputError(f"take {take} has no start timecode to place the prompt log against",
                         hint="import the take's camera files with their timecode")
    ref = min(to_frames(tc, fps) - r.offset_frames for tc, r in
              ((r.start_timecode, r) for r in tk.cameras.values() if r.start_timecode)) / float(fps)
    return utterance_rows(read_log(log), take, float(fps), offset_s=-ref, key="tc_s")


def run(ctx: JobContext, project: Project, settings: Settings | None = None,
        actions: Iterable[str] | None = None) -> Result:
    """The stage contract: run the session, the operator's actions read from `actions` (next / retake /
    skip / stop, one per item; the terminal's lines by default)."""
    import sys

    st = settings if settings is not None else Settings.for_project(project)
    sess = SessionRun(project, st)
    sess.start()
    p = sess.prompter
    if actions is None and sys.stdin.isatty():
        import termios

        termios.tcflush(sys.stdin, termios.TCIFLUSH)  # keys pressed while the devices opened are not actions
    show = (lambda: None) if actions is not None else (lambda: _show_line(p))
    show()
    try:
        for raw in actions if actions is not None else sys.stdin:
            word = raw.strip().lower()
            if word in ("q", "stop", "quit"):
                break
            {"r": p.retake, "retake": p.retake, "s": p.skip, "skip": p.skip}.get(word, p.next)()
            ctx.report(min(p.index, len(p.lines)) / len(p.lines), f"line {p.index + 1} of {len(p.lines)}")
            if p.done:
                break
            show()
    except KeyboardInterrupt:
        pass
    return sess.finish()


def _show_line(p: Prompter) -> None:
    """The terminal prompter: the current line and the keys."""
    line = p.current
    if line is not None:
        print(f"\n[{p.index + 1}/{len(p.lines)}] {line.speaker} ({line.style or 'any style'}), {line.vignette}:\n"
              f"    {line.text}\n  Enter: next   r: retake   s: skip   q: stop", flush=True)


def load(project: Project) -> Result | None:
    """The last session's result (None when no session ran)."""
    return read_record(project, "session", Result)
