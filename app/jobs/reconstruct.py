"""Reconstruction stage: tracked 2D landmarks -> 3D shapes -> head pose + deformation -> shape PCA, per subject.

Reads the calibration (capture.calibration_store) and /takes/<take>/<camera>/landmarks; writes, in one store
transaction, per take and subject shape3d, reproj_err_px, views, pose, pose_valid, deformation, pca, and per
subject the neutral reference and the shape PCA (docs/store.md, "Reconstruction").

Head frame. Pose is relative to the subject's neutral reference, expressed in the subject's *seat frame*:
the axes of the subject's centre camera (x image-right = the subject's left, through the ears; y down; z from
the camera into the head, so nod is about x, as thesis Fig. 6.1) with its origin at the neutral head centroid.
Settings (project.toml [stages.reconstruct]): reference = "auto" | {subject: {take, start, stop}},
reference_frames (10), stable = {subject: [indices]} (default: the markup's stable_points, for iBUG 27-30, 36, 39,
42, 45; chosen from the data for a markup without them), pca_components (8), smoothing_hz (0 = off),
refine_iterations, outlier_px, weak_view_weight (0.3: a frame's uncertain views count 0.3 where a confident view
sees it too), robust_px (0.5: one reweighting by each view's reprojection error in the frame; 0 = off).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

import numpy as np

from app.jobs.base import JobContext
from app.jobs.settings import RANGE
from app.jobs.stage import (
    StageResult,
    StageSettings,
    process_alive,
    read_record,
    record_path,
    save_record,
    to_json_text,
)
from capture.project import Project
from capture.store import STATUS, write_array
from geometry.camera import Camera
from geometry.errors import InputError
from geometry.pose import (
    HeadPose,
    neutral_reference,
    pose_statistics,
    separate,
    window_spread_mm,
)
from geometry.shape_pca import ShapePCA
from geometry.smoothing import lowpass
from geometry.triangulate import Triangulation, triangulate

STAGE = "reconstruct"


@dataclass
class Settings(StageSettings):
    """project.toml [stages.reconstruct]; `reference` and `stable` are per-subject tables; `takes`: which
    takes a run reconstructs (None: all)."""

    TABLE: ClassVar[str] = STAGE
    reference: str | dict[str, dict[str, Any]] = "auto"
    reference_frames: int = 10
    stable: dict[str, list[int]] = field(default_factory=dict)
    pca_components: int = 8
    smoothing_hz: float = 0.0
    refine_iterations: int = 1
    outlier_px: float = 4.0
    robust_px: float = 0.5  # a second triangulation, each view and frame reweighted by its reprojection error (0: off)
    # weight of a frame's uncertain/interpolated views where a confident one sees it too (0 would leave one view)
    weak_view_weight: float = field(default=0.3, metadata={RANGE: (1e-3, 1.0)})
    single_view_fill: bool = True  # frames only one view sees get a monocular pose (app/jobs/reconstruct_mono)
    mono_smoothing_hz: float = 6.0  # temporal smoothing of monocular poses (0 = off)
    takes: list[str] | None = None

    def parameters(self) -> dict[str, Any]:
        """The settings recorded in the outputs' provenance (not `takes` or `extra`)."""
        return {k: v for k, v in self.to_dict().items() if k in PARAMETERS}


@dataclass
class Result(StageResult):
    """Per take and subject the reprojection error, counts and pose statistics; per subject the reference
    span, stable points and shape PCA (see `report`)."""

    takes: dict[str, dict[str, Any]] = field(default_factory=dict)
    subjects: dict[str, dict[str, Any]] = field(default_factory=dict)

    def arrays(self, project: Project, take: str, subject: str) -> dict[str, Any] | None:
        """What the Reconstruction panel draws of one take and subject: the stored arrays (read_take), the
        subject's audio, the reference shape's Delaunay mesh edges and the pose statistics; None when that take
        was never reconstructed."""
        d = read_take(project, take, subject)
        if d is None:
            return None
        if d["audio"] is None:
            d["audio"] = subject_audio(project, take, subject)
        d["edges"] = mesh_edges(d["reference"])
        pose = d["pose"].astype(float)
        d["pose_statistics"] = pose_statistics(pose[:, :3], pose[:, 3:])
        d["pose_flags"] = pose_flags(pose)
        return d


