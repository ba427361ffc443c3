"""Reconstruction stage: tracked 2D landmarks -> 3D shapes -> head pose + deformation -> shape PCA, per subject.

Reads the calibration (capture.calibration_store) and /takes/<take>/<camera>/landmarks; writes, in one store
transaction, per take and subject shape3d, reproj_err_px, views, pose, pose_valid, deformation, pca, and per
subject the neutral reference and the shape PCA (docs/store.md, "Reconstruction").

Head frame. Pose is relative to the subject's neutral reference, expressed in the subject's *seat frame*:
the axes of the subject's centre camera (x image-right = the subject's left, through the ears; y down; z from
the camera into the head, so nod is about x, as thesis Fig. 6.1) with its origin at the neutral head centroid.
Settings (project.toml [stages.reconstruction]): reference = "auto" | {subject: {take, start, stop}},
reference_frames (10), stable = {subject: [indices]} (default: the markup's stable_points, for iBUG 27-30, 36, 39,
42, 45; chosen from the data for a markup without them), pca_components (8), smoothing_hz (0 = off),
refine_iterations, outlier_px.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

import numpy as np

from app.jobs.base import JobContext
from app.jobs.stage import StageResult, StageSettings, read_record, save_record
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
from geometry.shape_pca import fit as fit_pca
from geometry.smoothing import lowpass
from geometry.triangulate import Triangulation, triangulate

STAGE = "reconstruction"


@dataclass
class Settings(StageSettings):
    """project.toml [stages.reconstruction]; `reference` and `stable` are per-subject tables; `takes`: which
    takes a run reconstructs (None: all)."""

    TABLE: ClassVar[str] = STAGE
    reference: str | dict[str, dict[str, Any]] = "auto"
    reference_frames: int = 10
    stable: dict[str, list[int]] = field(default_factory=dict)
    pca_components: int = 8
    smoothing_hz: float = 0.0
    refine_iterations: int = 1
    outlier_px: float = 4.0
    takes: list[str] | None = None


@dataclass
class Result(StageResult):
    """Per take and subject the reprojection error, counts and pose statistics; per subject the reference
    span, stable points and shape PCA (see `report`)."""

    takes: dict[str, dict[str, Any]] = field(default_factory=dict)
    subjects: dict[str, dict[str, Any]] = field(default_factory=dict)

    def arrays(self, project: Project, take: str, subject: str) -> dict[str, Any] | None:
        """The stored arrays of one take and subject (read_take; an earlier run may have written them), None
        when it was never reconstructed."""
        return read_take(project, take, subject)


DEFAULTS: dict[str, Any] = {k: v for k, v in asdict(Settings()).items() if k not in ("extra", "takes")}
EXCLUDED = (STATUS["failed"], STATUS["no_face"], STATUS["occluded"])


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


def settings(project: Project, **overrides: Any) -> dict[str, Any]:
    """Stage settings as a dict: defaults, then project.toml's [stages.reconstruction], then overrides."""
    return Settings.for_project(project, **overrides).to_dict()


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


def seat_frame(rig, subject: str, cams: dict[str, Camera]) -> np.ndarray:
    """Seat -> world rotation: the axes of the subject's centre camera (or its first camera)."""
    specs = [c for c in rig.cameras if c.subject == subject]
    centre = next((c for c in specs if c.position == "centre"), specs[0])
    return cams[centre.name].R.T


def triangulate_take(project: Project, take: str, subject: str, cams: dict[str, Camera],
                     st: dict[str, Any], landmarks: dict[str, np.ndarray] | None = None) -> Triangulation:
    """Triangulate one subject in one take from all of its cameras (pairs merged, thesis Fig. 3.9)."""
    names = list(cams)
    frames = project.take(take).frames
    lms = [landmarks[c] if landmarks is not None else load_landmarks(project, take, c, frames) for c in names]
    n = max(len(x) for x in lms)
    m = {x.shape[1] for x in lms}
    if len(m) != 1:
        raise InputError(f"take {take}: subject {subject}'s cameras track different numbers of points {sorted(m)}",
                         path=project.store.path, hint="use the same markup for every camera of a subject")
    uv = np.full((len(names), n, m.pop(), 2), np.nan)
    for i, x in enumerate(lms):
        uv[i, : len(x)] = x
    return triangulate([cams[c] for c in names], uv, refine_iterations=int(st["refine_iterations"]),
                       outlier_px=float(st["outlier_px"]))


