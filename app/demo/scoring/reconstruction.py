"""Demo step `reconstruction`: reconstruct every take from the tracked landmarks and from the ground-truth 2D,
then score points, pose, head translation and deformation against the truth (in the truth's world frame)."""

from __future__ import annotations

from typing import Any

import numpy as np

from app.jobs.base import JobContext
from app.jobs.reconstruct import (
    Settings,
    SubjectResult,
    fix_head_frame,
    load_calibration,
    manual_reference,
    pick_reference,
    points_report,
    seat_frame,
    separate,
    stillest_window,
    subject_report,
    take_report,
    to_seat,
    triangulate_take,
    write_coefficients,
    write_subject,
    write_take,
)
from app.jobs.stage import execute
from capture.groundtruth import AXES, GroundTruth
from capture.project import Project
from geometry import procrustes
from geometry.camera import Camera
from geometry.errors import InputError
from geometry.shape_pca import fit as fit_pca
from geometry.smoothing import lowpass


def demo_step(project: Project, ctx: JobContext, state: dict[str, Any]) -> dict[str, float | None]:
    """Reconstruct every take from tracked landmarks and from ground-truth 2D; score both against the truth.

    The stage's own run saves the tracked result to the store (the ground-truth-2D one only if nothing was
    tracked); the scores come from the in-memory path (run_results), which test_recon_streaming holds equal
    to it.
    """
    from capture.groundtruth import load

    gt = load(project.root)
    fallback = _fallback_cameras(project, gt)
    gt2d = {t: {c: np.where(gt.visible[t][c][..., None], gt.landmarks2d[t][c], np.nan)
                for c in gt.landmarks2d[t]} for t in project.config.takes}
    seats = _truth_seats(project, gt)
    gauge = None if fallback is not None else calibration_gauge(project, gt)
    st = Settings.for_project(project)
    res_gt = run_results(project, ctx.sub(0.0, 0.4), fallback, gt2d, st)
    scores = {f"{k}_gt2d": v for k, v in score(to_truth_world(res_gt, gauge), gt, seats).items()}
    try:
        res_tr = run_results(project, ctx.sub(0.4, 0.7), fallback, None, st)
    except InputError:  # nothing tracked (tracking stage absent): keep the ground-truth-2D result
        res_tr = None
    saved = execute("reconstruct", ctx.sub(0.7, 1.0), project, st, cameras=fallback,
                    landmarks=None if res_tr else gt2d)
    tracked = score(to_truth_world(res_tr, gauge), gt, seats) if res_tr else dict.fromkeys(_SCORE_KEYS)
    state["reconstruction"] = saved.to_json()
    state["reconstruction_scoring"] = (to_truth_world(res_tr or res_gt, gauge), gt, seats)  # demo --motion
    return {**tracked, **scores}


_SCORE_KEYS = ("point_err_mm_mean", "pose_err_deg_max_axis", "pose_err_deg_nod", "pose_err_deg_yaw",
               "pose_err_deg_roll", "translation_err_mm", "deformation_err_mm")


def calibration_gauge(project: Project, gt: Any) -> dict[str, tuple[np.ndarray, float, np.ndarray]]:
    """Per subject, the similarity (R, s, t) taking the calibrated rig's world onto the truth's world.

    A calibration fixes its own world frame (each subject's centre camera); it is found by aligning the
    calibrated camera centres and axes to the true ones, so the scores measure reconstruction error, not
    the choice of coordinates.
    """
    from capture.calibration_store import load_cameras
    from geometry.procrustes import align

    est = load_cameras(project.store)
    out = {}
    for subj in project.config.rig.subjects:
        names = [c for c in subj.cameras if c in est and c in gt.cameras]
        if len(names) < 3:
            continue
        # centres plus a point 100 mm along each optical axis: well-conditioned even for near-collinear rigs
        src = np.concatenate([[est[c].centre_mm, est[c].centre_mm + 100 * est[c].R[2]] for c in names])
        dst = np.concatenate([[gt.cameras[c].centre_mm, gt.cameras[c].centre_mm + 100 * gt.cameras[c].R[2]]
                              for c in names])
        R, sc, t = align(src, dst, scale=True)
        out[subj.name] = (np.asarray(R), float(sc), np.asarray(t))
    return out