def pose_flags(pose: np.ndarray) -> list[dict[str, Any]]:
    """Suspicious frames of a take's pose (T x 6, NaN rows: no pose) as plain values for the panel:
    [{first, last, frames, jump_deg, axis, reason}], e.g. reason "nod jumps 20.3° beside a 12-frame gap"
    (geometry.pose_spikes: a rotation step over max(5°, 6 x the take's median step))."""
    from geometry.pose_spikes import pose_spikes

    return [{"first": f.first, "last": f.last, "frames": f.frames, "jump_deg": f.jump_deg, "axis": f.axis,
             "reason": f.reason} for f in pose_spikes(np.asarray(pose, float)[:, :3])]


PARAMETERS = tuple(k for k in asdict(Settings()) if k not in ("extra", "takes"))
EXCLUDED = (STATUS["failed"], STATUS["no_face"], STATUS["occluded"])
STABLE_SAMPLE_FRAMES = 2000  # frames, spread over the takes, that stable points are chosen from


@dataclass
class SubjectResult:
    """Everything reconstructed for one subject over the takes."""

    subject: str
    cameras: list[str]
    seat_R: np.ndarray  # seat -> world rotation (3x3)
    seat_origin_mm: np.ndarray  # (3,) world
    reference: np.ndarray  # (M, 3) seat frame, centred
    reference_span: dict[str, Any]
    stable: list[int]
    tri: dict[str, Triangulation] = field(default_factory=dict)
    pose: dict[str, HeadPose] = field(default_factory=dict)
    pca: ShapePCA | None = None
    pca_rms_mm: float = float("nan")


def load_calibration(project: Project, cameras: list[str],
                     fallback: dict[str, Camera] | None = None) -> dict[str, Camera]:
    """Calibrated cameras by name (InputError naming the store if any is missing); `fallback` is for tests."""
    from capture.calibration_store import load_cameras

    try:
        cams = load_cameras(project.store)
    except (InputError, KeyError):
        cams = {}
    if fallback:
        cams = {**fallback, **cams}
    missing = [c for c in cameras if c not in cams]
    if missing:
        raise InputError(f"no calibration for camera(s) {', '.join(missing)}", path=project.store.path,
                         hint="run `headpose calibrate PROJECT` first")
    return {c: cams[c] for c in cameras}


def load_landmarks(project: Project, take: str, camera: str, frames: int) -> np.ndarray:
    """Tracked landmarks (frames, M, 2) px of one stream, NaN where absent or marked failed/occluded."""
    base = f"/takes/{take}/{camera}"
    with project.store.read() as f:
        if f"{base}/landmarks" not in f:
            raise InputError(f"take {take}: camera {camera} has no tracked landmarks", path=project.store.path,
                             hint="run `headpose track PROJECT` first")
        lm = np.array(f[f"{base}/landmarks"][()], dtype=float)
        status = f[f"{base}/status"][()] if f"{base}/status" in f else None
        source = f[f"{base}/point_source"][()] if f"{base}/point_source" in f else None
    if lm.ndim != 3 or lm.shape[-1] != 2:
        raise InputError(f"take {take}: {base}/landmarks has shape {lm.shape}, expected frames x points x 2",
                         path=project.store.path)
    if status is not None and len(status) == len(lm):
        lm[np.isin(status, EXCLUDED)] = np.nan
    if source is not None and source.shape == lm.shape[:2]:
        lm[np.isin(source, EXCLUDED)] = np.nan
    n = max(frames, len(lm))
    out = np.full((n, lm.shape[1], 2), np.nan)
    out[: len(lm)] = lm
    return out


WEAK = (STATUS["uncertain"], STATUS["interpolated"])  # a view's landmarks that are a guess, not a confident fit


def load_status(project: Project, take: str, camera: str) -> np.ndarray | None:
    """One stream's per-frame tracking status (uint8, capture.store.STATUS), or None when it has none."""
    with project.store.read() as f:
        key = f"/takes/{take}/{camera}/status"
        return np.asarray(f[key][()]) if key in f else None


