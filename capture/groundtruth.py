"""Ground truth of a synthetic project (<project>/groundtruth/groundtruth.h5) and scorers against it.

`load(root)` gives a GroundTruth with nested dicts: per take and camera (landmarks2d, visible, occluded,
in_frame, recorded), per take and subject (shape3d_world, shape3d_head, pose, deformation, ...), per
subject (reference_shape, seat), cameras, utterances and phones. Stages call the scorers
(calibration_errors, landmark_errors, shape_errors, pose_errors) to report their error; `pose_stats` is
what `headpose info` prints. Layout: docs/store.md, "Demo rig".
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from geometry import procrustes
from geometry.camera import Camera
from geometry.errors import InputError
from geometry.pose import axis_statistics
from geometry.rotations import angle_between_deg

GT_FILE = Path("groundtruth") / "groundtruth.h5"
AXES = ("nod", "yaw", "roll", "tx", "ty", "tz")


@dataclass
class GroundTruth:
    """Everything the generator knows about a synthetic project (see module doc)."""

    root: Path
    attrs: dict[str, Any]
    cameras: dict[str, Camera]
    seats: dict[str, tuple[np.ndarray, np.ndarray]]
    reference_shape: dict[str, np.ndarray]
    takes: list[str]
    frames: dict[str, int]
    landmarks2d: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    visible: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    occluded: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    in_frame: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    recorded: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    offsets: dict[str, dict[str, int]] = field(default_factory=dict)
    shape3d_world: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    shape3d_head: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    pose: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    deformation: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    deform_params: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    f0_hz: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    energy: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    backchannels: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    audio: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    phones: dict[str, dict[str, list[tuple[float, float, str]]]] = field(default_factory=dict)
    words: dict[str, dict[str, list[tuple[float, float, str]]]] = field(default_factory=dict)
    utterances: list[dict[str, Any]] = field(default_factory=list)
    calibration: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)

    @property
    def subjects(self) -> list[str]:
        """Subject names."""
        return sorted(self.reference_shape)


def _intervals(ds: h5py.Dataset) -> list[tuple[float, float, str]]:
    """Decode an interval list stored as JSON text."""
    raw = ds[()]
    return [tuple(x) for x in json.loads(raw.decode() if isinstance(raw, bytes) else raw)]


def load(project_root: str | os.PathLike) -> GroundTruth:
    """Read <project_root>/groundtruth/groundtruth.h5 (InputError when the project has none)."""
    from capture.utterances import read_group

    root = Path(project_root)
    path = root / GT_FILE
    if not path.exists():
        raise InputError("this project has no ground truth (only generated demo projects do)", path=path,
                         hint="make one with `headpose demo`")
    with h5py.File(path, "r") as f:
        cams = {}
        for name, g in f["cameras"].items():
            cams[name] = Camera(name, g["K"][()], g["dist"][()], g["R"][()], g["t"][()],
                                int(g.attrs["width"]), int(g.attrs["height"]))
        seats = {s: (g["R"][()], g["t"][()]) for s, g in f["seats"].items()}
        ref = {s: g["reference_shape"][()] for s, g in f["subjects"].items()}
        takes = sorted(f["takes"])
        gt = GroundTruth(root, {k: _plain(v) for k, v in f.attrs.items()}, cams, seats, ref, takes,
                         {t: int(f["takes"][t].attrs["frames"]) for t in takes})
        per_cam = ("landmarks2d", "visible", "occluded", "in_frame", "recorded")
        per_subj = ("shape3d_world", "shape3d_head", "pose", "deformation", "deform_params", "f0_hz", "energy",
                    "backchannels", "audio")
        for t in takes:
            gtake = f["takes"][t]
            for k in per_cam + per_subj + ("phones", "words"):
                getattr(gt, k)[t] = {}
            gt.offsets[t] = {}
            for name, g in gtake.items():
                if name in cams:
                    for k in per_cam:
                        getattr(gt, k)[t][name] = g[k][()]
                    gt.offsets[t][name] = int(g.attrs["offset_frames"])
                elif name in ref:
                    for k in per_subj:
                        getattr(gt, k)[t][name] = g[k][()]
                    gt.phones[t][name] = _intervals(g["phones"])
                    gt.words[t][name] = _intervals(g["words"])
        gt.utterances = read_group(f["utterances"]) if "utterances" in f else []
        if "calibration" in f:
            gt.calibration = {k: {n: d[()] for n, d in g.items()} for k, g in f["calibration"].items()}
    return gt


def _plain(v: Any) -> Any:
    """HDF5 attribute -> Python value."""
    if isinstance(v, bytes):
        return v.decode()
    return v.item() if isinstance(v, np.generic) else v


# -- statistics -------------------------------------------------------------------------------------------
def role_frames(rows: list[dict[str, Any]], take: str, subject: str, role: str, n: int) -> np.ndarray:
    """Frames of `take` where `subject` is in `role` ("speaker" or "listener")."""
    from capture.utterances import listener_rows, role_mask

    subjects = sorted({r["subject"] for r in rows} | {subject})
    all_rows = rows + (listener_rows(rows, subjects) if not any(r["role"] == "listener" for r in rows) else [])
    return role_mask(all_rows, take, subject, role, n)


def axis_stats(values: np.ndarray) -> dict[str, dict[str, float]]:
    """min/max/mean/std per pose axis of frames x 6 values (NaN frames ignored)."""
    v = values[np.all(np.isfinite(values), axis=1)][:, : len(AXES)]
    return axis_statistics(v, AXES[: v.shape[1]]) if len(v) else {}


def pose_stats(project: Any) -> dict[str, dict[str, dict[str, dict[str, float]]]]:
    """{subject: {role: {axis: {min, max, mean, std}}}} of head pose over speaking and listening frames.

    Uses the reconstructed pose in the store where there is one, else the ground truth; roles come from
    the store's utterance table (listener rows derived from the speakers').
    """
    from capture.utterances import read_table

    rows = read_table(project.store)
    gt = None
    if (Path(project.root) / GT_FILE).exists():
        gt = load(project.root)
        rows = rows or gt.utterances
    if not rows:
        return {}
    out: dict[str, dict] = {}
    subjects = [s.name for s in project.config.rig.subjects]
    for s in subjects:
        for role in ("speaker", "listener"):
            chunks = []
            for t in project.config.takes:
                pose = project.store.array(f"takes/{t}/{s}/pose")
                if pose is None and gt is not None and t in gt.pose:
                    pose = gt.pose[t][s]
                if pose is None:
                    continue
                chunks.append(pose[role_frames(rows, t, s, role, len(pose))])
            if chunks:
                stats = axis_stats(np.concatenate(chunks))
                if stats:
                    out.setdefault(s, {})[role] = stats
    return out


# -- scorers ----------------------------------------------------------------------------------------------
def calibration_errors(gt: GroundTruth, cameras: dict[str, Camera]) -> dict[str, float]:
    """Intrinsic and stereo errors of estimated cameras (frame-independent: pairs compared relatively).

    Returns worst-case fx/fy error (%), principal point error (px), distortion k1 error, and per rig pair
    the relative rotation error (deg) and baseline translation error (mm), plus the camera names scored.
    """
    fx, pp, k1, rot, trans = [], [], [], [], []
    names = [c for c in cameras if c in gt.cameras]
    for c in names:
        e, t = cameras[c], gt.cameras[c]
        fx.append(100 * max(abs(e.K[0, 0] / t.K[0, 0] - 1), abs(e.K[1, 1] / t.K[1, 1] - 1)))
        pp.append(float(np.hypot(e.K[0, 2] - t.K[0, 2], e.K[1, 2] - t.K[1, 2])))
        k1.append(abs(e.dist[0] - t.dist[0]))
    for a in names:
        for b in names:
            if a >= b or gt.cameras[a].name.split("_")[0] != gt.cameras[b].name.split("_")[0]:
                continue
            Re, Te = _relative(cameras[a], cameras[b])
            Rt, Tt = _relative(gt.cameras[a], gt.cameras[b])
            rot.append(float(angle_between_deg(Re, Rt)))
            trans.append(float(np.linalg.norm(Te - Tt)))
    nan = float("nan")
    return {"fx_err_pct_max": max(fx, default=nan), "principal_err_px_max": max(pp, default=nan),
            "k1_err_max": max(k1, default=nan), "pair_rot_err_deg_max": max(rot, default=nan),
            "pair_trans_err_mm_max": max(trans, default=nan), "cameras": float(len(names))}


def _relative(a: Camera, b: Camera) -> tuple[np.ndarray, np.ndarray]:
    """x_b = R x_a + T for two cameras."""
    R = b.R @ a.R.T
    return R, b.t - R @ a.t


def landmark_errors(gt: GroundTruth, take: str, camera: str, landmarks: np.ndarray) -> dict[str, float]:
    """Pixel error of estimated landmarks (frames x 68 x 2, NaN = absent) where the truth is visible.

    Also the fraction of visible truth points the estimate misses, and of invisible ones it claims.
    """
    truth = gt.landmarks2d[take][camera]
    vis = gt.visible[take][camera]
    est = np.full_like(truth, np.nan)
    n = min(len(truth), len(landmarks))
    est[:n] = np.asarray(landmarks, float)[:n, : truth.shape[1]]
    have = np.all(np.isfinite(est), -1)
    d = np.linalg.norm(est - truth, axis=-1)[vis & have]
    nan = float("nan")
    return {"mean_px": float(d.mean()) if d.size else nan, "median_px": float(np.median(d)) if d.size else nan,
            "p95_px": float(np.percentile(d, 95)) if d.size else nan, "max_px": float(d.max()) if d.size else nan,
            "missed_frac": float((vis & ~have).sum() / max(vis.sum(), 1)),
            "spurious_frac": float((~vis & have).sum() / max((~vis).sum(), 1)), "points": float(d.size)}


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
