"""The AAM engine behind the Tracking panel: fit one frame, rebuild from the annotation set, re-track.

Models live at models/aam/<camera>.h5 (tracking.annotations). A rebuild holds out every fifth annotated
frame (at least one once there are three), builds on the rest to measure held-out error before/after,
then builds the model it saves from all annotated frames. Re-tracking goes through the tracking job
(app.jobs.track), which keeps every manually edited frame unless asked otherwise.
"""

from __future__ import annotations

import threading
import weakref
from dataclasses import dataclass

import numpy as np

from app.jobs import track
from app.jobs.base import JobContext
from app.jobs.tracking_session import TrackingSession
from capture.project import Project
from geometry.errors import InputError
from tracking.aam import model_io
from tracking.aam.fit import Fitter
from tracking.annotations import build_camera_model, build_model, collect, load_images, model_path
from tracking.inbetween import inbetween as inbetween_shapes
from tracking.tracker import Tracker

# fitters hold working buffers: one per (thread, session, model file), never shared between threads
_LOCAL = threading.local()


def load_model(project: Project, camera: str):
    """The stream's saved AAM (clear error when none has been built)."""
    path = model_path(project, camera)
    if not path.exists():
        raise InputError(f"no model for {camera} yet", path=path,
                         hint="add frames to the training set (A) and rebuild (B)")
    return model_io.load(path)


def _tracker(session: TrackingSession, camera: str) -> Tracker:
    """This thread's tracker (and fitter) for the session's stream model (re-made when the model file changes)."""
    per_session = _LOCAL.__dict__.setdefault("trackers", weakref.WeakKeyDictionary())
    cache = per_session.setdefault(session, {})
    path = model_path(session.project, camera)
    key = (str(path), path.stat().st_mtime if path.exists() else 0.0)
    if key not in cache:
        cache.clear()
        cache[key] = Tracker(load_model(session.project, camera))
    return cache[key]


def fit_frame(session: TrackingSession, camera: str, frame: int, image: np.ndarray) -> np.ndarray:
    """Fit the stream's model on one frame, seeded by its current (edited) shape or the nearest tracked one.

    A fit that fails (started off the face) leaves the shape it started from."""
    s = session.streams[camera]
    init = s.landmarks[frame]
    if not np.isfinite(init).all():
        ok = np.flatnonzero(np.isfinite(s.landmarks).all(axis=(1, 2)))
        if ok.size == 0:
            raise InputError("no shape to start the fit from", hint="place the points roughly first")
        init = s.landmarks[ok[np.argmin(np.abs(ok - frame))]]
    r, _ = _tracker(session, camera).fit_frame(image, init)
    return r.shape  # a failed fit hands the shape it was given back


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
    aset = collect(project, camera)
    n = len(aset.items)
    if n < 2:
        raise InputError(f"{camera} has {n} annotated frame(s); an AAM needs at least 2",
                         hint="add frames at extreme poses to the training set (A)")
    held = list(range(2, n, 5)) if n >= 3 else []
    train = [i for i in range(n) if i not in held]
    images = load_images(project, camera, [aset.items[i] for i in held])
    try:
        old = load_model(project, camera)
    except InputError:
        old = None
    ctx.report(0.2, "measuring the current model")
    before = heldout_error_px(old, images, aset.landmarks[held]) if held else float("nan")
    after = float("nan")
    if held:
        ctx.report(0.4, "building on the training split")
        after = heldout_error_px(build_model(project, camera, items=train, **build_options), images,
                                 aset.landmarks[held])
    ctx.report(0.7, "building on every annotated frame")
    _, path = build_camera_model(project, camera, **build_options)
    ctx.report(1.0, "rebuilt")
    return RebuildResult(camera, n, len(held), before, after, str(path))


def retrack(ctx: JobContext, session: TrackingSession, camera: str, start: int = 0, stop: int | None = None,
            overwrite_edits: bool = False) -> dict:
    """Re-track take-clock frames [start, stop) of a stream with its model; manual edits are kept unless asked."""
    res = track.run(ctx, session.project, track.Settings(takes=[session.take.name], cameras=[camera],
                                                         overwrite_edits=overwrite_edits, start=start, stop=stop,
                                                         cross_view=False))
    if res.errors:
        raise InputError(res.errors[0]["error"])
    return res.streams[0]


def inbetween(session: TrackingSession, camera: str, a: int, b: int, frame_image) -> int:
    """Fill frames a+1..b-1 between two key frames (re-fitted from both ends when a model exists)."""
    return apply_inbetween(session, camera, a, inbetween_fill(session, camera, a, b, frame_image))


def apply_inbetween(session: TrackingSession, camera: str, a: int, shapes: list[np.ndarray]) -> int:
    """Journal the in-between shapes of frames a+1.. as interpolated points; the last journal seq."""
    seq = 0
    for i, shape in enumerate(shapes):
        seq = session.move_points(camera, a + 1 + i, list(range(len(shape))), shape, source="interpolated")
    return seq


def inbetween_fill(session: TrackingSession, camera: str, a: int, b: int, frame_image) -> list[np.ndarray]:
    """The shapes (points x 2 px) of frames a+1..b-1 between two key frames, nothing written (a worker may
    compute them: it reads the two key frames and the images, and fits on its own thread's fitter)."""
    s = session.streams[camera]
    ka, kb = s.landmarks[a], s.landmarks[b]
    if not (np.isfinite(ka).all() and np.isfinite(kb).all()):
        raise InputError(f"frames {a} and {b} need complete shapes to in-between", hint="correct both ends first")
    try:
        fitter = _tracker(session, camera).fitter
    except InputError:
        fitter = None
    fit = None if fitter is None else (lambda f, init: (fitter.fit(frame_image(f), init).shape, 0.0))
    return list(inbetween_shapes(a, ka, b, kb, fit))
