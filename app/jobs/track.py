"""The tracking stage over a project: one task per (take, camera) stream, through one executor interface.

Workers open the video and the camera's AAM, track, and return arrays; only this process writes the store
(one transaction per finished stream, keeping any frame edited meanwhile), so a worker that dies loses only
its own stream. The demo's tracking step (app/demo/scoring/tracking.py) drives it on the synthetic project.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from app.jobs.base import JobContext
from app.jobs.stage import StageResult, StageSettings, read_record, save_record
from capture.rates import THESIS_FPS
from capture.store import STATUS, write_array
from geometry.errors import InputError
from geometry.smoothing import true_runs
from tracking import quality

STREAM_KEYS = ("landmarks", "fit_error", "status", "iterations", "point_source", "badness")
UNITS = {"landmarks": "px", "fit_error": "relative RMS residual", "status": "capture.store.STATUS code",
         "iterations": "count", "point_source": "capture.store.STATUS code", "badness": "1 = failure level"}


# The tracker's frame-count limits as durations (s): at the thesis rate they are today's 30, 3, 12 and 120 frames.
CADENCE_S = {"detect_every": 0.5, "detect_lost_every": 0.05, "lost_every_other": 0.2}
MAX_UNCERTAIN_RUN_S = quality.MAX_UNCERTAIN_RUN_S
# The landmark-jump limits as face fractions per second (today's 0.08 and 0.25 per frame at the thesis rate).
JUMP_PER_S = {k: getattr(quality.Thresholds, k) * THESIS_FPS.numerator / THESIS_FPS.denominator
              for k in ("jump_uncertain", "jump_failed")}


def track_options(fps: float, overwrite_edits: bool = False):
    """TrackOptions with the tracker's limits converted from seconds to frames at the rig's rate."""
    from tracking.quality import Thresholds
    from tracking.tracker import TrackOptions

    frames = {k: max(1, int(round(v * float(fps)))) for k, v in CADENCE_S.items()}
    th = Thresholds(max_uncertain_run=max(1, int(round(MAX_UNCERTAIN_RUN_S * float(fps)))),
                    **{k: v / float(fps) for k, v in JUMP_PER_S.items()})
    return TrackOptions(overwrite_edits=overwrite_edits, thresholds=th, **frames)


def open_video(path):
    """The reader tracking decodes with: the decoder's luma plane as it is (models and detector use grey only;
    no conversion pass over whole frames: the tracker maps the few pixels it fits, see `grey_levels`)."""
    from capture.media import VideoReader

    return VideoReader(path, pixel_format="luma")


def stream_worker_init() -> None:
    """Process-pool initializer: streams run in parallel, one per worker process, and OpenCV's images here are
    small, so its thread pool would only burn CPU time (set once per worker, never from a task or thread)."""
    import cv2

    from capture.media import set_decoder_threads

    cv2.setNumThreads(1)
    set_decoder_threads(1)  # likewise FFmpeg's decoder threads: one stream per worker


def track_stream_task(task: dict[str, Any]) -> dict[str, Any]:
    """Worker: track one stream (task: video, model, take, camera, frame_hw, existing, options) -> arrays."""
    from tracking.tracker import Tracker

    model = _cached_model(task["model"])
    opts = track_options(float(task.get("fps", THESIS_FPS)), bool(task.get("overwrite_edits", False)))
    with open_video(task["video"]) as reader:
        offset = int(task.get("offset", 0))
        timed = _TakeClockFrames(reader, offset, int(task.get("n_frames") or len(reader) + offset))
        start = max(int(task.get("start", 0)), offset)  # only where the camera recorded
        stop = min(int(task["stop"]) if task.get("stop") is not None else len(timed), offset + len(reader))
        try:
            res = Tracker(model, opts).track(timed, start=start, stop=stop, existing=task.get("existing"),
                                             frame_hw=task.get("frame_hw"))
        except InputError as e:
            raise InputError(str(e), path=task["video"]) from None
    out = {k: getattr(res, k) for k in STREAM_KEYS}
    out.update(counts=res.counts(), seconds=res.seconds, fit_seconds=res.fit_seconds, fits=res.fits,
               decode_seconds=timed.seconds, frames=max(stop - start, 0))
    return out


_MODELS: dict[tuple, Any] = {}  # per worker process: (path, mtime_ns, size) -> loaded AAM, its fitting prepared


def _cached_model(path: str):
    """The AAM at `path`, loaded and prepared once per worker process (a camera's streams share it; a rebuilt
    file, with a new mtime or size, is loaded afresh). Saves ~0.2 s of precomputation per stream."""
    from tracking.aam import model_io

    st = os.stat(path)
    key = (os.path.realpath(path), st.st_mtime_ns, st.st_size)
    if key not in _MODELS:
        if len(_MODELS) >= 8:
            _MODELS.clear()
        model = model_io.load(path)
        model.prepared()
        _MODELS[key] = model
    return _MODELS[key]


class _TakeClockFrames:
    """A camera's video on the take's frame clock (take frame = video frame + offset), timing the decoding."""

    def __init__(self, reader, offset: int, n_frames: int) -> None:
        self.reader, self.offset, self.n = reader, offset, n_frames
        self.seconds = 0.0

    def __len__(self) -> int:
        return self.n

    @property
    def grey_levels(self) -> tuple[int, int]:
        """The reader's black and white levels (studio-range luma frames: 16, 235)."""
        return getattr(self.reader, "grey_levels", (0, 255))

    def frame(self, index: int) -> np.ndarray:
        """Decode take-clock frame `index` (timed); it must lie within the recording."""
        t = time.perf_counter()
        img = self.reader.frame(index - self.offset)
        self.seconds += time.perf_counter() - t
        return img


