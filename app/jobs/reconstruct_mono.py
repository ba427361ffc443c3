"""Monocular head pose inside the reconstruction stage (geometry.monocular): for one-camera subjects, and for
the frames of a multi-view subject that only one view sees.

One-camera subject. Its camera is the project's calibration when it has one, else a camera guessed from the
video size (focal length = the larger side; flagged `focal_guessed`). The face model is the markup's generic
one (tracking.face_models). Each take is fitted; the subject's neutral pose is the stillest `reference_frames`
of ok frames over the takes, and pose is written relative to it in the seat frame (the camera's axes, origin
at the neutral head centroid), as the stereo path does: /takes/<take>/<subject>/pose (nod, yaw, roll deg; tx,
ty, tz mm), pose_valid, pose_sigma (the six sigmas), pose_status (0 ok, 1 uncertain, 2 failed), pca (the
model's whitened shape coefficients), shape3d (the fitted model points, world mm), deformation and
reproj_err_px; every pose dataset has the attribute method = "monocular". /subjects/<subject>/reference is
the model's neutral shape in the seat frame (attribute method = "monocular").

Multi-view subject (setting single_view_fill, default on). A frame in which exactly one of the subject's
cameras has landmarks gets no triangulated pose; it gets a monocular one instead through that camera, with a
model of the subject built from its own triangulated shapes (reference and shape PCA), written into the
same pose rows and flagged per frame in /takes/<take>/<subject>/pose_monocular (1 = filled).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from app.jobs.base import JobContext
from capture.project import Project
from capture.store import STATUS, write_array
from geometry.camera import Camera
from geometry.errors import InputError
from geometry.face_model import FaceModel
from geometry.monocular import FAILED, OK, MonoPose, MonoSettings, fit, guessed_camera
from geometry.rotations import matrix_to_euler, mean_rotation

STAGE = "reconstruction"
METHOD = "monocular"
MIN_VIEW_POINTS = 6  # a view "sees" a frame when it has at least this many landmarks


def landmark_confidence(project: Project, take: str, camera: str, lm: np.ndarray) -> np.ndarray:
    """Per frame and point confidence (T, M): 1 for tracked points, 0.5 for uncertain frames, 0 where absent."""
    conf = np.isfinite(lm).all(-1).astype(float)
    status = project.store.array(f"/takes/{take}/{camera}/status")
    if status is not None:
        s = np.zeros(len(lm), np.int64)
        s[: min(len(s), len(status))] = np.asarray(status)[: len(s)]
        conf[s == STATUS["uncertain"]] *= 0.5
    return conf


def camera_for(project: Project, name: str, calibrated: dict[str, Camera] | None) -> tuple[Camera, bool]:
    """(camera, focal guessed?): the calibration's camera, else one guessed from the video's size."""
    if calibrated and name in calibrated:
        return calibrated[name], False
    for take in project.config.takes.values():
        ref = take.cameras.get(name)
        if ref is not None and ref.info.get("width") and ref.info.get("height"):
            return guessed_camera(float(ref.info["width"]), float(ref.info["height"]), name=name), True
    raise InputError(f"camera {name} has no calibration and no recorded video size to guess one from",
                     path=project.store.path, hint="run `headpose calibrate PROJECT`, or re-import the take")


def calibrated_cameras(project: Project, fallback: dict[str, Camera] | None) -> dict[str, Camera]:
    """The project's calibrated cameras (none: empty), with `fallback` (tests / ground truth) under them."""
    from capture.calibration_store import load_cameras

    try:
        cams = load_cameras(project.store)
    except (InputError, KeyError):
        cams = {}
    return {**(fallback or {}), **cams}


def mono_settings(st: Any) -> MonoSettings:
    """The fit settings from the stage settings."""
    return MonoSettings(smoothing_hz=float(getattr(st, "mono_smoothing_hz", 6.0)))