def to_truth_world(results: dict[str, SubjectResult] | None,
                   gauge: dict[str, tuple[np.ndarray, float, np.ndarray]] | None) -> dict[str, SubjectResult] | None:
    """Results expressed in the truth's world (identity without a gauge): points, seat axes and origin, scale."""
    from dataclasses import replace

    if not results or not gauge:
        return results
    out = {}
    for name, r in results.items():
        if name not in gauge:
            out[name] = r
            continue
        R, sc, t = gauge[name]
        tri = {k: replace(v, points_mm=sc * v.points_mm @ R.T + t) for k, v in r.tri.items()}
        pose = {k: replace(v, translation_mm=sc * v.translation_mm, deformation_mm=sc * v.deformation_mm)
                for k, v in r.pose.items()}
        out[name] = replace(r, seat_R=R @ r.seat_R, seat_origin_mm=sc * R @ r.seat_origin_mm + t, tri=tri, pose=pose,
                            reference=sc * r.reference)
    return out


def _truth_seats(project: Project, gt: Any) -> dict[str, tuple[np.ndarray, np.ndarray]] | None:
    """The demo's seat frames (the truth's pose is defined in them), from the truth or the synthetic rig."""
    seats = getattr(gt, "seats", None)
    if seats:
        return seats
    try:
        from capture.synthetic.rig import seats as synthetic_seats
    except ImportError:
        return None
    return synthetic_seats(project.config.rig)


def _fallback_cameras(project: Project, gt: Any) -> dict[str, Camera] | None:
    """Ground-truth cameras when the store has no calibration (demo without the calibration stage)."""
    try:
        from capture.calibration_store import load_cameras

        if load_cameras(project.store):
            return None
    except (InputError, KeyError, ImportError):
        pass
    return dict(gt.cameras)


def run_results(project: Project, ctx: JobContext, cameras: dict[str, Camera] | None,
                landmarks: dict | None, st: Settings | None = None) -> dict[str, SubjectResult]:
    """Reconstruct all takes for every subject in memory, without writing (results kept for scoring)."""
    st = st if st is not None else Settings.for_project(project)
    rig = project.config.rig
    takes = list(project.config.takes)
    out = {}
    for i, s in enumerate(rig.subjects):
        names = rig.camera_names(s.name)
        cams = load_calibration(project, names, cameras)
        lm = None if landmarks is None else {t: {c: landmarks[t][c] for c in names} for t in takes}
        out[s.name] = reconstruct_subject(project, s.name, takes, cams, st,
                                          ctx.sub(i / len(rig.subjects), (i + 1) / len(rig.subjects)), lm)
    return out