def choose_reference(shapes: dict[str, np.ndarray], st: dict[str, Any], subject: str) -> dict[str, Any]:
    """The neutral span {take, start, stop}: from settings, or the lowest-motion complete span over the takes."""
    ref = st.get("reference", "auto")
    if isinstance(ref, dict) and subject in ref:
        span = dict(ref[subject])
        if span.get("take") not in shapes:
            raise InputError(f"reference span of subject {subject} names unknown take {span.get('take')!r}",
                             hint=f"takes: {', '.join(shapes)}")
        return {"take": span["take"], "start": int(span["start"]), "stop": int(span["stop"]), "auto": False}
    length = int(st.get("reference_frames", 10))
    best = (np.inf, None, 0)
    for take, s in shapes.items():
        spread = window_spread_mm(s, length)
        if spread.size and np.isfinite(spread).any() and spread.min() < best[0]:
            best = (float(spread.min()), take, int(np.argmin(spread)))
    if best[1] is None:
        raise InputError(f"subject {subject}: no {length} consecutive frames with every point reconstructed",
                         hint="set [stages.reconstruction] reference_frames lower, or fix tracking gaps")
    return {"take": best[1], "start": best[2], "stop": best[2] + length, "auto": True, "spread_mm": best[0]}


def markup_stable_points(project: Project, n_points: int) -> list[int]:
    """The project markup's stable-point candidates when it has `n_points` points (iBUG 68's by default);
    empty (chosen from the data) otherwise."""
    from tracking.markup import markup_for

    return list(markup_for(project, n_points).stable_points)


def reconstruct_subject(project: Project, subject: str, takes: list[str], cams: dict[str, Camera],
                        st: dict[str, Any], ctx: JobContext,
                        landmarks: dict[str, dict[str, np.ndarray]] | None = None) -> SubjectResult:
    """Triangulate, separate pose and fit the shape model for one subject over `takes`."""
    names = list(cams)
    res = SubjectResult(subject, names, np.eye(3), np.zeros(3), np.zeros((0, 3)), {}, [])
    for i, take in enumerate(takes):
        ctx.report(0.6 * i / max(len(takes), 1), f"triangulating {take} {subject}")
        res.tri[take] = triangulate_take(project, take, subject, cams, st,
                                         None if landmarks is None else landmarks[take])
    world = {t: r.points_mm for t, r in res.tri.items()}
    if float(st.get("smoothing_hz") or 0) > 0:
        fps = float(project.config.rig.frame_rate)
        world = {t: lowpass(s, float(st["smoothing_hz"]), fps) for t, s in world.items()}
    res.seat_R = seat_frame(project.config.rig, subject, cams)
    span = choose_reference(world, st, subject)
    raw_ref = world[span["take"]][span["start"]: span["stop"]]
    if raw_ref.size and not np.isnan(raw_ref).any():
        res.seat_origin_mm = raw_ref.mean(axis=(0, 1))
    seat = {t: (s - res.seat_origin_mm) @ res.seat_R for t, s in world.items()}
    try:
        res.reference = neutral_reference(seat[span["take"]], span["start"], span["stop"])
    except InputError as e:
        raise InputError(f"subject {subject}, take {span['take']}: {e}") from None
    res.reference_span = span
    M = res.reference.shape[0]
    stable = (st.get("stable") or {}).get(subject)
    res.stable = [int(i) for i in stable] if stable else markup_stable_points(project, M)
    if not res.stable:
        from geometry.pose import choose_stable_points
        res.stable = choose_stable_points(np.concatenate(list(seat.values()))).indices
    for take in takes:
        ctx.report(0.6 + 0.3 * takes.index(take) / max(len(takes), 1), f"pose {take} {subject}")
        res.pose[take] = separate(seat[take], res.reference, res.stable)
    deform = np.concatenate([p.deformation_mm for p in res.pose.values()])
    if np.isfinite(deform.reshape(len(deform), -1)).all(1).sum() >= 2:
        res.pca = fit_pca(deform, int(st["pca_components"]))
        res.pca_rms_mm = res.pca.reconstruction_rms_mm(deform)
    return res