def status_weights(lms: list[np.ndarray], statuses: list[np.ndarray | None], weak_weight: float = 0.3,
                   ) -> np.ndarray:
    """(V, frames) triangulation weights from each view's tracking status: 1 for a confident fit (tracked,
    annotated, corrected), `weak_weight` for a weak one (uncertain, interpolated) wherever a confident view sees
    the frame too, and 1 where none does (weak views are then the best there is, equally).

    Weak views' landmarks are off by 0.4-1 px on the demo against 0.15 px for confident ones: at weight 1 they
    pull the point, and so the head pose; dropped (weight 0) they also take their baseline away, and a frame
    left to two close cameras gets a poorer depth. A small weight keeps their geometry and little of their error.
    """
    n = max(len(x) for x in lms)
    weak = np.zeros((len(lms), n), bool)
    sure = np.zeros((len(lms), n), bool)  # seen, with a status neither weak nor failed/occluded
    for i, (lm, stt) in enumerate(zip(lms, statuses, strict=True)):
        sure[i, : len(lm)] = np.isfinite(lm).all(-1).any(-1)
        if stt is not None:
            k = min(len(stt), len(lm))
            weak[i, :k] = np.isin(stt[:k], WEAK)
            sure[i, :k] &= ~np.isin(stt[:k], (*WEAK, *EXCLUDED))
    any_sure = sure.any(0)
    return np.where(weak & any_sure[None], float(weak_weight), 1.0)


def seat_frame(rig, subject: str, cams: dict[str, Camera]) -> np.ndarray:
    """Seat -> world rotation: the axes of the subject's centre camera (or its first camera)."""
    specs = [c for c in rig.cameras if c.subject == subject]
    centre = next((c for c in specs if c.position == "centre"), specs[0])
    return cams[centre.name].R.T


def triangulate_take(project: Project, take: str, subject: str, cams: dict[str, Camera],
                     st: Settings, landmarks: dict[str, np.ndarray] | None = None) -> Triangulation:
    """Triangulate one subject in one take from all of its cameras (pairs merged, thesis Fig. 3.9)."""
    names = list(cams)
    frames = project.take(take).frames
    lms = [landmarks[c] if landmarks is not None else load_landmarks(project, take, c, frames) for c in names]
    weights = None
    if landmarks is None and float(st.weak_view_weight) != 1.0:
        weights = status_weights(lms, [load_status(project, take, c) for c in names], float(st.weak_view_weight))
    n = max(len(x) for x in lms)
    m = {x.shape[1] for x in lms}
    if len(m) != 1:
        raise InputError(f"take {take}: subject {subject}'s cameras track different numbers of points {sorted(m)}",
                         path=project.store.path, hint="use the same markup for every camera of a subject")
    uv = np.full((len(names), n, m.pop(), 2), np.nan)
    for i, x in enumerate(lms):
        uv[i, : len(x)] = x
    if weights is not None:
        weights = weights[:, :n]
    views = [cams[c] for c in names]
    tri = triangulate(views, uv, refine_iterations=int(st.refine_iterations), outlier_px=float(st.outlier_px),
                      weights=weights)
    c = float(st.robust_px or 0)
    if c > 0 and len(views) >= 3:  # with two views both always fit equally well: nothing to tell them apart
        w2 = (weights if weights is not None else 1.0) * robust_weights(tri.view_err_px, c)
        tri = triangulate(views, uv, refine_iterations=int(st.refine_iterations), outlier_px=float(st.outlier_px),
                          weights=w2)
    return tri


def robust_weights(view_err_px: np.ndarray, scale_px: float) -> np.ndarray:
    """(V, frames) Cauchy weights 1 / (1 + (e / scale_px)^2) of each view's RMS reprojection error e (px) over a
    frame's points (view_err_px: V x frames x points; 1 where a view saw nothing): one reweighting step, so a view
    that disagrees with the others in a frame counts less there."""
    err = np.asarray(view_err_px, float)
    seen = np.isfinite(err)
    n = seen.sum(-1)
    e = np.sqrt(np.where(seen, err * err, 0.0).sum(-1) / np.maximum(n, 1))
    return np.where(n > 0, 1.0 / (1.0 + (e / scale_px) ** 2), 1.0)


def manual_reference(st: Settings, subject: str, takes: list[str]) -> dict[str, Any] | None:
    """The neutral span {take, start, stop} set for `subject` in the settings, or None (choose it)."""
    ref = st.reference
    if not (isinstance(ref, dict) and subject in ref):
        return None
    span = dict(ref[subject])
    if span.get("take") not in takes:
        raise InputError(f"reference span of subject {subject} names unknown take {span.get('take')!r}",
                         hint=f"takes: {', '.join(takes)}")
    return {"take": span["take"], "start": int(span["start"]), "stop": int(span["stop"]), "auto": False}


def stillest_window(shapes: np.ndarray, length: int) -> tuple[float, int]:
    """(spread mm, first frame) of one take's lowest-motion complete window of `length` frames; inf if none."""
    spread = window_spread_mm(shapes, length)
    if spread.size and np.isfinite(spread).any():
        return float(spread.min()), int(np.argmin(spread))
    return np.inf, 0