@dataclass
class TakeFit:
    """One take's monocular fit of one subject, in the camera frame."""

    pose: MonoPose
    camera: Camera
    model: FaceModel


def _window_rotation_spread(angles_deg: np.ndarray, ok: np.ndarray, length: int) -> np.ndarray:
    """Summed per-axis variance (deg^2) of the angles in every window of `length` frames (cumulative sums);
    +inf for windows with a frame that is not ok."""
    if length < 1 or length > len(ok):
        return np.full(0, np.inf)
    a = np.where(ok[:, None], np.nan_to_num(angles_deg), 0.0)
    c1 = np.vstack([np.zeros(3), np.cumsum(a, 0)])
    c2 = np.vstack([np.zeros(3), np.cumsum(a * a, 0)])
    bad = np.concatenate([[0], np.cumsum(~ok)])
    m1 = (c1[length:] - c1[:-length]) / length
    var = ((c2[length:] - c2[:-length]) / length - m1 * m1).sum(1)
    return np.where(bad[length:] - bad[:-length] > 0, np.inf, np.maximum(var, 0.0))


def _neutral(fits: dict[str, TakeFit], length: int) -> tuple[np.ndarray, np.ndarray, dict[str, Any]]:
    """(rotation (3,3), translation (3,) mm, span) of the subject's neutral pose: the ok window of `length`
    frames, over the takes, whose rotation moves least and stays nearest the subject's mean orientation (a
    turned neutral would bend every frame's Euler angles; geometry.pose.mean_frame_neutral_span)."""
    from geometry.rotations import angle_between_deg

    ok_R = [tf.pose.rotation_matrix[tf.pose.status == OK] for tf in fits.values()]
    M = mean_rotation(np.concatenate(ok_R)) if sum(len(r) for r in ok_R) else np.eye(3)
    best = (np.inf, None, 0)
    for take, tf in fits.items():
        ok = tf.pose.status == OK
        L = min(length, len(ok))
        spread = _window_rotation_spread(tf.pose.angles_deg, ok, L)
        if not spread.size or not np.isfinite(spread).any():
            continue
        away = np.nan_to_num(angle_between_deg(tf.pose.rotation_matrix, M[None]), nan=0.0)
        c = np.concatenate([[0.0], np.cumsum(away)])
        cost = np.sqrt(spread) + (c[L:] - c[:-L]) / L  # still (deg RMS), and near the mean orientation (deg)
        if cost.min() < best[0]:
            best = (float(cost.min()), take, int(np.argmin(cost)))
    if best[1] is None:
        raise InputError(f"no {length} consecutive frames with a confident monocular pose",
                         hint="track the faces first, or lower [stages.reconstruct] reference_frames")
    tf = fits[best[1]]
    sl = slice(best[2], best[2] + min(length, len(tf.pose.angles_deg)))
    R = mean_rotation(tf.pose.rotation_matrix[sl])
    t = np.nanmean(tf.pose.translation_mm[sl], axis=0)
    return R, t, {"take": best[1], "start": best[2], "stop": sl.stop, "auto": True, "method": METHOD}