def stream_tasks(project, takes: list[str] | None = None, cameras: list[str] | None = None,
                 overwrite_edits: bool = False, start: int = 0, stop: int | None = None) -> list[dict[str, Any]]:
    """One task per (take, camera) with a video and an AAM; refuses unknown names and missing models.

    Streams are indexed on the take's frame clock ([start, stop) too); a camera is tracked where it recorded.
    """
    from tracking.annotations import model_path

    all_takes = sorted(project.config.takes)
    for t in takes or []:
        project.take(t)
    tasks = []
    for take in takes or all_takes:
        tk = project.take(take)
        for cam in cameras or sorted(tk.cameras):
            if cam not in tk.cameras:
                raise InputError(f"take {take} has no camera {cam!r}", hint=f"cameras are {sorted(tk.cameras)}")
            mpath = model_path(project, cam)
            if not mpath.exists():
                raise InputError(f"no AAM for camera {cam}", path=mpath,
                                 hint="annotate frames and build it (`headpose aam build`, or the Tracking panel)")
            spec = next((c for c in project.config.rig.cameras if c.name == cam), None)
            g = f"takes/{take}/{cam}"
            existing = {k: project.store.array(f"{g}/{k}") for k in STREAM_KEYS}
            tasks.append({"take": take, "camera": cam, "video": str(project.resolve(tk.cameras[cam].path)),
                          "model": str(mpath), "existing": existing, "overwrite_edits": overwrite_edits,
                          "frame_hw": _frame_hw(tk.cameras[cam].info, spec),
                          "offset": int(tk.cameras[cam].offset_frames), "n_frames": int(tk.frames),
                          "start": start, "stop": stop, "fps": float(project.config.rig.frame_rate)})
    return tasks


def _frame_hw(info: dict, spec) -> tuple[int, int] | None:
    """A stream's frame size (h, w) px: as the import probed the video, else the rig's camera spec."""
    if info.get("width") and info.get("height"):
        return int(info["height"]), int(info["width"])
    return (spec.height, spec.width) if spec else None