def pick_reference(windows: dict[str, tuple[float, int]], length: int, subject: str) -> dict[str, Any]:
    """The stillest of the takes' windows (the first take on a tie): what choose_reference finds, from one
    (spread, start) per take, so takes can be triangulated one at a time."""
    best = (np.inf, None, 0)
    for take, (spread, start) in windows.items():
        if spread < best[0]:
            best = (spread, take, start)
    if best[1] is None:
        raise InputError(f"subject {subject}: no {length} consecutive frames with every point reconstructed",
                         hint="set [stages.reconstruct] reference_frames lower, or fix tracking gaps")
    return {"take": best[1], "start": best[2], "stop": best[2] + length, "auto": True, "spread_mm": best[0]}


def markup_stable_points(project: Project, n_points: int) -> list[int]:
    """The project markup's stable-point candidates when it has `n_points` points (iBUG 68's by default);
    empty (chosen from the data) otherwise."""
    from tracking.markup import markup_for

    return list(markup_for(project, n_points).stable_points)


def to_seat(res: SubjectResult, world_mm: np.ndarray) -> np.ndarray:
    """World shapes (..., M, 3) mm in the subject's seat frame."""
    return (world_mm - res.seat_origin_mm) @ res.seat_R


def fix_head_frame(project: Project, res: SubjectResult, span: dict[str, Any], span_world_mm: np.ndarray,
                   st: Settings, seat_sample: Any) -> None:
    """Seat origin, neutral reference and stable points of a subject, from the world shapes of the reference
    take; seat_sample() gives seat-frame frames to choose stable points from (only called when the markup
    has no default set: at most STABLE_SAMPLE_FRAMES of them are used, see choose_stable_points)."""
    raw_ref = span_world_mm[span["start"]: span["stop"]]
    if raw_ref.size and not np.isnan(raw_ref).any():
        res.seat_origin_mm = raw_ref.mean(axis=(0, 1))
    try:
        res.reference = neutral_reference(to_seat(res, span_world_mm), span["start"], span["stop"])
    except InputError as e:
        raise InputError(f"subject {res.subject}, take {span['take']}: {e}") from None
    res.reference_span = span
    M = res.reference.shape[0]
    stable = (st.stable or {}).get(res.subject)
    res.stable = [int(i) for i in stable] if stable else markup_stable_points(project, M)
    if not res.stable:
        from geometry.pose import choose_stable_points
        res.stable = choose_stable_points(seat_sample(), max_frames=STABLE_SAMPLE_FRAMES).indices


def run(ctx: JobContext, project: Project, settings: Settings | None = None, *,
        cameras: dict[str, Camera] | None = None,
        landmarks: dict[str, dict[str, np.ndarray]] | None = None) -> Result:
    """The stage contract: reconstruct the settings' takes (default all) for every subject in three passes per
    subject (triangulate, head frame, pose and shape PCA), write the store in one transaction, save the record.

    cameras: fallback calibration (tests, a demo's truth) used only for cameras the store lacks.
    landmarks: {take: {camera: (frames, M, 2)}} to use instead of the store's tracked landmarks (a demo).
    """
    st = settings if settings is not None else Settings.for_project(project)
    rig = project.config.rig
    all_takes = list(project.config.takes)
    takes = st.takes or all_takes
    for t in takes:
        if t not in project.config.takes:
            raise InputError(f"unknown take {t!r}", hint=f"takes: {', '.join(all_takes) or 'none'}")
    if not takes:
        raise InputError("the project has no takes", path=project.root, hint="ingest footage first")
    from app.jobs import reconstruct_mono

    if all(len(rig.camera_names(s.name)) == 1 for s in rig.subjects):  # one camera each: monocular pose
        out = reconstruct_mono.reconstruct_one_camera(project, ctx, takes, st, cameras, landmarks)
        return save_record(project, "reconstruct", Result(**out))
    for s in rig.subjects:
        if len(rig.camera_names(s.name)) < 2:
            raise InputError(f"reconstruction needs two calibrated views of subject {s.name}; the rig gives it "
                             f"{len(rig.camera_names(s.name))} camera ({', '.join(rig.camera_names(s.name))})",
                             hint="use the 2D tracks (headpose export landmarks), or add a second camera")
    with Scratch(project.root) as scratch:
        subjects: dict[str, tuple[SubjectResult, dict[str, dict[str, Any]]]] = {}
        fills: dict[str, dict[str, dict[str, np.ndarray]]] = {}  # frames only one view sees (monocular)
        for i, s in enumerate(rig.subjects):
            names = rig.camera_names(s.name)
            cams = load_calibration(project, names, cameras)
            sub = ctx.sub(0.8 * i / len(rig.subjects), 0.8 * (i + 1) / len(rig.subjects))
            lm = None if landmarks is None else {t: {c: landmarks[t][c] for c in names} for t in takes}
            passes = triangulate_pass(project, s.name, takes, cams, st, sub, lm, scratch)
            subjects[s.name] = (head_frame_pass(project, s.name, cams, st, passes, scratch), passes)
            fills[s.name] = reconstruct_mono.single_view_fills(project, subjects[s.name][0], takes, cams, st,
                                                               scratch, lm)
        with project.store.transaction() as f:
            out: dict[str, Any] = {"takes": {}, "subjects": {}}
            for i, (res, passes) in enumerate(subjects.values()):
                sub = ctx.sub(0.8 + 0.2 * i / len(subjects), 0.8 + 0.2 * (i + 1) / len(subjects))
                pose_pass(f, res, passes, st, scratch, sub, out)
                reconstruct_mono.write_fills(f, res.subject, fills[res.subject], out)
    ctx.report(1.0, "reconstruction done")
    return save_record(project, "reconstruct", Result(**out))