def relative_pose(pose: MonoPose, R_n: np.ndarray, t_n: np.ndarray, cam: Camera, seat_R: np.ndarray,
                  origin_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(rotation matrices (T,3,3), pose (T,6)) in the seat frame relative to a neutral head pose (R_n, t_n),
    both given in the camera frame: shape_seat = R_f ref_seat + t_f, ref_seat the neutral shape."""
    A = seat_R.T @ cam.R.T  # camera -> seat rotation
    R_c = pose.rotation_matrix
    R_f = A @ R_c @ R_n.T @ A.T
    t_f = (pose.translation_mm - t_n) @ A.T
    return R_f, np.concatenate([matrix_to_euler(R_f), t_f], axis=1)


def fit_take(project: Project, take: str, camera: Camera, model: FaceModel, st: Any,
             landmarks: np.ndarray | None = None) -> TakeFit:
    """The monocular fit of one stream."""
    from app.jobs.reconstruct import load_landmarks

    lm = landmarks if landmarks is not None else load_landmarks(project, take, camera.name, project.take(take).frames)
    conf = landmark_confidence(project, take, camera.name, lm)
    return TakeFit(fit(lm, camera, model, conf, float(project.config.rig.frame_rate), mono_settings(st)), camera,
                   model)


def reconstruct_one_camera(project: Project, ctx: JobContext, takes: list[str], st: Any,
                           fallback: dict[str, Camera] | None = None,
                           landmarks: dict[str, dict[str, np.ndarray]] | None = None) -> dict[str, Any]:
    """Reconstruct every (one-camera) subject of the project by the monocular fit (`st`: the stage's Settings);
    writes the store in one transaction; returns the stage's Result fields (the stage saves the record)."""
    from tracking.face_models import generic_model, has_generic
    from tracking.markup import markup_for

    rig = project.config.rig
    cal = calibrated_cameras(project, fallback)
    out: dict[str, Any] = {"takes": {}, "subjects": {}}
    writes = []
    for i, s in enumerate(rig.subjects):
        name = rig.camera_names(s.name)[0]
        cam, guessed = camera_for(project, name, cal)
        fits: dict[str, TakeFit] = {}
        model = None
        for j, take in enumerate(takes):
            ctx.report((i + j / max(len(takes), 1)) / len(rig.subjects), f"monocular pose {take} {s.name}")
            lm = None if landmarks is None else landmarks[take][name]
            if model is None:
                from app.jobs.reconstruct import load_landmarks

                first = lm if lm is not None else load_landmarks(project, take, name, project.take(take).frames)
                markup = markup_for(project, first.shape[1])
                if not has_generic(markup.name):
                    raise InputError(f"subject {s.name} has one camera and its {markup.name} markup has no generic "
                                     "3-D face for a monocular pose", path=project.root,
                                     hint="use iBUG 68 landmarks, or add a second camera")
                model = generic_model(markup.name)
                lm = first
            fits[take] = fit_take(project, take, cam, model, st, lm)
        R_n, t_n, span = _neutral(fits, int(getattr(st, "reference_frames", 10)))
        seat_R = cam.R.T
        origin = cam.R.T @ (t_n - cam.t)  # the neutral head centroid, world
        ref_seat = model.reference_mm @ (seat_R.T @ cam.R.T @ R_n).T
        subj = {"subject": s.name, "camera": name, "focal_guessed": guessed, "reference": ref_seat,
                "head_to_seat": seat_R.T @ cam.R.T @ R_n,
                "seat_R": seat_R, "origin": origin, "span": span, "takes": {}}
        for take, tf in fits.items():
            R_f, pose6 = relative_pose(tf.pose, R_n, t_n, cam, seat_R, origin)
            subj["takes"][take] = (tf, R_f, pose6)
            out["takes"].setdefault(take, {})[s.name] = take_report(tf.pose, pose6, guessed)
        out["subjects"][s.name] = {"reference_span": span, "stable_points": [], "method": METHOD,
                                   "camera": name, "focal_guessed": guessed, "model": model.source,
                                   "pca_components": model.n_components}
        writes.append(subj)
    params = st.parameters()
    with project.store.transaction() as f:
        for subj in writes:
            write_subject(f, subj, params)
            for take, (tf, R_f, pose6) in subj["takes"].items():
                write_take(f, take, subj, tf, R_f, pose6, params)
    ctx.report(1.0, "reconstruction done")
    return out


def write_subject(f: Any, subj: dict[str, Any], params: dict[str, Any]) -> None:
    """/subjects/<subject>: the monocular model's neutral shape in the seat frame and the seat frame."""
    import json

    g = f"/subjects/{subj['subject']}"
    ds = write_array(f, f"{g}/reference", subj["reference"].astype(np.float64), units="mm, head frame",
                     stage=STAGE, parameters=params)
    ds.attrs["stable_points"] = np.zeros(0, np.int32)
    ds.attrs["reference_span"] = json.dumps(subj["span"])
    ds.attrs["method"] = METHOD
    ds.attrs["focal_guessed"] = bool(subj["focal_guessed"])
    write_array(f, f"{g}/seat_R", subj["seat_R"], units="seat->world rotation", stage=STAGE)
    write_array(f, f"{g}/seat_origin_mm", subj["origin"], units="mm, world", stage=STAGE)
    if f"{g}/shape_pca" in f:
        del f[f"{g}/shape_pca"]  # a stereo shape model of an earlier rig no longer applies


def write_take(f: Any, take: str, subj: dict[str, Any], tf: TakeFit, R_f: np.ndarray, pose6: np.ndarray,
               params: dict[str, Any]) -> None:
    """/takes/<take>/<subject>: the monocular pose, its sigma and status, the fitted model points."""
    p, cam = tf.pose, tf.camera
    b = f"/takes/{take}/{subj['subject']}"
    valid = p.status != FAILED
    S = tf.model.shape(np.nan_to_num(p.coefficients)) if tf.model.n_components else \
        np.broadcast_to(tf.model.reference_mm, (len(valid),) + tf.model.reference_mm.shape)
    X_cam = S @ np.swapaxes(p.rotation_matrix, -1, -2) + p.translation_mm[:, None, :]
    world = (X_cam - cam.t) @ cam.R
    deform = (S - tf.model.reference_mm) @ subj["head_to_seat"].T
    deform[~valid] = np.nan
    meta = {"method": METHOD, "camera": subj["camera"], "focal_guessed": bool(subj["focal_guessed"])}
    write_array(f, f"{b}/shape3d", world.astype(np.float32), units="mm, world (fitted face model)", stage=STAGE,
                parameters=params, cameras=[subj["camera"]], **meta)
    write_array(f, f"{b}/reproj_err_px", np.repeat(p.reproj_err_px[:, None], S.shape[1], 1).astype(np.float32),
                units="px (frame RMS)", stage=STAGE)
    write_array(f, f"{b}/views", valid[:, None].repeat(S.shape[1], 1).astype(np.uint8),
                units="bit mask of cameras (attr cameras)", stage=STAGE, cameras=[subj["camera"]])
    write_array(f, f"{b}/pose", pose6.astype(np.float32),
                units="nod, yaw, roll deg (R = Z.Y.X, Eq. 3.21); tx, ty, tz mm (seat frame)", stage=STAGE,
                parameters=params, **meta)
    write_array(f, f"{b}/pose_valid", valid.astype(np.uint8), units="1 = pose computed", stage=STAGE, **meta)
    write_array(f, f"{b}/pose_sigma", np.concatenate([p.rotation_sigma_deg, p.translation_sigma_mm], 1)
                .astype(np.float32), units="deg (nod, yaw, roll), mm (tx, ty, tz): 1 sigma", stage=STAGE, **meta)
    write_array(f, f"{b}/pose_status", p.status.astype(np.uint8), units="0 ok, 1 uncertain, 2 failed", stage=STAGE)
    write_array(f, f"{b}/pose_monocular", valid.astype(np.uint8), units="1 = monocular pose", stage=STAGE)
    write_array(f, f"{b}/deformation", deform.astype(np.float32), units="mm, head frame", stage=STAGE)
    write_array(f, f"{b}/stable_residual_mm", np.full(len(valid), np.nan, np.float32), units="mm", stage=STAGE)
    write_array(f, f"{b}/pca", p.coefficients.astype(np.float32), units="whitened (std units), monocular model",
                stage=STAGE, **meta)


def jitter_deg(pose6: np.ndarray) -> dict[str, float | None]:
    """Frame-to-frame jitter per rotation axis: the RMS of the second difference / sqrt(6) (white noise of
    that RMS gives it), over consecutive valid frames."""
    a = pose6[:, :3]
    d2 = a[2:] - 2 * a[1:-1] + a[:-2]
    d2 = d2[np.isfinite(d2).all(1)]
    return {ax: (float(np.sqrt(np.mean(d2[:, i] ** 2) / 6)) if len(d2) else None)
            for i, ax in enumerate(("nod", "yaw", "roll"))}


def take_report(p: MonoPose, pose6: np.ndarray, guessed: bool) -> dict[str, Any]:
    """One take and subject's report: frame counts, share ok, reprojection, sigma, jitter, pose statistics."""
    from geometry.pose import pose_statistics

    s = p.summary()
    valid = p.status != FAILED
    T = len(valid)
    return {"method": METHOD, "focal_guessed": guessed,
            "frames": {"frames": T, "posed": int(valid.sum()), "no_pose": int(T - valid.sum()),
                       "ok": int((p.status == OK).sum())},
            "posed_share": float(valid.mean()) if T else 0.0, "share_ok": s["share_ok"],
            "reproj_err_px_mean": s["reproj_err_px_mean"], "reproj_err_px_p95": s["reproj_err_px_p95"],
            "sigma_deg_mean": s["sigma_deg_mean"], "sigma_deg_p95": s["sigma_deg_p95"],
            "jitter_deg": jitter_deg(pose6), "pose": pose_statistics(pose6[:, :3], pose6[:, 3:])}


# -- multi-view subjects: frames only one view sees --------------------------------------------------------------
def views_per_frame(lms: dict[str, np.ndarray]) -> np.ndarray:
    """(cameras, T) whether each camera sees each frame (enough landmarks)."""
    return np.stack([np.isfinite(x).all(-1).sum(-1) >= MIN_VIEW_POINTS for x in lms.values()])


def subject_model(reference_seat: np.ndarray, seat_shapes: np.ndarray) -> FaceModel:
    """A subject's own model from its triangulated seat-frame shapes and neutral reference."""
    from geometry.face_model import from_shapes

    ok = np.isfinite(seat_shapes).all((1, 2))
    shapes = seat_shapes[ok]
    return from_shapes(reference_seat, shapes if len(shapes) >= 3 else None, source="subject (triangulated)")


def seat_sample(res: Any, takes: list[str], scratch: Any, frames: int = 2000) -> np.ndarray:
    """Up to `frames` triangulated shapes of a subject (seat frame), spread over its parked takes."""
    from app.jobs.reconstruct import to_seat

    parts = [np.asarray(scratch.get(res.subject, t, "world")) for t in takes if scratch.has(res.subject, t, "world")]
    if not parts:
        return np.zeros((0,) + res.reference.shape)
    allw = np.concatenate(parts)
    pick = np.linspace(0, len(allw) - 1, min(len(allw), frames)).round().astype(int)
    return to_seat(res, allw[pick])


def single_view_fills(project: Project, res: Any, takes: list[str], cams: dict[str, Camera], st: Any,
                      scratch: Any, landmarks: dict[str, dict[str, np.ndarray]] | None = None
                      ) -> dict[str, dict[str, np.ndarray]]:
    """Monocular seat-frame poses of a multi-view subject's frames that exactly one camera sees:
    {take: {pose (T,6) NaN elsewhere, sigma (T,6), filled (T,) bool}} (empty when the setting is off)."""
    from app.jobs.reconstruct import load_landmarks

    if not getattr(st, "single_view_fill", True) or len(res.reference) == 0:
        return {}
    model = None
    out = {}
    for take in takes:
        frames = project.take(take).frames
        lms = {c: (landmarks[take][c] if landmarks is not None else load_landmarks(project, take, c, frames))
               for c in cams}
        T = max(len(x) for x in lms.values())
        lms = {c: np.concatenate([x, np.full((T - len(x),) + x.shape[1:], np.nan)]) for c, x in lms.items()}
        seen = views_per_frame(lms)
        single = seen.sum(0) == 1
        if not single.any():
            continue
        if model is None:
            model = subject_model(res.reference, seat_sample(res, takes, scratch))
        pose = np.full((T, 6), np.nan)
        sigma = np.full((T, 6), np.nan)
        filled = np.zeros(T, bool)
        for k, (c, lm) in enumerate(lms.items()):
            mine = single & seen[k]
            if not mine.any():
                continue
            cam = cams[c]
            only = np.where(mine[:, None, None], lm, np.nan)  # this view's single-view frames, in time
            p = fit(only, cam, model, landmark_confidence(project, take, c, only),
                    float(project.config.rig.frame_rate), mono_settings(st))
            A = res.seat_R.T @ cam.R.T  # camera -> seat
            Rf = A @ p.rotation_matrix
            t_world = (p.translation_mm - cam.t) @ cam.R
            tf = (t_world - res.seat_origin_mm) @ res.seat_R
            use = mine & (p.status != FAILED)
            pose[use] = np.concatenate([matrix_to_euler(Rf), tf], 1)[use]
            sigma[use] = np.concatenate([p.rotation_sigma_deg, p.translation_sigma_mm], 1)[use]
            filled |= use
        out[take] = {"pose": pose, "sigma": sigma, "filled": filled}
    return out


def write_fills(f: Any, subject: str, fills: dict[str, dict[str, np.ndarray]], out: dict[str, Any]) -> None:
    """Patch the written stereo pose of a subject with its single-view fills (only where it has none) and flag
    them per frame; adds counts to the report `out`."""
    for take, fl in fills.items():
        b = f"/takes/{take}/{subject}"
        if f"{b}/pose" not in f:
            continue
        pose = np.array(f[f"{b}/pose"][()], float)
        valid = np.array(f[f"{b}/pose_valid"][()], bool) if f"{b}/pose_valid" in f else np.isfinite(pose).all(1)
        n = min(len(pose), len(fl["filled"]))
        use = np.zeros(len(pose), bool)
        use[:n] = fl["filled"][:n] & ~valid[:n]
        pose[use] = fl["pose"][:n][use[:n]]
        valid = valid | use
        sigma = np.full((len(pose), 6), np.nan)
        sigma[use] = fl["sigma"][:n][use[:n]]
        attrs = dict(f[f"{b}/pose"].attrs)
        units = str(attrs.get("units", "nod, yaw, roll deg; tx, ty, tz mm (seat frame)"))
        ds = write_array(f, f"{b}/pose", pose.astype(np.float32), units=units, stage=STAGE)
        ds.attrs["method"] = "stereo+monocular" if use.any() else "stereo"
        write_array(f, f"{b}/pose_valid", valid.astype(np.uint8), units="1 = pose computed", stage=STAGE)
        write_array(f, f"{b}/pose_monocular", use.astype(np.uint8), units="1 = monocular pose (one view)",
                    stage=STAGE)
        write_array(f, f"{b}/pose_sigma", sigma.astype(np.float32),
                    units="deg (nod, yaw, roll), mm (tx, ty, tz): 1 sigma, monocular frames", stage=STAGE)
        rep = out["takes"].setdefault(take, {}).setdefault(subject, {})
        rep["monocular_frames"] = int(use.sum())
        if use.any():
            rep["monocular_sigma_deg_mean"] = {ax: float(np.nanmean(sigma[use, i]))
                                               for i, ax in enumerate(("nod", "yaw", "roll"))}


def pose_method(project: Project, keys: Any) -> str | None:
    """How the pose of (take, subject) keys was made: "monocular", "stereo", "stereo+monocular" or "mixed"
    (None when none has pose); for the corpus provenance and `info`."""
    seen = set()
    with project.store.read() as f:
        for t, s in keys:
            k = f"/takes/{t}/{s}/pose"
            if k in f:
                seen.add(str(f[k].attrs.get("method", "stereo")))
    if not seen:
        return None
    return seen.pop() if len(seen) == 1 else "mixed"