def score(results: dict[str, SubjectResult], gt: Any,
          seats: dict[str, tuple[np.ndarray, np.ndarray]] | None = None) -> dict[str, float]:
    """Errors against ground truth, all takes and subjects pooled.

    point_err_mm_mean: mean 3D distance of reconstructed points. Pose is compared in the truth's frames: the
    constant offset between our neutral reference and the truth's head frame is fitted once per subject on
    the stable points (a choice of head-frame origin/axes, not an error), then pose_err_deg_max_axis is the
    largest per-axis RMS angle error (deg), translation_err_mm the RMS distance of the head origin, and
    deformation_err_mm the RMS point error of the head-frame shapes. seats: the truth's seat frames
    {subject: (R seat->world, t)}, against which its pose is defined; without them the seat axes are
    estimated from the truth itself (which would hide a constant pose offset).
    """
    from geometry.procrustes import align, apply
    from geometry.rotations import euler_to_matrix, matrix_to_euler, mean_rotation

    pt, ang, tr, de = [], [], [], []
    for s, r in results.items():
        H, _, h = align(gt.reference_shape[s][r.stable], r.reference[r.stable])  # gt head -> our head
        for take, tri in r.tri.items():
            truth = np.asarray(gt.shape3d_world[take][s], float)
            d = np.linalg.norm(tri.points_mm - truth, axis=-1)
            pt.append(d[np.isfinite(d)])
            head = np.asarray(gt.shape3d_head[take][s], float)
            W, _, T = align(head, truth)  # truth: head -> world per frame
            gpose = np.asarray(gt.pose[take][s], float)
            S = (np.asarray(seats[s][0], float) if seats else
                 mean_rotation(W @ np.swapaxes(euler_to_matrix(gpose[:, :3]), -1, -2)))  # truth's seat axes
            p = r.pose[take]
            Rw = r.seat_R @ p.rotation @ H  # our estimate of truth-head -> world
            ok = p.valid
            ang.append(matrix_to_euler(S.T @ Rw[ok]) - gpose[ok, :3])
            origin = (np.einsum("fij,j->fi", p.rotation, h) + p.translation_mm) @ r.seat_R.T + r.seat_origin_mm
            tr.append(np.linalg.norm(origin[ok] - T[ok], axis=-1))
            ours = apply(H.T, 1.0, -H.T @ h, p.deformation_mm[ok])  # our head frame -> truth's
            dd = np.sum((ours - head[ok]) ** 2, -1)
            de.append(dd[np.isfinite(dd)])
    ang_all = np.concatenate(ang)
    ang_all = (ang_all + 180.0) % 360.0 - 180.0
    rms = np.sqrt(np.nanmean(ang_all ** 2, axis=0))
    return {
        "point_err_mm_mean": float(np.concatenate(pt).mean()),
        "pose_err_deg_max_axis": float(rms.max()),
        **{f"pose_err_deg_{a}": float(v) for a, v in zip(("nod", "yaw", "roll"), rms, strict=True)},
        "translation_err_mm": float(np.sqrt(np.nanmean(np.concatenate(tr) ** 2))),
        "deformation_err_mm": float(np.sqrt(np.concatenate(de).mean())),
    }


def shape_errors(gt: GroundTruth, take: str, subject: str, shape3d: np.ndarray, align: bool = False) -> dict:
    """3D point error (mm) of estimated world shapes (frames x M x 3); `align` fits one rigid transform first.

    Aligning removes a different choice of world frame (e.g. a calibration anchored at a camera).
    """
    truth = gt.shape3d_world[take][subject]
    est = np.asarray(shape3d, float)[: len(truth)]
    truth = truth[: len(est)]
    ok = np.all(np.isfinite(est), -1)
    if align and ok.sum() >= 3:
        R, _, t = procrustes.align(est[ok], truth[ok])
        est = procrustes.apply(R, 1.0, t, est)
    d = np.linalg.norm(est - truth, axis=-1)[ok]
    nan = float("nan")
    return {"mean_mm": float(d.mean()) if d.size else nan, "rms_mm": float(np.sqrt((d ** 2).mean())) if d.size
            else nan, "max_mm": float(d.max()) if d.size else nan, "points": float(d.size)}


def pose_errors(gt: GroundTruth, take: str, subject: str, pose: np.ndarray, remove_mean: bool = False) -> dict:
    """RMS error per axis (deg, mm) of an estimated pose (frames x 6, seat-frame convention).

    `remove_mean` subtracts each series' mean first (a different neutral reference shifts the mean).
    """
    truth = gt.pose[take][subject]
    est = np.asarray(pose, float)[: len(truth)]
    truth = truth[: len(est)]
    ok = np.all(np.isfinite(est), 1)
    e, t = est[ok], truth[ok]
    if remove_mean and len(e):
        e, t = e - e.mean(0), t - t.mean(0)
    err = np.sqrt(((e - t) ** 2).mean(0)) if len(e) else np.full(6, np.nan)
    return {f"{a}_rmse": float(v) for a, v in zip(AXES, err)} | {"frames": float(ok.sum())}