def mesh_edges(reference: np.ndarray | None) -> np.ndarray:
    """The edges (E x 2 point indices) of the Delaunay triangulation of a reference shape's front view (x, y);
    none for a missing or degenerate (collinear) shape."""
    from scipy.spatial import Delaunay

    from capture.animation import mesh_edges as edges_of

    if reference is None or len(reference) < 3 or not np.isfinite(reference).all():
        return np.zeros((0, 2), int)
    try:
        return edges_of(Delaunay(np.asarray(reference)[:, :2]).simplices)
    except Exception:  # noqa: BLE001 - scipy's QhullError: a degenerate markup is drawn as points only
        return np.zeros((0, 2), int)


def subject_audio(project: Project, take: str, subject: str) -> np.ndarray | None:
    """The subject's audio on the take clock (16 kHz) from the store or the take's media, None without any."""
    from app.jobs.corpus import take_audio

    if subject not in project.take(take).audio and not project.store.exists(f"/takes/{take}/audio/{subject}"):
        return None
    try:
        return take_audio(project, take, subject)
    except (InputError, OSError):
        return None


def suggest_reference(ctx: JobContext, project: Project, take: str, subject: str, length: int,
                      k: int | None = None) -> dict[str, Any]:
    """A job: the lowest-motion neutral span of `length` frames of one take and the stillest, best spread
    stable points (k of them, None: as many as fix the rotation best), with their rigidity, conditioning and
    coverage (the Reconstruction panel's Suggest, run off the GUI thread)."""
    from geometry.pose import choose_stable_points, suggest_neutral_span

    d = read_take(project, take, subject)
    if d is None:
        raise InputError(f"take {take} has no reconstruction of subject {subject}", hint="reconstruct it first")
    seat = d["seat"].astype(float)
    ctx.report(0.1, "neutral span")
    start, stop = suggest_neutral_span(seat, max(2, int(length)))
    ctx.report(0.4, "stable points")
    choice = choose_stable_points(seat, k=k)
    ctx.report(1.0, "suggested")
    return {"start": int(start), "stop": int(stop), "stable": [int(i) for i in choice.indices],
            "rigidity_mm": float(choice.rigidity_mm), "conditioning": float(choice.conditioning),
            "coverage": float(choice.coverage)}


def load(project: Project) -> Result | None:
    """What the last reconstruction wrote (its report), None when the project was never reconstructed or an
    output is gone; a store reconstructed before runs kept records gives the takes and subjects with a pose,
    without scores."""
    res = read_record(project, "reconstruct", Result)
    if res is not None or record_path(project, "reconstruct").exists():
        return res  # a record whose outputs are gone reads None
    subjects = [s.name for s in project.config.rig.subjects]
    with project.store.read() as f:
        posed = {t: {s: {} for s in subjects if f"/takes/{t}/{s}/pose" in f} for t in project.config.takes}
    posed = {t: v for t, v in posed.items() if v}
    return Result(takes=posed) if posed else None