def run(ctx: JobContext, project: Project, settings: Settings | None = None) -> Result:
    """The stage contract: reconstruct the settings' takes (default all) for every subject, write the store."""
    st = settings if settings is not None else Settings.for_project(project)
    params = {k: v for k, v in st.to_dict().items() if k != "takes"}
    return Result(**reconstruct_project(project, ctx, takes=st.takes, **params))


def load(project: Project) -> Result | None:
    """What the last reconstruction wrote (its report), None when the project was never reconstructed; a
    store reconstructed before runs kept records gives the takes and subjects with a pose, without scores."""
    res = read_record(project, "reconstruct", Result)
    if res is not None:
        return res
    subjects = [s.name for s in project.config.rig.subjects]
    with project.store.read() as f:
        posed = {t: {s: {} for s in subjects if f"/takes/{t}/{s}/pose" in f} for t in project.config.takes}
    posed = {t: v for t, v in posed.items() if v}
    return Result(takes=posed) if posed else None


def read_take(project: Project, take: str, subject: str) -> dict[str, Any] | None:
    """One take and subject's shape3d, pose, deformation, the subject's reference, seat frame, stable points
    and neutral span, and the seat-frame shapes; None when that take has no pose."""
    base, g = f"/takes/{take}/{subject}", f"/subjects/{subject}"
    store = project.store
    with store.read() as f:
        if f"{base}/pose" not in f:
            return None
        d = {k: f[f"{base}/{k}"][()] for k in ("shape3d", "pose", "deformation") if f"{base}/{k}" in f}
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


def reconstruct_project(project: Project, ctx: JobContext, *, takes: list[str] | None = None,
                        cameras: dict[str, Camera] | None = None, save: bool = True,
        landmarks: dict[str, dict[str, np.ndarray]] | None = None, **overrides: Any) -> dict[str, Any]:
    """Reconstruct `takes` (default all) for every subject; writes the store; returns the JSON report.

    cameras: fallback calibration (tests / ground truth) used only for cameras the store lacks.
    landmarks: {take: {camera: (frames, M, 2)}} to use instead of the store's tracked landmarks.
    """
    st = settings(project, **overrides)
    rig = project.config.rig
    all_takes = list(project.config.takes)
    takes = takes or all_takes
    for t in takes:
        if t not in project.config.takes:
            raise InputError(f"unknown take {t!r}", hint=f"takes: {', '.join(all_takes) or 'none'}")
    if not takes:
        raise InputError("the project has no takes", path=project.root, hint="ingest footage first")
    results: dict[str, SubjectResult] = {}
    for s in rig.subjects:
        if len(rig.camera_names(s.name)) < 2:
            raise InputError(f"reconstruction needs two calibrated views of subject {s.name}; the rig gives it "
                             f"{len(rig.camera_names(s.name))} camera ({', '.join(rig.camera_names(s.name))})",
                             hint="use the 2D tracks (headpose export landmarks), or add a second camera")
    for i, s in enumerate(rig.subjects):
        names = rig.camera_names(s.name)
        cams = load_calibration(project, names, cameras)
        sub = ctx.sub(i / len(rig.subjects), (i + 0.9) / len(rig.subjects))
        lm = None if landmarks is None else {t: {c: landmarks[t][c] for c in names} for t in takes}
        results[s.name] = reconstruct_subject(project, s.name, takes, cams, st, sub, lm)
    if save:
        ctx.report(0.95, "writing store")
        write_results(project, results, st)
    ctx.report(1.0, "reconstruction done")
    return report(results)