# -- the in-memory path the scores are computed from ---------------------------------------------------

def choose_reference(shapes: dict[str, np.ndarray], st: Settings, subject: str) -> dict[str, Any]:
    """The neutral span {take, start, stop}: from settings, or the lowest-motion complete span over the takes."""
    span = manual_reference(st, subject, list(shapes))
    if span is not None:
        return span
    length = int(st.reference_frames)
    return pick_reference({t: stillest_window(s, length) for t, s in shapes.items()}, length, subject)


def reconstruct_subject(project: Project, subject: str, takes: list[str], cams: dict[str, Camera],
                        st: Settings, ctx: JobContext,
                        landmarks: dict[str, dict[str, np.ndarray]] | None = None) -> SubjectResult:
    """The in-memory path: triangulate, separate pose and fit the shape model (one batch SVD) for one subject
    over `takes`, every array kept (the stage streams them through a scratch folder instead)."""
    names = list(cams)
    res = SubjectResult(subject, names, np.eye(3), np.zeros(3), np.zeros((0, 3)), {}, [])
    for i, take in enumerate(takes):
        ctx.report(0.6 * i / max(len(takes), 1), f"triangulating {take} {subject}")
        res.tri[take] = triangulate_take(project, take, subject, cams, st,
                                         None if landmarks is None else landmarks[take])
    world = {t: r.points_mm for t, r in res.tri.items()}
    if float(st.smoothing_hz or 0) > 0:
        fps = float(project.config.rig.frame_rate)
        world = {t: lowpass(s, float(st.smoothing_hz), fps) for t, s in world.items()}
    res.seat_R = seat_frame(project.config.rig, subject, cams)
    span = choose_reference(world, st, subject)
    fix_head_frame(project, res, span, world[span["take"]], st,
                   lambda: np.concatenate([to_seat(res, s) for s in world.values()]))
    for take in takes:
        ctx.report(0.6 + 0.3 * takes.index(take) / max(len(takes), 1), f"pose {take} {subject}")
        res.pose[take] = separate(to_seat(res, world[take]), res.reference, res.stable)
    deform = np.concatenate([p.deformation_mm for p in res.pose.values()])
    if np.isfinite(deform.reshape(len(deform), -1)).all(1).sum() >= 2:
        res.pca = fit_pca(deform, int(st.pca_components))
        res.pca_rms_mm = res.pca.reconstruction_rms_mm(deform)
    return res


def write_results(project: Project, results: dict[str, SubjectResult], st: Settings) -> None:
    """The in-memory results written as the stage writes its outputs, in one store transaction (no record:
    test_recon_streaming compares the two paths' stores)."""
    params = st.parameters()
    with project.store.transaction() as f:
        for s, r in results.items():
            write_subject(f, r, params)
            for take, tri in r.tri.items():
                write_take(f, take, s, r.cameras, tri.points_mm, tri.reproj_err_px, tri.views, r.pose[take], params)
                if r.pca is not None:
                    write_coefficients(f, take, s, r.pca, r.pose[take].deformation_mm)


def report(results: dict[str, SubjectResult]) -> dict[str, Any]:
    """The in-memory results' report, as the stage's Result holds it: per take and subject reprojection error
    (mean, p95 px), counts, per-axis pose statistics; per subject the reference, stable points and PCA."""
    out: dict[str, Any] = {"takes": {}, "subjects": {}}
    for s, r in results.items():
        resid = np.concatenate([p.stable_residual_mm for p in r.pose.values()] or [np.zeros(0)])
        resid = resid[np.isfinite(resid)]
        out["subjects"][s] = subject_report(r, float(resid.mean()) if resid.size else None)
        for take, tri in r.tri.items():
            out["takes"].setdefault(take, {})[s] = take_report(points_report(tri), r.pose[take])
    return out