def read_take(project: Project, take: str, subject: str) -> dict[str, Any] | None:
    """One take and subject's shape3d, pose, deformation, pose_sigma (deg, monocular frames; else None), the
    subject's reference, seat frame, stable points and neutral span, and the seat-frame shapes; None when that
    take has no pose."""
    base, g = f"/takes/{take}/{subject}", f"/subjects/{subject}"
    store = project.store
    with store.read() as f:
        if f"{base}/pose" not in f:
            return None
        d = {k: f[f"{base}/{k}"][()] for k in ("shape3d", "pose", "deformation") if f"{base}/{k}" in f}
        d["pose_sigma"] = f[f"{base}/pose_sigma"][()] if f"{base}/pose_sigma" in f else None  # monocular frames
        d["reference"] = f[f"{g}/reference"][()] if f"{g}/reference" in f else None
        d["seat_R"] = f[f"{g}/seat_R"][()] if f"{g}/seat_R" in f else np.eye(3)
        d["seat_origin"] = f[f"{g}/seat_origin_mm"][()] if f"{g}/seat_origin_mm" in f else np.zeros(3)
        audio_key = f"/takes/{take}/audio/{subject}"
        d["audio"] = f[audio_key][()] if audio_key in f else None
    attrs = store.attrs(f"{g}/reference")
    d["stable"] = [int(i) for i in np.atleast_1d(attrs.get("stable_points", []))]
    d["span"] = attrs.get("reference_span") or {}
    d["seat"] = (d["shape3d"] - d["seat_origin"]) @ d["seat_R"]
    return d


class Scratch:
    """Per-take float64 arrays parked on disk between the passes of a whole-corpus reconstruction (.npy files,
    read back memory-mapped), in a hidden folder of the project that is deleted afterwards. The folder is
    named after the process; one left by a process that no longer runs (killed) is removed on the next run."""

    def __init__(self, root: Any) -> None:
        import os
        import tempfile

        self._remove_stale(root)
        self._dir = tempfile.TemporaryDirectory(prefix=f".reconstruct-scratch-{os.getpid()}-", dir=root)

    @staticmethod
    def _remove_stale(root: Any) -> None:
        """Delete scratch folders of reconstruction processes that died before cleaning up."""
        import os
        import shutil
        from pathlib import Path

        for d in Path(root).glob(".reconstruct-scratch-*-*"):
            pid = d.name.split("-")[2]
            if pid.isdigit() and int(pid) != os.getpid() and not process_alive(int(pid)):
                shutil.rmtree(d, ignore_errors=True)

    def __enter__(self) -> Scratch:
        return self

    def __exit__(self, *exc: Any) -> None:
        self._dir.cleanup()

    def _path(self, subject: str, take: str, name: str) -> str:
        """The file of one array."""
        import os

        return os.path.join(self._dir.name, f"{subject}.{take}.{name}.npy")

    def put(self, subject: str, take: str, **arrays: np.ndarray) -> None:
        """Park arrays of one subject and take."""
        for name, a in arrays.items():
            np.save(self._path(subject, take, name), np.ascontiguousarray(a))

    def get(self, subject: str, take: str, name: str) -> np.ndarray:
        """One parked array (memory-mapped, read-only)."""
        return np.load(self._path(subject, take, name), mmap_mode="r")

    def has(self, subject: str, take: str, name: str) -> bool:
        """Whether an array is parked."""
        import os

        return os.path.exists(self._path(subject, take, name))

    def drop(self, subject: str, take: str, *names: str) -> None:
        """Delete parked arrays no pass needs any more (disk use stays at about one pass's worth)."""
        import os

        for name in names:
            if self.has(subject, take, name):
                os.remove(self._path(subject, take, name))


def triangulate_pass(project: Project, subject: str, takes: list[str], cams: dict[str, Camera],
                     st: Settings, ctx: JobContext, landmarks: dict[str, dict[str, np.ndarray]] | None,
                     scratch: Scratch) -> dict[str, dict[str, Any]]:
    """Pass 1, one take at a time: triangulate, park the (smoothed) world shapes and what is written later;
    keep per take its point counts and errors for the report and, for an automatic reference, its stillest
    window."""
    length = int(st.reference_frames)
    auto = manual_reference(st, subject, takes) is None
    hz = float(st.smoothing_hz or 0)
    out = {}
    for i, take in enumerate(takes):
        ctx.report(i / len(takes), f"triangulating {take} {subject}")
        tri = triangulate_take(project, take, subject, cams, st, None if landmarks is None else landmarks[take])
        world = lowpass(tri.points_mm, hz, float(project.config.rig.frame_rate)) if hz > 0 else tri.points_mm
        raw = {"shape3d": tri.points_mm.astype(np.float32)} if hz > 0 else {}  # else shape3d = world
        scratch.put(subject, take, world=world, reproj_err_px=tri.reproj_err_px.astype(np.float32),
                    views=tri.views, **raw)
        out[take] = {"frames": len(world), "points": points_report(tri),
                     "window": stillest_window(world, length) if auto else None}
    return out


