"""The tracking stage over a project: one task per (take, camera) stream, through one executor interface.

Workers open the video and the camera's AAM, track, and return arrays; only this process writes the store
(one transaction per finished stream, keeping any frame edited meanwhile), so a worker that dies loses only
its own stream. `demo_step` annotates a few extreme-pose frames per camera from the ground truth (standing in
for a wrangler), builds one AAM per camera, tracks every stream and scores it against the ground truth.
"""

from __future__ import annotations

import os
import time
import warnings
from typing import Any

import numpy as np

from app.jobs.base import JobContext
from capture.rates import THESIS_FPS
from capture.store import STATUS, write_array
from geometry.errors import InputError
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


def track_stream_task(task: dict[str, Any]) -> dict[str, Any]:
    """Worker: track one stream (task: video, model, take, camera, frame_hw, existing, options) -> arrays."""
    import multiprocessing

    import cv2

    from tracking.aam import model_io
    from tracking.tracker import Tracker

    if multiprocessing.parent_process() is not None:  # a pool worker: its own process, streams run in parallel
        cv2.setNumThreads(1)  # OpenCV's images here are small, its thread pool only burns CPU time
    model = model_io.load(task["model"])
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


def track_project(ctx: JobContext, project, *, takes: list[str] | None = None, cameras: list[str] | None = None,
                  workers: int = 1, scheduler: str | None = None, overwrite_edits: bool = False,
                  start: int = 0, stop: int | None = None) -> dict[str, Any]:
    """Track every selected stream (take-clock frames [start, stop)); per-stream counts, frames/s, errors."""
    from tracking.executor import make_executor

    project.checkpoint()  # journalled edits and annotations are anchors: they must be in the store first
    tasks = stream_tasks(project, takes, cameras, overwrite_edits, start, stop)
    executor = make_executor(workers, scheduler)
    streams: list[dict[str, Any]] = []
    errors: list[dict[str, str]] = []
    t0 = time.perf_counter()

    def on_result(task: dict[str, Any], result: Any, error: BaseException | None) -> None:
        name = f"{task['take']}/{task['camera']}"
        if error is not None:
            errors.append({"take": task["take"], "camera": task["camera"], "error": str(error)})
            ctx.event(stage="tracking", stream=name, error=str(error))
        else:
            with project.store.transaction() as f:
                write_stream(f, task["take"], task["camera"], result, overwrite_edits,
                             {"executor": executor.name, "model": project.relative(task["model"])})
            c = result["counts"]
            streams.append({"take": task["take"], "camera": task["camera"], "frames": int(result["frames"]),
                            **{k: int(c.get(k, 0)) for k in ("tracked", "uncertain", "failed", "no_face",
                                                              "annotated", "corrected")},
                            "frames_per_s": result["frames"] / max(result["seconds"], 1e-9),
                            "fits_per_s": result["fits"] / max(result["fit_seconds"], 1e-9),
                            "fits": int(result["fits"]), "fit_seconds": float(result["fit_seconds"]),
                            "track_seconds": float(result["seconds"]),
                            "decode_seconds": float(result["decode_seconds"])})
            ctx.event(stage="tracking", stream=name, counts=c)
        ctx.report((len(streams) + len(errors)) / max(len(tasks), 1), f"tracked {name}")

    ctx.report(0.0, f"tracking {len(tasks)} streams ({executor.name})")
    executor.run(track_stream_task, tasks, on_result, check=ctx.check)
    if errors and not streams:
        raise InputError(f"every stream failed; first: {errors[0]['error']}")
    return {"streams": sorted(streams, key=lambda s: (s["take"], s["camera"])), "errors": errors,
            "executor": executor.name, "seconds": time.perf_counter() - t0}


# -- demo ------------------------------------------------------------------------------------------