def write_stream(f, take: str, camera: str, result: dict[str, Any], overwrite_edits: bool = False,
                 parameters: dict | None = None) -> None:
    """Write one stream's arrays, keeping frames that were edited after the task was submitted."""
    g = f"takes/{take}/{camera}"
    arrays = {k: np.asarray(result[k]) for k in STREAM_KEYS}
    if not overwrite_edits and f"{g}/status" in f and f"{g}/landmarks" in f:
        cur_status = f[f"{g}/status"][()]
        if len(cur_status) == len(arrays["status"]):
            keep = np.isin(cur_status, (STATUS["annotated"], STATUS["corrected"]))
            arrays["status"][keep] = cur_status[keep]
            arrays["landmarks"][keep] = f[f"{g}/landmarks"][()][keep]
            if f"{g}/point_source" in f:
                arrays["point_source"][keep] = f[f"{g}/point_source"][()][keep]
    for k, v in arrays.items():
        ds = write_array(f, f"{g}/{k}", v, units=UNITS[k], stage="tracking", parameters=parameters or {})
        if k == "status":
            ds.attrs["codes"] = str(STATUS)


@dataclass
class Settings(StageSettings):
    """project.toml [stages.track]: which takes and cameras (None: all), worker processes or a Dask
    scheduler address, whether annotated/corrected frames are re-tracked, the take-clock frames [start, stop),
    and whether lost frames are recovered from the subject's other calibrated views afterwards (`cross_view`)."""

    TABLE: ClassVar[str] = "track"
    takes: list[str] | None = None
    cameras: list[str] | None = None
    workers: int = 1
    scheduler: str | None = None
    overwrite_edits: bool = False
    start: int = 0
    stop: int | None = None
    cross_view: bool = True


@dataclass
class Result(StageResult):
    """Per stream counts, frames/s and fit timings; streams that failed with their error; the executor; the
    cross-view pass: frames tried and recovered per stream (or why it was skipped)."""

    streams: list[dict[str, Any]] = field(default_factory=list)
    errors: list[dict[str, str]] = field(default_factory=list)
    executor: str = ""
    seconds: float = 0.0
    cross_view: dict[str, Any] = field(default_factory=dict)


def run(ctx: JobContext, project, settings: Settings | None = None) -> Result:
    """The stage contract: track every selected stream (take-clock frames [start, stop)) with its camera's
    AAM, manual edits kept unless asked; then, on a multi-view project, recover lost frames from the other
    views (`cross_view`)."""
    from tracking.executor import make_executor

    st = settings if settings is not None else Settings.for_project(project)
    project.checkpoint()  # journalled edits and annotations are anchors: they must be in the store first
    tasks = stream_tasks(project, st.takes, st.cameras, st.overwrite_edits, st.start, st.stop)
    executor = make_executor(st.workers, st.scheduler, initializer=stream_worker_init)
    streams: list[dict[str, Any]] = []
    errors: list[dict[str, str]] = []
    t0 = time.perf_counter()
    track_ctx = ctx.sub(0.0, 0.9 if st.cross_view else 1.0)

    def on_result(task: dict[str, Any], result: Any, error: BaseException | None) -> None:
        name = f"{task['take']}/{task['camera']}"
        if error is not None:
            errors.append({"take": task["take"], "camera": task["camera"], "error": str(error)})
            ctx.event(stage="track", stream=name, error=str(error))
        else:
            with project.store.transaction() as f:
                write_stream(f, task["take"], task["camera"], result, st.overwrite_edits,
                             {"executor": executor.name, "model": project.relative(task["model"])})
            streams.append(stream_report(task, result))
            ctx.event(stage="track", stream=name, counts=result["counts"])
        track_ctx.report((len(streams) + len(errors)) / max(len(tasks), 1), f"tracked {name}")

    track_ctx.report(0.0, f"tracking {len(tasks)} streams ({executor.name})")
    executor.run(track_stream_task, tasks, on_result, check=ctx.check)
    if errors and not streams:
        raise InputError(f"every stream failed; first: {errors[0]['error']}")
    seconds = time.perf_counter() - t0
    recovery = (cross_view_pass(ctx.sub(0.9, 1.0), project, sorted({s["take"] for s in streams}))
                if st.cross_view else {"skipped": "turned off ([stages.track] cross_view = false)"})
    res = Result(streams=sorted(streams, key=lambda s: (s["take"], s["camera"])), errors=errors,
                 executor=executor.name, seconds=seconds, cross_view=recovery)
    return save_record(project, "track", res)


