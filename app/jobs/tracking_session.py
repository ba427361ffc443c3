"""The tracking workspace's model (Qt-free): one take and subject, its camera streams, edits, queue, views.

Every edit goes through the project's journal and is applied to the in-memory arrays only after the
journal has it on disk, so what the GUI shows as saved has been fsynced. The store itself is updated at
checkpoints (before a rebuild or re-track, and when the project closes), and on every open.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from capture.calibration_store import load_cameras
from capture.edits import read_annotation_kinds, read_annotations
from capture.project import Project
from capture.store import STATUS
from geometry.camera import Camera
from geometry.errors import InputError
from tracking.markup import project_markup
from tracking.review_queue import QueueItem, bad_frames
from tracking.suggest import suggest_frames


@dataclass
class Stream:
    """One camera stream's arrays (views into memory, mirrored from the store plus journalled edits)."""

    camera: str
    landmarks: np.ndarray  # frames x P x 2 px
    status: np.ndarray  # frames uint8
    fit_error: np.ndarray  # frames
    point_source: np.ndarray  # frames x P uint8
    annotated: set[int] = field(default_factory=set)
    kinds: dict[int, str] = field(default_factory=dict)  # annotated frame -> manual / auto / accepted / corrected


class TrackingSession:
    """What the Tracking panel works on; every mutating method returns once the edit is durable."""

    def __init__(self, project: Project, take: str, subject: str, n_points: int | None = None) -> None:
        self.project = project
        self.take = project.take(take)
        self.subject = subject
        self.cameras = project.config.rig.camera_names(subject)
        if not self.cameras:
            raise InputError(f"subject {subject!r} has no cameras in the rig")
        self.frames = int(self.take.frames)
        self.n_points = n_points or project_markup(project).n_points  # until a stored stream says otherwise
        self.streams = {c: self._load(c) for c in self.cameras}
        self.exclusions = self._load_exclusions()
        try:
            cams = load_cameras(project.store)
        except (InputError, KeyError):
            cams = {}
        self.calibration: dict[str, Camera] = {c: cams[c] for c in self.cameras if c in cams}

    # -- loading --------------------------------------------------------------------------------
    def _load(self, camera: str) -> Stream:
        key = f"takes/{self.take.name}/{camera}"
        with self.project.store.read() as f:
            g = f.get(key)
            if g is not None and "landmarks" in g:
                lm = g["landmarks"][...].astype(np.float64)
                self.n_points = lm.shape[1]
                st = g["status"][...] if "status" in g else np.zeros(len(lm), np.uint8)
                fe = g["fit_error"][...].astype(float) if "fit_error" in g else np.full(len(lm), np.nan)
                ps = g["point_source"][...] if "point_source" in g else np.zeros(lm.shape[:2], np.uint8)
            else:
                lm = np.full((self.frames, self.n_points, 2), np.nan)
                st = np.zeros(self.frames, np.uint8)
                fe = np.full(self.frames, np.nan)
                ps = np.zeros((self.frames, self.n_points), np.uint8)
            keys, _ = read_annotations(f, camera)
            kinds = read_annotation_kinds(f, camera)
        mine = {int(k.split(":")[1]): kind for k, kind in zip(keys, kinds) if k.split(":")[0] == self.take.name}
        return Stream(camera, lm, st.copy(), fe, ps.copy(), set(mine), mine)

    def _load_exclusions(self) -> np.ndarray:
        arr = self.project.store.array(f"takes/{self.take.name}/exclusions")
        return np.zeros((0, 2), np.int64) if arr is None else arr

    def reload(self) -> None:
        """Re-read every stream from the store (after a re-track wrote it)."""
        self.project.checkpoint()
        self.streams = {c: self._load(c) for c in self.cameras}
        self.exclusions = self._load_exclusions()

    # -- edits (journal first, then memory) -----------------------------------------------------
    def move_points(self, camera: str, frame: int, points: list[int] | np.ndarray, xy: np.ndarray,
                    source: str = "corrected") -> int:
        """Move landmarks of one frame; returns the journal sequence number once it is on disk."""
        idx = [int(i) for i in np.atleast_1d(points)]
        xy = np.asarray(xy, float).reshape(len(idx), 2)
        seq = self.project.journal.append("set_points", take=self.take.name, camera=camera, frame=int(frame),
                                          points=idx, xy=xy.tolist(), n_points=self.n_points,
                                          frames=self.frames, source=source)
        s = self.streams[camera]
        s.landmarks[frame, idx] = xy
        s.point_source[frame, idx] = STATUS[source]
        s.status[frame] = STATUS[source]
        if source == "corrected" and s.kinds.get(int(frame)) in ("auto", "accepted", "corrected"):
            seq = self._set_annotation(camera, frame, "corrected")  # a proposal a wrangler moved
        return seq

    def _set_annotation(self, camera: str, frame: int, kind: str) -> int:
        """(Re-)add a frame's current landmarks to the training set as an annotation of `kind`."""
        s = self.streams[camera]
        seq = self.project.journal.append("add_annotation", take=self.take.name, camera=camera, frame=int(frame),
                                          xy=s.landmarks[frame].tolist(), kind=kind)
        s.annotated.add(int(frame))
        s.kinds[int(frame)] = kind
        return seq

    def accept_annotation(self, camera: str, frame: int) -> int:
        """Approve a proposed (auto) annotation as it is."""
        if self.streams[camera].kinds.get(int(frame)) != "auto":
            raise InputError(f"frame {frame} of {camera} has no proposed landmarks to accept",
                             hint="propose landmarks first, or pick a frame listed as auto")
        return self._set_annotation(camera, frame, "accepted")

    def restore_points(self, camera: str, frame: int, points: list[int], xy: np.ndarray,
                       sources: np.ndarray, frame_status: int) -> int:
        """Undo helper: put points back with their previous provenance codes and frame status."""
        names = {v: k for k, v in STATUS.items()}
        seq = 0
        for code in sorted(set(int(c) for c in sources)):
            sel = [p for p, c in zip(points, sources) if int(c) == code]
            sub = np.asarray(xy)[[points.index(p) for p in sel]]
            seq = self.move_points(camera, frame, sel, sub, source=names.get(code, "none"))
        self.streams[camera].status[frame] = frame_status
        seq = self.project.journal.append("set_status", take=self.take.name, camera=camera, start=int(frame),
                                          stop=int(frame) + 1, status=names.get(int(frame_status), "none"))
        return seq

    def add_annotation(self, camera: str, frame: int) -> int:
        """Add this frame's current landmarks to the stream's training set."""
        lm = self.streams[camera].landmarks[frame]
        if not np.isfinite(lm).all():
            raise InputError(f"frame {frame} of {camera} has missing landmarks",
                             hint="place every point before adding the frame to the training set")
        seq = self.project.journal.append("add_annotation", take=self.take.name, camera=camera, frame=int(frame),
                                          xy=lm.tolist())
        self.streams[camera].annotated.add(int(frame))
        self.streams[camera].kinds[int(frame)] = "manual"
        return seq

    def remove_annotation(self, camera: str, frame: int) -> int:
        """Take a frame out of the training set."""
        seq = self.project.journal.append("remove_annotation", take=self.take.name, camera=camera,
                                          frame=int(frame))
        self.streams[camera].annotated.discard(int(frame))
        self.streams[camera].kinds.pop(int(frame), None)
        return seq

    def set_exclusion(self, start: int, stop: int, reason: str = "", excluded: bool = True) -> int:
        """Exclude frames [start, stop) of the take from everything downstream (or clear that)."""
        if not 0 <= start < stop <= self.frames:
            raise InputError(f"span {start}-{stop} is outside the take (0-{self.frames})")
        seq = self.project.journal.append("set_exclusion", take=self.take.name, start=int(start), stop=int(stop),
                                          reason=reason, excluded=bool(excluded))
        if excluded:
            self.exclusions = np.vstack([self.exclusions, [[start, stop]]])
        else:
            keep = [(a, b) for a, b in self.exclusions if b <= start or a >= stop]
            self.exclusions = np.asarray(keep, np.int64).reshape(-1, 2)
        return seq

    def excluded(self, frame: int) -> bool:
        """Whether a frame lies in an excluded span."""
        return bool(any(a <= frame < b for a, b in self.exclusions))

    # -- review ---------------------------------------------------------------------------------
    def queue(self) -> list[QueueItem]:
        """The ranked bad-frame queue over this subject's streams (cross-view error included if calibrated)."""
        streams = {}
        reproj = self.reprojection_errors() if len(self.calibration) >= 2 else {}
        for c, s in self.streams.items():
            streams[c] = {"landmarks": s.landmarks, "status": s.status, "fit_error": s.fit_error,
                          "reproj_px": reproj.get(c)}
        return bad_frames(streams, self.exclusions)

    def suggestions(self, camera: str, k: int = 10) -> list[tuple[int, float]]:
        """Frames most worth annotating in a stream (least like its current training set)."""
        s = self.streams[camera]
        with self.project.store.read() as f:
            keys, stored = read_annotations(f, camera)
        others = [i for i, k in enumerate(keys) if k.split(":")[0] != self.take.name]
        mine = s.landmarks[sorted(s.annotated)] if s.annotated else np.zeros((0, self.n_points, 2))
        training = np.concatenate([np.asarray(stored, float)[others].reshape(-1, self.n_points, 2), mine])
        exclude = np.zeros(self.frames, bool)
        for a, b in self.exclusions:
            exclude[a:b] = True
        exclude[list(s.annotated)] = True
        return suggest_frames(s.landmarks, training, s.status, k, exclude)

    # -- across views ---------------------------------------------------------------------------
    def _views(self, cams: list[str], frames: slice | int) -> tuple[list[Camera], np.ndarray]:
        uv = np.stack([self.streams[c].landmarks[frames] for c in cams])
        return [self.calibration[c] for c in cams], uv

    def reproject(self, frame: int) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
        """Triangulate a frame's points from the calibrated views; their reprojection and error per view."""
        from geometry.triangulate import triangulate

        cams = [c for c in self.cameras if c in self.calibration]
        if len(cams) < 2:
            return {}, {}
        cameras, uv = self._views(cams, frame)
        X = triangulate(cameras, uv, refine_iterations=1).points_mm
        reproj = {c: cam.project(X) for c, cam in zip(cams, cameras)}
        err = {c: np.linalg.norm(reproj[c] - self.streams[c].landmarks[frame], axis=-1) for c in cams}
        return reproj, err

    def reprojection_errors(self) -> dict[str, np.ndarray]:
        """Per camera and frame, the median reprojection error (px) against the other views."""
        from geometry.triangulate import triangulate

        cams = [c for c in self.cameras if c in self.calibration]
        cameras, uv = self._views(cams, slice(None))
        X = triangulate(cameras, uv, refine_iterations=0).points_mm
        out = {}
        for v, (c, cam) in enumerate(zip(cams, cameras)):
            e = np.linalg.norm(cam.project(X) - uv[v], axis=-1)
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)   # a frame no view saw: NaN, as meant
                out[c] = np.nanmedian(np.where(np.isfinite(e), e, np.nan), axis=1)
        return out

    def epipolar_curve(self, cam_from: str, cam_to: str, uv: np.ndarray, depths_mm: tuple = (300.0, 6000.0),
                       samples: int = 64) -> np.ndarray:
        """Image of the ray through pixel `uv` of one camera in another (a curve under lens distortion)."""
        from geometry.epipolar import epipolar_curve

        return epipolar_curve(self.calibration[cam_from], self.calibration[cam_to], uv, depths_mm, samples)

    def flagged_views(self, frame: int, threshold_px: float = 4.0) -> list[str]:
        """Views whose points disagree with the other two (median reprojection error over threshold)."""
        _, err = self.reproject(frame)
        return [c for c, e in err.items() if np.nanmedian(e) > threshold_px]