def choose_training_frames(pose: np.ndarray, usable: np.ndarray, n: int = 8,
                           shapes: np.ndarray | None = None, n_mouth: int = 0) -> list[int]:
    """Frames at the extremes of nod, yaw and roll (and near neutral), plus, given 68-point shapes, the
    `n_mouth` widest-open mouths (speech shapes a pose-only set misses) and half as many closed ones (so the
    model spans the mouth from shut to open, whatever the pose extremes happen to show), among usable frames."""
    idx = np.flatnonzero(usable)
    if len(idx) == 0:
        return []
    chosen: list[int] = []
    has_mouths = shapes is not None and n_mouth > 0 and shapes.shape[1] == 68
    n_closed = n_mouth // 2 if has_mouths else 0
    if has_mouths:
        gap = np.linalg.norm(shapes[idx, 66] - shapes[idx, 62], axis=-1) / np.maximum(
            np.linalg.norm(shapes[idx, 54] - shapes[idx, 48], axis=-1), 1e-6)
        for order, count in ((np.argsort(-gap), n_mouth), (np.argsort(gap), n_closed)):
            picked = 0
            for f in idx[order]:
                if picked >= count:
                    break
                if all(abs(int(f) - c) > 10 for c in chosen):
                    chosen.append(int(f))
                    picked += 1
    for axis in range(3):
        for fn in (np.argmin, np.argmax):
            f = int(idx[fn(pose[idx, axis])])
            if f not in chosen:
                chosen.append(f)
    dist = np.linalg.norm(pose[idx, :3] - np.median(pose[idx, :3], 0), axis=1)
    total = n + n_mouth + n_closed
    for f in idx[np.argsort(dist)]:
        if len(chosen) >= total:
            break
        if all(abs(int(f) - c) > 5 for c in chosen):
            chosen.append(int(f))
    return sorted(chosen[:total])


def anchor_frames(usable: np.ndarray, every: int, exclude=()) -> list[int]:
    """One usable frame near each multiple of `every` (the frames a wrangler would correct to anchor tracking)."""
    idx = np.flatnonzero(usable)
    out = []
    for target in range(0, len(usable), max(every, 1)):
        if len(idx) == 0:
            break
        f = int(idx[np.argmin(np.abs(idx - target))])
        if abs(f - target) < every // 2 and f not in out and f not in exclude:
            out.append(f)
    return out


def demo_annotation(gt, take: str, camera: str, subject: str) -> tuple[np.ndarray, np.ndarray]:
    """All-68-point 'hand' labels (frames, 68, 2) and which frames are usable for training.

    Visible points come from the 2D ground truth; self-occluded ones (side views) where a wrangler would
    place them, i.e. the projection of the 3D truth. Usable: recorded, in frame, not occluded, >= 80 % visible.
    """
    truth = gt.landmarks2d[take][camera]
    proj = gt.cameras[camera].project(gt.shape3d_world[take][subject].reshape(-1, 3)).reshape(truth.shape)
    labels = np.where(np.isfinite(truth), truth, proj)
    vis = gt.visible[take][camera]
    usable = (gt.in_frame[take][camera] & ~gt.occluded[take][camera] & gt.recorded[take][camera]
              & (vis.mean(-1) >= 0.8) & np.isfinite(labels).all((1, 2)))
    return labels, usable