def write_results(project: Project, results: dict[str, SubjectResult], st: dict[str, Any]) -> None:
    """All outputs in one store transaction."""
    params = {k: st[k] for k in DEFAULTS}
    with project.store.transaction() as f:
        for s, r in results.items():
            g = f"/subjects/{s}"
            ds = write_array(f, f"{g}/reference", r.reference.astype(np.float64), units="mm, head frame",
                             stage=STAGE, parameters=params)
            ds.attrs["stable_points"] = np.asarray(r.stable, np.int32)
            ds.attrs["reference_span"] = _json(r.reference_span)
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
            for take, tri in r.tri.items():
                b = f"/takes/{take}/{s}"
                pose = r.pose[take]
                write_array(f, f"{b}/shape3d", tri.points_mm.astype(np.float32), units="mm, world",
                            stage=STAGE, parameters=params, cameras=r.cameras)
                write_array(f, f"{b}/reproj_err_px", tri.reproj_err_px.astype(np.float32), units="px",
                            stage=STAGE)
                write_array(f, f"{b}/views", tri.views, units="bit mask of cameras (attr cameras)",
                            stage=STAGE, cameras=r.cameras)
                write_array(f, f"{b}/pose", pose.pose6.astype(np.float32),
                            units="nod, yaw, roll deg (R = Z.Y.X, Eq. 3.21); tx, ty, tz mm (seat frame)",
                            stage=STAGE, parameters=params)
                write_array(f, f"{b}/pose_valid", pose.valid.astype(np.uint8), units="1 = pose computed",
                            stage=STAGE)
                write_array(f, f"{b}/deformation", pose.deformation_mm.astype(np.float32),
                            units="mm, head frame", stage=STAGE)
                write_array(f, f"{b}/stable_residual_mm", pose.stable_residual_mm.astype(np.float32),
                            units="mm", stage=STAGE)
                if r.pca is not None:
                    write_array(f, f"{b}/pca", r.pca.transform(pose.deformation_mm).astype(np.float32),
                                units="whitened (std units)", stage=STAGE)
    save_record(project, "reconstruct", Result(**report(results)))


def _json(d: dict) -> str:
    """A dict as a JSON attribute string."""
    import json

    return json.dumps({k: (v.item() if hasattr(v, "item") else v) for k, v in d.items()})


def report(results: dict[str, SubjectResult]) -> dict[str, Any]:
    """Per take and subject: reprojection error (mean, p95 px), counts, per-axis pose statistics."""
    out: dict[str, Any] = {"takes": {}, "subjects": {}}
    for s, r in results.items():
        resid = np.concatenate([p.stable_residual_mm for p in r.pose.values()] or [np.zeros(0)])
        resid = resid[np.isfinite(resid)]
        out["subjects"][s] = {
            "reference_span": r.reference_span, "stable_points": r.stable,
            "stable_residual_mm_mean": float(resid.mean()) if resid.size else None,
            "pca_components": 0 if r.pca is None else int(len(r.pca.std)),
            "pca_variance_kept": None if r.pca is None else r.pca.variance_kept,
            "pca_reconstruction_rms_mm": None if r.pca is None else r.pca_rms_mm,
        }
        for take, tri in r.tri.items():
            e = tri.reproj_err_px[np.isfinite(tri.reproj_err_px)]
            pose = r.pose[take]
            out["takes"].setdefault(take, {})[s] = {
                "reproj_err_px_mean": float(e.mean()) if e.size else None,
                "reproj_err_px_p95": float(np.percentile(e, 95)) if e.size else None,
                "points": tri.counts, "frames": pose.counts,
                "pose": pose_statistics(pose.angles_deg, pose.translation_mm),
            }
    return out
