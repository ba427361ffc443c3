"""The sequential tracker: fit every frame of a stream from the previous fit, judge it, stop on failure,
skip frames without a face, re-detect, re-initialise where the model converges, resume.

Frames carrying a manual edit (status annotated / corrected) are anchors: they are kept as they are (unless
`overwrite_edits`) and restart tracking from their shape. Failed and no-face frames get NaN landmarks, so a
wrong shape is never carried forward nor stored as a track. Ranges may run forward or backward.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from capture.store import STATUS
from geometry.errors import InputError
from tracking.aam.fit import FitResult, Fitter
from tracking.aam.model import AAM
from tracking.detect import FaceDetector, iou, landmark_box, shape_from_box
from tracking.quality import ErrorReference, Thresholds, beyond_picture, decide, jump_fraction

EDITED = (STATUS["annotated"], STATUS["corrected"])


class FrameSource(Protocol):
    """Anything with a length and random access to frames (capture.media.VideoReader, ListFrames).

    Grey frames may be studio-range luma: a source with a `grey_levels` attribute (black, white) says so,
    and the tracker maps the pixels it fits to 0-255 (none means 0-255 already).
    """

    def __len__(self) -> int: ...

    def frame(self, index: int) -> np.ndarray: ...


class ListFrames:
    """A FrameSource over an in-memory list of images."""

    def __init__(self, frames) -> None:
        self.frames = frames

    def __len__(self) -> int:
        return len(self.frames)

    def frame(self, index: int) -> np.ndarray:
        """Frame `index`."""
        return self.frames[index]


@dataclass
class TrackOptions:
    """Tracker settings (iteration budgets per mode, detector cadence, thresholds)."""

    track_iters: int = 12  # finest level only, from the previous frame
    track_tol_px: float = 0.1  # ... until the mesh moves less than this (RMS, px) in an iteration
    reinit_iters: tuple[int, ...] = (20, 20)  # coarse to fine, from a detection
    detect_every: int = 30  # detector agreement check cadence on tracked frames (0: never), ~0.5 s
    detect_lost_every: int = 3  # while lost: the detector on every k-th frame, fits from the last good shape
    lost_every_other: int = 12  # on every frame, and on every other one after this many lost frames
    overwrite_edits: bool = False
    thresholds: Thresholds = field(default_factory=Thresholds)


@dataclass
class StreamResult:
    """Per-frame outputs of one tracking run (frames outside the range are untouched: status none)."""

    landmarks: np.ndarray  # (F, n, 2) float32 px, NaN where not tracked
    fit_error: np.ndarray  # (F,) float32, NaN where not fitted
    status: np.ndarray  # (F,) uint8 capture.store.STATUS
    iterations: np.ndarray  # (F,) uint16
    point_source: np.ndarray  # (F, n) uint8
    badness: np.ndarray  # (F,) float32 (>= 1: failure level; used to suggest frames to annotate)
    seconds: float = 0.0
    fit_seconds: float = 0.0
    fits: int = 0

    def counts(self) -> dict[str, int]:
        """Frames per status name."""
        return {name: int((self.status == code).sum()) for name, code in STATUS.items()
                if (self.status == code).any()}


class Tracker:
    """Tracks streams with one AAM (reusable across streams of the same camera)."""

    def __init__(self, model: AAM, options: TrackOptions | None = None,
                 detector: FaceDetector | None = None) -> None:
        self.model = model
        self.opt = options or TrackOptions()
        # re-initialisations refine with project-out steps, as before the cascade (both kinds are guarded)
        self.fitter = Fitter(model, max_iters=self.opt.reinit_iters, refine="project-out")
        # re-detection looks for a face of the last good size on a reduced copy (any size on a 320 px copy
        # now and then, and when no face was seen yet)
        self.detector = detector or FaceDetector(min_face_px=max(24, int(model.ref_width_px * 0.4)), max_side_px=320)
        # the agreement check only needs a yes/no near a face it already has: frontal cascade, that size only
        # (coarser scale steps: as many hits on the demo's faces, 30 % cheaper)
        self.agree_detector = FaceDetector(min_face_px=self.detector.min_face_px, max_side_px=240, profile=False,
                                           scale_factor=1.3)
        self.k = max(len(model.shape_var), 1)

    def _fit(self, run: _Run, img: np.ndarray, init: np.ndarray, tracking: bool) -> FitResult:
        """One fit: finest level only from the previous frame, coarse to fine from a (re)detection."""
        if tracking:  # the guarded finest-level fit alone: the start is the previous frame's fit, near the face
            return self.fitter.track(img, init, self.opt.track_iters, self.opt.track_tol_px, run.levels)
        return self.fitter.fit(img, init, grey_levels=run.levels)  # coarse to fine (and cascade) from afar

    def fit_frame(self, img: np.ndarray, init: np.ndarray, grey_levels: tuple[int, int] = (0, 255),
                  tracking: bool = False) -> tuple[FitResult, int]:
        """Fit one frame from `init` and judge it alone (no stream reference, no jump).

        A failed fit (off the face, or no face) hands back `init` unchanged: a wrong shape never replaces it.
        """
        run = _Run(_empty(1, self.model.n_points, None), ErrorReference(self.model.error_stats.get(
            "fit_error_median")), self.opt.thresholds, levels=grey_levels)
        r, code, _ = self._judged_fit(run, img, np.asarray(init, float), run.reference(), tracking)
        if code == STATUS["failed"]:
            r.shape = np.asarray(init, float).copy()
        return r, code

    def track(self, frames: FrameSource, start: int = 0, stop: int | None = None, *, backward: bool = False,
              existing: dict[str, np.ndarray] | None = None, frame_hw: tuple[int, int] | None = None,
              init: np.ndarray | None = None, ctx=None) -> StreamResult:
        """Track frames [start, stop) (in reverse when backward) from `init` or the edited frames in `existing`.

        Forward runs that begin before the first edited frame first track back from it to `start`, so
        the frames before an annotation are tracked from it too. All per-run state lives in a `_Run`, so
        one Tracker may run streams one after another (one Tracker per worker: its Fitter has buffers).
        OpenCV's thread count is left as the process set it (the tracking job sets it per worker process).
        """
        n_frames = len(frames)
        stop = n_frames if stop is None else min(stop, n_frames)
        res = _empty(n_frames, self.model.n_points, existing)
        order = _frame_order(res.status, start, stop, backward, init is None)
        run = _Run(res, ErrorReference(self.model.error_stats.get("fit_error_median")), self.opt.thresholds)
        run.prev = run.last_good = None if init is None else np.asarray(init, float)
        t0 = time.perf_counter()
        total = max(len(order), 1)
        for count, i in enumerate(order):
            if count and abs(i - order[count - 1]) != 1:  # the forward leg after a backward one
                run.prev = run.last_good = res.landmarks[order[0]].astype(float)
                run.uncertain_run = 0
            if ctx is not None and count % 25 == 0:
                ctx.report(count / total, f"frame {i}")
            if self._anchor(run, i, existing is not None):
                continue
            img = frames.frame(i)
            run.levels = getattr(frames, "grey_levels", (0, 255))
            _check_frame(img, frame_hw, i)
            if run.prev is not None:
                self._track_step(run, i, img, count)
            else:
                self._lost_step(run, i, img)
        res.seconds = time.perf_counter() - t0
        if len(order) and run.black_frames == len(order):
            raise InputError(f"all {len(order)} frames are black: no picture to track",
                             hint="check the video file (lens cap, wrong stream, failed export)")
        if ctx is not None:
            ctx.report(1.0, "done")
        return res

    def _anchor(self, run: _Run, i: int, has_existing: bool) -> bool:
        """Whether frame i is a kept manual edit (then tracking restarts from its shape)."""
        res = run.res
        if not (has_existing and res.status[i] in EDITED and not self.opt.overwrite_edits):
            return False
        if not np.isfinite(res.landmarks[i]).all():
            return False
        run.prev = run.last_good = res.landmarks[i].astype(float)
        run.uncertain_run = 0
        return True

    def _track_step(self, run: _Run, i: int, img: np.ndarray, count: int) -> None:
        """Fit frame i from the previous frame's shape and judge it; a failure starts the search."""
        res, th = run.res, run.th
        tf = time.perf_counter()
        r = self._fit(run, img, run.prev, tracking=True)
        res.fit_seconds += time.perf_counter() - tf
        res.fits += 1
        cues = (r.error, run.reference(), r.mahalanobis / np.sqrt(self.k), jump_fraction(r.shape, run.prev))
        code, bad = decide(*cues, None, th)
        # the detector's agreement can only make a tracked frame uncertain: checked on those alone
        if code == STATUS["tracked"] and self.opt.detect_every and count % self.opt.detect_every == 0:
            det_iou = self._agreement(run, img, r.shape)
            if det_iou is not None:
                code, bad = decide(*cues, det_iou, th)
        if code == STATUS["tracked"] and beyond_picture(r.shape, img.shape[:2]):
            code = STATUS["uncertain"]
        run.uncertain_run = run.uncertain_run + 1 if code == STATUS["uncertain"] else 0
        if run.uncertain_run > th.max_uncertain_run:
            code = STATUS["failed"]
        if code == STATUS["failed"]:
            self._store(res, i, r, code, bad, keep_shape=False)
            run.prev = None
            run.uncertain_run = 0
            return
        self._store(res, i, r, code, bad)
        if code == STATUS["tracked"]:
            run.last_good = r.shape
        run.ref.add(r.error)  # uncertain fits too: the reference follows slow appearance drift
        run.prev = r.shape

    def _lost_step(self, run: _Run, i: int, img: np.ndarray) -> None:
        """Frame i while the face is lost: look for it, re-initialise where the model converges."""
        res = run.res
        tf = time.perf_counter()
        r, code, bad, found = self._reacquire(run, img)
        res.fit_seconds += time.perf_counter() - tf
        res.fits += run.reacquire_fits
        run.lost_frames += 1
        black, white = run.levels
        run.black_frames += int(img.max() < black + 12 * (white - black) / 255)
        if r is not None and code == STATUS["tracked"]:
            self._store(res, i, r, STATUS["uncertain"] if beyond_picture(r.shape, img.shape[:2]) else code, bad)
            run.ref.add(r.error)
            run.prev = run.last_good = r.shape
            run.lost = _Lost()
            return
        res.status[i] = STATUS["failed"] if found else STATUS["no_face"]
        res.landmarks[i] = np.nan
        res.fit_error[i] = np.nan if r is None else r.error
        res.badness[i] = bad

    def _reacquire(self, run: _Run, img: np.ndarray) -> tuple[FitResult | None, int, float, bool]:
        """Look for the face again: the best fit, its status (jump not judged) and whether a face is there.

        Fits come first, cheapest first: from the previous lost frame's best shape where the model nearly
        explained it (finest level), then coarse to fine from the last good shape (on every other frame once
        the face has been lost for a while: a long occlusion costs half, resuming one frame late at most).
        A tracked fit ends the search; an uncertain-level one (a face the model nearly explains) means the
        face is there and a detector box would only start the same fit, so the detector is not run.
        Otherwise the detector runs on every k-th lost frame (less often after repeated empty searches, at
        most every 4k-th), looking for a face of about the last good size (0.6x to 1.8x; any size while none
        was seen; with the frontal cascade only where it was seeing this face before it was lost), and its
        boxes are fitted. Nothing found here is stored as a track unless its own fit is judged tracked.
        """
        lost, last_good = run.lost, run.last_good
        lost.frames += 1
        reference = run.reference()
        best: tuple[FitResult | None, int, float] = (None, STATUS["failed"], np.inf)
        run.reacquire_fits = 0
        # after `lost_every_other` lost frames the last good shape is tried on every other frame only
        retry = lost.frames < self.opt.lost_every_other or lost.frames % 2 == 0
        for init, tracking in ((lost.recent, True), (last_good if retry else None, False)):
            if init is None:
                continue
            r = self._judged_fit(run, img, init, reference, tracking)
            if r[2] < best[2]:
                best = r
            if best[1] == STATUS["tracked"] or best[2] < 1.0:
                lost.recent = best[0].shape if best[1] != STATUS["tracked"] else None
                return best[0], best[1], best[2], True
        lost.recent = None
        if lost.frames >= lost.next_detect:
            lost.detections += 1
            size = None if last_good is None else float(np.ptp(last_good[:, 0]))
            lost.boxes = self.detector.detect(img, face_px=size, profile=not run.frontal_sees)
            lost.empty = 0 if len(lost.boxes) else lost.empty + 1
            every = self.opt.detect_lost_every
            lost.next_detect = lost.frames + min(every * 2 ** (lost.empty // 2), 4 * every)
            for box in lost.boxes[:3]:
                r = self._judged_fit(run, img, shape_from_box(self.model, box), reference, False)
                if r[2] < best[2]:
                    best = r
            if best[0] is not None and best[1] != STATUS["tracked"] and best[2] < 1.0:
                lost.recent = best[0].shape
        found = len(lost.boxes) > 0
        return best[0], best[1], float(best[2]) if np.isfinite(best[2]) else 9.0, found

    def _judged_fit(self, run: _Run, img: np.ndarray, init: np.ndarray, reference: float | None,
                    tracking: bool) -> tuple[FitResult, int, float]:
        """A fit from `init` (finest level only when tracking) with its status and badness (jump not judged)."""
        r = self._fit(run, img, init, tracking)
        run.reacquire_fits += 1
        code, bad = decide(r.error, reference, r.mahalanobis / np.sqrt(self.k), 0.0, None, run.th)
        return r, code, bad

    def _agreement(self, run: _Run, img: np.ndarray, shape: np.ndarray) -> float | None:
        """IoU of the detector's best box near the landmarks with their box (None if nothing detected)."""
        lb = landmark_box(shape)
        pad = lb[2:] * 0.6
        x0, y0 = np.maximum((lb[:2] - pad).astype(int), 0)
        x1, y1 = (lb[:2] + lb[2:] + pad).astype(int)
        crop = img[y0:y1, x0:x1]
        if crop.size == 0:
            return 0.0
        boxes = self.agree_detector.detect(crop, face_px=float(lb[2]), spread=(0.75, 1.35))
        run.frontal_sees = len(boxes) > 0
        if len(boxes) == 0:
            return None  # detectors miss faces; absence is not disagreement
        boxes[:, :2] += [x0, y0]
        expect = landmark_box(shape_from_box(self.model, boxes[0]))
        return float(iou(lb, expect[None])[0])

    @staticmethod
    def _store(res: StreamResult, i: int, r: FitResult, code: int, bad: float, keep_shape: bool = True) -> None:
        """Write one frame's outcome into the result arrays."""
        res.status[i] = code
        res.fit_error[i] = r.error
        res.iterations[i] = r.iterations
        res.badness[i] = bad
        res.landmarks[i] = r.shape if keep_shape else np.nan
        res.point_source[i] = code if keep_shape else STATUS["none"]


@dataclass
class _Lost:
    """Where the search for a lost face stands (reset whenever tracking resumes)."""

    frames: int = -1  # lost frames so far, minus one
    next_detect: int = 0  # lost frame count at which the detector runs next
    detections: int = 0
    empty: int = 0  # detector runs in a row that found nothing
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    recent: np.ndarray | None = None  # the previous lost frame's best shape, where the model nearly explained it


@dataclass
class _Run:
    """The state of one tracking run: results, the error reference and where the search for the face stands."""

    res: StreamResult
    ref: ErrorReference
    th: Thresholds
    levels: tuple[int, int] = (0, 255)  # the frames' black and white grey levels (studio-range luma: 16, 235)
    prev: np.ndarray | None = None  # the shape the next frame starts from (None: lost)
    last_good: np.ndarray | None = None  # the last tracked shape
    uncertain_run: int = 0
    lost_frames: int = 0
    black_frames: int = 0
    reacquire_fits: int = 0  # fits the last search made
    frontal_sees: bool = False  # whether the last agreement check's frontal cascade found this face
    lost: _Lost = field(default_factory=_Lost)

    def reference(self) -> float | None:
        """The stream's current reference fit error (None until enough frames were accepted)."""
        return self.ref.value(self.th.error_floor, self.th.reference_min_frames)


def _frame_order(status: np.ndarray, start: int, stop: int, backward: bool, from_edits: bool) -> list[int]:
    """Frames in tracking order: a forward run from an edit after `start` first goes back from it."""
    edited = np.flatnonzero(np.isin(status[start:stop], EDITED)) + start
    if not backward and from_edits and len(edited) and edited[0] > start:
        a = int(edited[0])
        return list(range(a, start - 1, -1)) + list(range(a + 1, stop))
    return list(range(stop - 1, start - 1, -1)) if backward else list(range(start, stop))


def _empty(n_frames: int, n: int, existing: dict[str, np.ndarray] | None) -> StreamResult:
    """Result arrays, starting from the stored ones where given (so edits and other ranges survive)."""
    res = StreamResult(np.full((n_frames, n, 2), np.nan, np.float32), np.full(n_frames, np.nan, np.float32),
                       np.zeros(n_frames, np.uint8), np.zeros(n_frames, np.uint16),
                       np.zeros((n_frames, n), np.uint8), np.full(n_frames, np.nan, np.float32))
    if existing:
        for key in ("landmarks", "fit_error", "status", "iterations", "point_source", "badness"):
            if key in existing and existing[key] is not None and len(existing[key]) == n_frames:
                arr = getattr(res, key)
                if arr.shape == existing[key].shape:
                    arr[...] = existing[key]
    return res


def _check_frame(img: np.ndarray, frame_hw: tuple[int, int] | None, index: int) -> None:
    """Refuse a frame of the wrong size (the model and calibration belong to one frame size)."""
    if frame_hw is not None and tuple(img.shape[:2]) != tuple(frame_hw):
        raise InputError(f"frame {index} is {img.shape[1]}x{img.shape[0]} px but the stream is "
                         f"{frame_hw[1]}x{frame_hw[0]} px", hint="re-export the video at one frame size")