def demo_step(project, ctx: JobContext, state: dict[str, Any]) -> dict[str, float]:
    """Annotate extreme poses from the ground truth, build one AAM per camera, track all, score."""
    from capture import groundtruth
    from tracking.annotations import annotate, build_camera_model

    gt = groundtruth.load(project.root)
    subject_of = {c.name: c.subject for c in project.config.rig.cameras}
    takes = sorted(project.config.takes)
    n_train = {"tiny": 6, "demo": 8, "full": 10}.get(state.get("size", "demo"), 8)
    ctx.report(0.0, "annotating training frames")
    cameras = sorted({c for t in takes for c in project.take(t).cameras})
    modelled = []
    anchors = 0
    every = int(state.get("anchor_every_frames", 120))
    for cam in cameras:
        take = takes[0]
        labels, usable = demo_annotation(gt, take, cam, subject_of[cam])
        frames = choose_training_frames(gt.pose[take][subject_of[cam]], usable, n_train, labels, n_train // 2)
        if len(frames) < 4:
            continue  # a camera that never sees its subject well gets no model
        for fr in frames:  # streams and annotations are on the take clock, as the ground truth is
            annotate(project, take, cam, fr, labels[fr], len(labels))
        modelled.append(cam)
        # the wrangler also corrects one frame every `every` frames of each stream: anchors to track from
        for tk in takes:
            lab, use = demo_annotation(gt, tk, cam, subject_of[cam])
            for fr in anchor_frames(use, every, exclude=frames if tk == take else []):
                project.journal.append("set_points", take=tk, camera=cam, frame=int(fr),
                                       points=list(range(lab.shape[1])), xy=lab[fr].tolist(),
                                       n_points=lab.shape[1], frames=len(lab), source="corrected")
                anchors += 1
    project.checkpoint()
    for i, cam in enumerate(modelled):
        ctx.sub(0.05 + 0.25 * i / len(modelled), 0.05 + 0.25 * (i + 1) / len(modelled)).report(0, f"AAM {cam}")
        build_camera_model(project, cam)
    summary = track_project(ctx.sub(0.3, 0.9), project, cameras=modelled,
                            workers=int(state.get("track_workers", min(os.cpu_count() or 1, 4))))
    summary["cross_view"] = cross_view_pass(ctx.sub(0.9, 1.0), project)
    state["tracking"] = summary
    cv = summary["cross_view"]
    return {**score(project, gt, summary), "anchor_frames": float(anchors),
            "cross_view_recovered": float(cv.get("recovered", 0)), "cross_view_tried": float(cv.get("tried", 0))}


def cross_view_pass(ctx: JobContext, project, takes: list[str] | None = None) -> dict[str, Any]:
    """Recover lost frames of each calibrated camera from the subject's other views (tracking.crossview)."""
    from capture.calibration_store import load_cameras
    from capture.media import VideoReader
    from tracking.aam import model_io
    from tracking.annotations import model_path
    from tracking.crossview import recover_lost_views

    try:
        cameras = load_cameras(project.store)
    except InputError:
        return {"skipped": "no calibration"}
    out: dict[str, Any] = {"tried": 0, "recovered": 0}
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
        ctx.report((i + 1) / len(takes), f"cross-view recovery {take}")
    return out


def score(project, gt, summary: dict[str, Any]) -> dict[str, float]:
    """Landmark error on tracked frames, bad spans marked tracked, and the fit rate, against ground truth."""
    errs: list[np.ndarray] = []
    missed = spans = wrong = 0
    for s in summary["streams"]:
        take, cam = s["take"], s["camera"]
        g = f"takes/{take}/{cam}"
        lm = project.store.array(f"{g}/landmarks")
        status = project.store.array(f"{g}/status")
        truth = gt.landmarks2d[take][cam]  # both on the take clock
        vis = gt.visible[take][cam]
        n = min(len(lm), len(truth))
        tracked = status[:n] == STATUS["tracked"]
        d = np.linalg.norm(lm[:n] - truth[:n], axis=-1)
        errs.append(d[tracked[:, None] & vis[:n]])
        recorded = gt.recorded[take][cam][:n]
        bad = (gt.occluded[take][cam][:n] | ~gt.in_frame[take][cam][:n]) & recorded
        for a, b in _runs(bad):
            spans += 1
            missed += bool(tracked[a:b].any())
            # a tracked frame in the span whose visible landmarks are off by > 3 px carried a wrong shape
            err_in = np.where(vis[a:b], d[a:b], np.nan)
            with np.errstate(invalid="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                wrong += bool((tracked[a:b] & (np.nanmean(err_in, axis=1) > 3.0)).any())
    e = np.concatenate(errs) if errs else np.zeros(0)
    fits = sum(s["fits"] for s in summary["streams"])
    fit_s = sum(s["fit_seconds"] for s in summary["streams"])
    return {"landmark_err_px_mean": float(e.mean()) if e.size else float("nan"),
            "landmark_err_px_p95": float(np.percentile(e, 95)) if e.size else float("nan"),
            "failure_spans_missed": float(missed), "failure_spans": float(spans),
            "failure_spans_wrong_shape": float(wrong),
            "fits_per_s": fits / max(fit_s, 1e-9)}


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of each run of True."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[0::2].tolist(), d[1::2].tolist(), strict=True))