def head_frame_pass(project: Project, subject: str, cams: dict[str, Camera], st: Settings,
                    passes: dict[str, dict[str, Any]], scratch: Scratch) -> SubjectResult:
    """Between the passes: the seat frame, the neutral reference (from one take) and the stable points (from
    STABLE_SAMPLE_FRAMES spread over the takes, the ones choose_stable_points would sample)."""
    takes = list(passes)
    res = SubjectResult(subject, list(cams), seat_frame(project.config.rig, subject, cams), np.zeros(3),
                        np.zeros((0, 3)), {}, [])
    length = int(st.reference_frames)
    span = manual_reference(st, subject, takes) or pick_reference(
        {t: p["window"] for t, p in passes.items()}, length, subject)

    def seat_sample() -> np.ndarray:
        n = np.array([passes[t]["frames"] for t in takes])
        pick = np.linspace(0, n.sum() - 1, min(int(n.sum()), STABLE_SAMPLE_FRAMES)).round().astype(int)
        starts = np.concatenate([[0], np.cumsum(n)[:-1]])
        take_of = np.searchsorted(starts, pick, side="right") - 1
        return np.concatenate([to_seat(res, scratch.get(subject, takes[k], "world")[pick[take_of == k] - starts[k]])
                               for k in np.unique(take_of)])

    fix_head_frame(project, res, span, np.asarray(scratch.get(subject, span["take"], "world")), st, seat_sample)
    return res


def pose_pass(f: Any, res: SubjectResult, passes: dict[str, dict[str, Any]], st: Settings,
              scratch: Scratch, ctx: JobContext, out: dict[str, Any]) -> None:
    """Passes 2 and 3, one take at a time: separate pose, write the take, add its deformations to the shape
    statistics; fit the shape PCA; write each take's coefficients and the subject. f: the open transaction.
    Fills the report `out`."""
    from geometry.shape_pca import ShapeStats

    params = st.parameters()
    stats, resid_sum, resid_n = ShapeStats(), 0.0, 0
    for i, (take, p) in enumerate(passes.items()):
        ctx.report(0.7 * i / len(passes), f"pose {take} {res.subject}")
        world = np.asarray(scratch.get(res.subject, take, "world"))
        pose = separate(to_seat(res, world), res.reference, res.stable)
        a = {k: np.asarray(scratch.get(res.subject, take, k)) for k in ("reproj_err_px", "views")}
        raw = scratch.get(res.subject, take, "shape3d") if scratch.has(res.subject, take, "shape3d") else world
        write_take(f, take, res.subject, res.cameras, np.asarray(raw), a["reproj_err_px"], a["views"], pose, params)
        stats.update(pose.deformation_mm)
        scratch.put(res.subject, take, deformation=pose.deformation_mm)
        scratch.drop(res.subject, take, "world", "shape3d", "reproj_err_px", "views")
        resid = pose.stable_residual_mm[np.isfinite(pose.stable_residual_mm)]
        resid_sum, resid_n = resid_sum + float(resid.sum()), resid_n + resid.size
        out["takes"].setdefault(take, {})[res.subject] = take_report(p["points"], pose)
    if stats.count >= 2:
        res.pca = stats.fit(int(st.pca_components))
        err_mm2, n = 0.0, 0
        for i, take in enumerate(passes):
            ctx.report(0.7 + 0.3 * i / len(passes), f"shape coefficients {take} {res.subject}")
            deform = np.asarray(scratch.get(res.subject, take, "deformation"))
            e, k = res.pca.residual_sums(deform)
            err_mm2, n = err_mm2 + e, n + k
            write_coefficients(f, take, res.subject, res.pca, deform)
            scratch.drop(res.subject, take, "deformation")
        res.pca_rms_mm = float(np.sqrt(err_mm2 / n)) if n else float("nan")
    write_subject(f, res, params)
    out["subjects"][res.subject] = subject_report(res, resid_sum / resid_n if resid_n else None)


