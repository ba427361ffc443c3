"""The AAM engine behind the Tracking panel: fit one frame, rebuild from the annotation set, re-track.

Models live at models/aam/<camera>.h5. A rebuild holds out every fifth annotated frame (at least one
once there are three), builds on the rest to measure held-out error before/after, then builds the model
it saves from all annotated frames. Re-tracking writes through one store transaction and keeps every
manually edited frame unless asked otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.jobs.base import JobContext
from app.jobs.tracking_session import TrackingSession
from capture.edits import read_annotations, stream_group
from capture.media import VideoReader
from capture.project import Project
from capture.store import STATUS, write_array
from geometry.errors import InputError
from tracking.aam import model_io
from tracking.aam.build import build
from tracking.aam.fit import Fitter
from tracking.inbetween import inbetween as inbetween_shapes
from tracking.tracker import Tracker, TrackOptions

_FITTERS: dict[tuple[str, float], Fitter] = {}


def model_path(project: Project, camera: str) -> Path:
    """Where a camera stream's AAM is kept."""
    return project.root / "models" / "aam" / f"{camera}.h5"


def load_model(project: Project, camera: str):
    """The stream's saved AAM (clear error when none has been built)."""
    path = model_path(project, camera)
    if not path.exists():
        raise InputError(f"no model for {camera} yet", path=path,
                         hint="add frames to the training set (A) and rebuild (B)")
    return model_io.load(path)


def _fitter(project: Project, camera: str) -> Fitter:
    """A cached fitter for the stream's model (re-made when the model file changes)."""
    path = model_path(project, camera)
    key = (str(path), path.stat().st_mtime if path.exists() else 0.0)
    if key not in _FITTERS:
        _FITTERS.clear()
        _FITTERS[key] = Fitter(load_model(project, camera))
    return _FITTERS[key]


def fit_frame(session: TrackingSession, camera: str, frame: int, image: np.ndarray) -> np.ndarray:
    """Fit the stream's model on one frame, seeded by its current (edited) shape or the nearest tracked one."""
    s = session.streams[camera]
    init = s.landmarks[frame]
    if not np.isfinite(init).all():
        ok = np.flatnonzero(np.isfinite(s.landmarks).all(axis=(1, 2)))
        if ok.size == 0:
            raise InputError("no shape to start the fit from", hint="place the points roughly first")
        init = s.landmarks[ok[np.argmin(np.abs(ok - frame))]]
    return _fitter(session.project, camera).fit(image, init).shape


class _TakeFrames:
    """A camera stream read on the take's frame clock (black outside the file)."""

    def __init__(self, project: Project, take, camera: str) -> None:
        ref = take.cameras[camera]
        self.reader = VideoReader(project.resolve(ref.path))
        self.offset = int(ref.offset_frames)
        self.n = int(take.frames) or len(self.reader) + self.offset

    def __len__(self) -> int:
        return self.n

    def frame(self, index: int) -> np.ndarray:
        local = index - self.offset
        if 0 <= local < len(self.reader):
            return self.reader.frame(local)
        return np.zeros((self.reader.height, self.reader.width, 3), np.uint8)


def training_set(project: Project, camera: str) -> tuple[list[str], list[np.ndarray], np.ndarray]:
    """(keys, images, shapes) of a stream's annotation set, images read from each take's video."""
    with project.store.read() as f:
        keys, shapes = read_annotations(f, camera)
    images = []
    readers: dict[str, _TakeFrames] = {}
    for key in keys:
        take, frame = key.split(":")
        if take not in readers:
            readers[take] = _TakeFrames(project, project.take(take), camera)
        images.append(readers[take].frame(int(frame)))
    return keys, images, np.asarray(shapes, float)


def heldout_error_px(model, images: list[np.ndarray], shapes: np.ndarray, seed: int = 0) -> float:
    """Mean point error (px) fitting `model` to held-out frames from a 3 %-perturbed start (fixed seed)."""
    if model is None or not len(images):
        return float("nan")
    rng = np.random.default_rng(seed)
    fitter = Fitter(model)
    errs = []
    for img, s in zip(images, shapes):
        size = float(np.ptp(s, axis=0).max())
        init = s + rng.normal(scale=0.03 * size, size=2) + rng.normal(scale=0.005 * size, size=s.shape)
        errs.append(np.linalg.norm(fitter.fit(img, init).shape - s, axis=-1).mean())
    return float(np.mean(errs))