def stream_report(task: dict[str, Any], result: dict[str, Any]) -> dict[str, Any]:
    """One tracked stream's entry of the Result: frame counts by status, rates and timings."""
    c = result["counts"]
    return {"take": task["take"], "camera": task["camera"], "frames": int(result["frames"]),
            **{k: int(c.get(k, 0)) for k in ("tracked", "uncertain", "failed", "no_face", "annotated",
                                              "corrected")},
            "frames_per_s": result["frames"] / max(result["seconds"], 1e-9),
            "fits_per_s": result["fits"] / max(result["fit_seconds"], 1e-9),
            "fits": int(result["fits"]), "fit_seconds": float(result["fit_seconds"]),
            "track_seconds": float(result["seconds"]), "decode_seconds": float(result["decode_seconds"])}


def load(project) -> Result | None:
    """What the last tracking run produced (None when the project was never tracked, or a stream it wrote is
    gone)."""
    return read_record(project, "track", Result)


def cross_view_pass(ctx: JobContext, project, takes: list[str] | None = None) -> dict[str, Any]:
    """Recover lost frames of each calibrated camera from the subject's other views (tracking.crossview, at
    least three modelled views of a subject): frames tried and recovered in total and per stream, or why the
    pass was skipped."""
    from capture.calibration_store import load_cameras
    from capture.media import VideoReader
    from tracking.aam import model_io
    from tracking.annotations import model_path
    from tracking.crossview import recover_lost_views

    try:
        cameras = load_cameras(project.store)
    except InputError:
        return {"skipped": "no calibration"}
    out: dict[str, Any] = {"tried": 0, "recovered": 0, "streams": []}
    takes = takes or sorted(project.config.takes)
    for i, take in enumerate(takes):
        tk = project.take(take)
        for subj in project.config.rig.subjects:
            cams = [c for c in subj.cameras if c in tk.cameras and c in cameras and model_path(project, c).exists()]
            streams = {}
            for c in cams:
                g = f"takes/{take}/{c}"
                if project.store.exists(f"{g}/status"):
                    streams[c] = {k: project.store.array(f"{g}/{k}") for k in
                                  ("landmarks", "status", "fit_error", "point_source")}
            if len(streams) < 3:
                continue
            models = {c: model_io.load(model_path(project, c)) for c in streams}
            readers = {c: VideoReader(project.resolve(tk.cameras[c].path), pixel_format="gray") for c in streams}
            frames = {c: _TakeClockFrames(readers[c], int(tk.cameras[c].offset_frames), int(tk.frames))
                      for c in streams}
            before = {c: v["status"].copy() for c, v in streams.items()}
            rec = recover_lost_views(cameras, streams, models, frames)
            for r in readers.values():
                r.close()
            with project.store.transaction() as f:
                for c, v in streams.items():
                    changed = v["status"] != before[c]
                    if not changed.any():
                        continue
                    g = f"takes/{take}/{c}"
                    cur = f[f"{g}/status"][()]
                    changed &= cur == before[c]  # never overwrite a frame edited meanwhile
                    for k in ("landmarks", "status", "fit_error", "point_source"):
                        arr = f[f"{g}/{k}"][()]
                        arr[changed] = v[k][changed]
                        f[f"{g}/{k}"][...] = arr
            out["tried"] += sum(rec.tried.values())
            out["recovered"] += sum(rec.recovered.values())
            out["streams"] += [{"take": take, "camera": c, "tried": int(rec.tried.get(c, 0)),
                                "recovered": int(rec.recovered.get(c, 0)),
                                "recovered_frames": [[int(a), int(b)] for a, b in
                                                     true_runs(streams[c]["status"] != before[c])]}
                               for c in sorted(streams)]
        ctx.report((i + 1) / len(takes), f"cross-view recovery {take}")
    return out