def write_subject(f: Any, r: SubjectResult, params: dict[str, Any]) -> None:
    """/subjects/<subject>: the neutral reference, the seat frame and the shape PCA."""
    g = f"/subjects/{r.subject}"
    ds = write_array(f, f"{g}/reference", r.reference.astype(np.float64), units="mm, head frame",
                     stage=STAGE, parameters=params)
    ds.attrs["stable_points"] = np.asarray(r.stable, np.int32)
    ds.attrs["reference_span"] = to_json_text(r.reference_span)
    write_array(f, f"{g}/seat_R", r.seat_R, units="seat->world rotation", stage=STAGE)
    write_array(f, f"{g}/seat_origin_mm", r.seat_origin_mm, units="mm, world", stage=STAGE)
    if r.pca is not None:
        p = f"{g}/shape_pca"
        write_array(f, f"{p}/mean", r.pca.mean.reshape(-1, 3), units="mm, head frame", stage=STAGE)
        write_array(f, f"{p}/components", r.pca.components, units="unit vectors", stage=STAGE)
        ds = write_array(f, f"{p}/std", r.pca.std, units="mm", stage=STAGE)
        write_array(f, f"{p}/explained", r.pca.explained, units="fraction of variance", stage=STAGE)
        ds.attrs["variance_kept"] = r.pca.variance_kept
        ds.attrs["reconstruction_rms_mm"] = r.pca_rms_mm


def write_take(f: Any, take: str, subject: str, cameras: list[str], points_mm: np.ndarray,
               reproj_err_px: np.ndarray, views: np.ndarray, pose: HeadPose, params: dict[str, Any]) -> None:
    """/takes/<take>/<subject>: points, their errors and views, pose and deformation (not the PCA values)."""
    b = f"/takes/{take}/{subject}"
    write_array(f, f"{b}/shape3d", points_mm.astype(np.float32), units="mm, world",
                stage=STAGE, parameters=params, cameras=cameras)
    write_array(f, f"{b}/reproj_err_px", reproj_err_px.astype(np.float32), units="px", stage=STAGE)
    write_array(f, f"{b}/views", views, units="bit mask of cameras (attr cameras)", stage=STAGE, cameras=cameras)
    write_array(f, f"{b}/pose", pose.pose6.astype(np.float32),
                units="nod, yaw, roll deg (R = Z.Y.X, Eq. 3.21); tx, ty, tz mm (seat frame)",
                stage=STAGE, parameters=params)
    write_array(f, f"{b}/pose_valid", pose.valid.astype(np.uint8), units="1 = pose computed", stage=STAGE)
    write_array(f, f"{b}/deformation", pose.deformation_mm.astype(np.float32), units="mm, head frame",
                stage=STAGE)
    write_array(f, f"{b}/stable_residual_mm", pose.stable_residual_mm.astype(np.float32), units="mm",
                stage=STAGE)


def write_coefficients(f: Any, take: str, subject: str, pca: ShapePCA, deformation_mm: np.ndarray) -> None:
    """/takes/<take>/<subject>/pca: the take's deformations in the shape model's whitened units."""
    write_array(f, f"/takes/{take}/{subject}/pca", pca.transform(deformation_mm).astype(np.float32),
                units="whitened (std units)", stage=STAGE)


def subject_report(r: SubjectResult, stable_residual_mm_mean: float | None) -> dict[str, Any]:
    """One subject's report entry: reference, stable points and their residual, the shape PCA."""
    return {
        "reference_span": r.reference_span, "stable_points": r.stable,
        "stable_residual_mm_mean": stable_residual_mm_mean,
        "pca_components": 0 if r.pca is None else int(len(r.pca.std)),
        "pca_variance_kept": None if r.pca is None else r.pca.variance_kept,
        "pca_reconstruction_rms_mm": None if r.pca is None else r.pca_rms_mm,
    }


def points_report(tri: Triangulation) -> dict[str, Any]:
    """Reprojection error (mean, p95 px) and point counts of one triangulated take."""
    e = tri.reproj_err_px[np.isfinite(tri.reproj_err_px)]
    return {"reproj_err_px_mean": float(e.mean()) if e.size else None,
            "reproj_err_px_p95": float(np.percentile(e, 95)) if e.size else None, "points": tri.counts}


def take_report(points: dict[str, Any], pose: HeadPose) -> dict[str, Any]:
    """One take and subject's report entry: points_report plus frame counts and pose statistics."""
    return {**points, "frames": pose.counts, "pose": pose_statistics(pose.angles_deg, pose.translation_mm)}