@dataclass
class RebuildResult:
    """What a rebuild did and whether it helped on the held-out annotated frames."""

    camera: str
    trained_on: int
    held_out: int
    error_before_px: float
    error_after_px: float
    path: str

    def summary(self) -> str:
        """One line for the panel."""
        if self.held_out == 0:
            return f"{self.camera}: rebuilt from {self.trained_on} frames (annotate 3+ to measure held-out error)"
        verdict = "better" if self.error_after_px < self.error_before_px else "not better"
        return (f"{self.camera}: rebuilt from {self.trained_on} frames; held-out error "
                f"{self.error_before_px:.2f} px before → {self.error_after_px:.2f} px after ({verdict}, "
                f"{self.held_out} frames)")


def rebuild(ctx: JobContext, session: TrackingSession, camera: str, **build_options) -> RebuildResult:
    """Rebuild a stream's AAM from its annotation set and report held-out error before and after."""
    project = session.project
    project.checkpoint()
    ctx.report(0.05, "reading annotated frames")
    keys, images, shapes = training_set(project, camera)
    if len(keys) < 2:
        raise InputError(f"{camera} has {len(keys)} annotated frame(s); an AAM needs at least 2",
                         hint="add frames at extreme poses to the training set (A)")
    held = list(range(2, len(keys), 5)) if len(keys) >= 3 else []
    train = [i for i in range(len(keys)) if i not in held]
    try:
        old = load_model(project, camera)
    except InputError:
        old = None
    ctx.report(0.2, "measuring the current model")
    before = heldout_error_px(old, [images[i] for i in held], shapes[held]) if held else float("nan")
    ctx.report(0.4, "building on the training split")
    after = float("nan")
    if held:
        split = build([images[i] for i in train], shapes[train], **build_options)
        after = heldout_error_px(split, [images[i] for i in held], shapes[held])
    ctx.report(0.7, "building on every annotated frame")
    model = build(images, shapes, provenance={"annotations": keys, "camera": camera}, **build_options)
    path = model_io.save(model, model_path(project, camera))
    ctx.report(1.0, "rebuilt")
    return RebuildResult(camera, len(keys), len(held), before, after, str(path))


def retrack(ctx: JobContext, session: TrackingSession, camera: str, start: int = 0, stop: int | None = None,
            overwrite_edits: bool = False) -> dict:
    """Re-track frames [start, stop) of a stream with its model; manual edits are kept unless asked."""
    project = session.project
    project.checkpoint()
    model = load_model(project, camera)
    frames = _TakeFrames(project, session.take, camera)
    key = stream_group(session.take.name, camera)
    with project.store.read() as f:
        g = f.get(key)
        existing = {k: g[k][...] for k in ("landmarks", "fit_error", "status", "iterations", "point_source")
                    if g is not None and k in g}
    tracker = Tracker(model, TrackOptions(overwrite_edits=overwrite_edits))
    res = tracker.track(frames, start, stop, existing=existing or None, ctx=ctx)
    with project.store.transaction() as f:
        params = {"start": start, "stop": stop, "overwrite_edits": overwrite_edits}
        for name, data, units in (("landmarks", res.landmarks, "px"), ("fit_error", res.fit_error, "grey levels"),
                                  ("status", res.status, "STATUS code"), ("iterations", res.iterations, "count"),
                                  ("point_source", res.point_source, "STATUS code")):
            write_array(f, f"{key}/{name}", data, units=units, stage="track", parameters=params,
                        inputs={"model": str(model_path(project, camera))})
    return {"camera": camera, "frames": int((stop or len(frames)) - start), **res.counts()}


def inbetween(session: TrackingSession, camera: str, a: int, b: int, frame_image) -> int:
    """Fill frames a+1..b-1 between two key frames (re-fitted from both ends when a model exists)."""
    s = session.streams[camera]
    ka, kb = s.landmarks[a], s.landmarks[b]
    if not (np.isfinite(ka).all() and np.isfinite(kb).all()):
        raise InputError(f"frames {a} and {b} need complete shapes to in-between", hint="correct both ends first")
    try:
        fitter = _fitter(session.project, camera)
    except InputError:
        fitter = None
    fit = None if fitter is None else (lambda f, init: (fitter.fit(frame_image(f), init).shape, 0.0))
    shapes = inbetween_shapes(a, ka, b, kb, fit)
    seq = 0
    for i, shape in enumerate(shapes):
        seq = session.move_points(camera, a + 1 + i, list(range(len(shape))), shape, source="interpolated")
    return seq


def status_counts(status: np.ndarray) -> dict[str, int]:
    """Frames per status name (for reports)."""
    return {k: int((status == v).sum()) for k, v in STATUS.items() if (status == v).any()}
