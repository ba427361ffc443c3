"""Demo step `calibration`: calibrate the demo rig from its footage; score the cameras, the pairs and the
rejected faulty views against the ground truth."""

from __future__ import annotations

import numpy as np

from app.jobs.base import JobContext
from app.jobs.calibrate import REJECTED, Detections
from app.jobs.stage import execute
from capture import groundtruth
from capture.groundtruth import GroundTruth
from geometry.calibrate import RigSolution, pair_from_cameras
from geometry.camera import Camera
from geometry.rotations import angle_between_deg


def demo_step(project, ctx: JobContext, state: dict) -> dict[str, float]:
    """`headpose demo`: calibrate the demo rig from its footage and score it against ground truth."""
    sol, det = execute("calibrate", ctx, project).solution  # the stage's own run, record included
    state["calibration"] = {"rms_px": sol.rms_px, "warnings": sol.warnings}
    out = score(project, sol)
    try:
        out.update(fault_scores(project, sol, det))
    except (AttributeError, TypeError, KeyError, ValueError):
        pass
    return out


def score(project, sol: RigSolution) -> dict[str, float]:
    """Calibration errors against the demo rig's ground truth (max over cameras / pairs)."""
    return score_cameras(groundtruth.load(project.root).cameras, sol)


def score_cameras(gt: dict, sol: RigSolution) -> dict[str, float]:
    """Calibration errors of a solution against true cameras {name: Camera} (max over cameras / pairs),
    and the largest error / σ (cxcy_z_max, baseline_z_max)."""
    fx, cxcy, k1, cxcy_z = [], [], [], []
    for name, cam in sol.cameras.items():
        g = gt[name]
        fx += [abs(cam.K[0, 0] / g.K[0, 0] - 1), abs(cam.K[1, 1] / g.K[1, 1] - 1)]
        err = np.abs(cam.K[:2, 2] - g.K[:2, 2])
        cxcy += [float(err.max())]
        sd = sol.std.get(name, {})
        cxcy_z += [float(e / sd[k]) for e, k in zip(err, ("cx", "cy")) if sd.get(k, 0) > 0]
        k1.append(abs(cam.dist[0] - g.dist[0]))
    base, rot, base_z = [], [], []
    for p in sol.pairs.values():
        Rg, Tg = pair_from_cameras(gt[p.a], gt[p.b])
        base.append(abs(np.linalg.norm(p.T) - np.linalg.norm(Tg)))
        rot.append(float(angle_between_deg(p.R, Rg)))
        if p.baseline_std_mm > 0:
            base_z.append(base[-1] / p.baseline_std_mm)
    return {"fx_rel_err_max": max(fx), "cxcy_err_px_max": max(cxcy), "k1_err_max": max(k1),
            "baseline_err_mm_max": max(base, default=float("nan")),
            "rotation_err_deg_max": max(rot, default=float("nan")),
            "rms_px_max": max(sol.rms_px.values()),
            # error / reported σ: within 3 when the uncertainties are honest
            "cxcy_z_max": max(cxcy_z, default=float("nan")), "baseline_z_max": max(base_z, default=float("nan"))}


FAULT_BITS = {"blur": 1 | 2, "glare": 8}  # motion blur | defocus; specular glare (capture.synthetic flags)


def fault_scores(project, sol: RigSolution, det: Detections) -> dict[str, float]:
    """Per fault kind, the fraction of ground-truth faulty views rejected; and clean views wrongly rejected."""
    truth = groundtruth.load(project.root).calibration
    hits = {k: [0, 0] for k in FAULT_BITS}
    clean = [0, 0]
    for cam in sol.verdicts:
        if cam not in truth or "faults" not in truth[cam]:
            continue
        flags = np.asarray(truth[cam]["faults"]).astype(int)
        in_view = np.asarray(truth[cam].get("in_view", np.ones(len(flags), bool)), bool)
        for k, frame in enumerate(det.frames):
            if frame >= len(flags):
                continue
            rejected = sol.verdicts[cam][k] in REJECTED
            for kind, bits in FAULT_BITS.items():
                if flags[frame] & bits and in_view[frame]:
                    hits[kind][0] += rejected
                    hits[kind][1] += 1
            if flags[frame] == 0 and in_view[frame]:
                clean[0] += sol.verdicts[cam][k] in ("blurred", "outlier")
                clean[1] += 1
    out = {f"{kind}_rejected_frac": h / n for kind, (h, n) in hits.items() if n}
    if clean[1]:
        out["clean_rejected_frac"] = clean[0] / clean[1]
    return out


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
            Re, Te = pair_from_cameras(cameras[a], cameras[b])
            Rt, Tt = pair_from_cameras(gt.cameras[a], gt.cameras[b])
            rot.append(float(angle_between_deg(Re, Rt)))
            trans.append(float(np.linalg.norm(Te - Tt)))
    nan = float("nan")
    return {"fx_err_pct_max": max(fx, default=nan), "principal_err_px_max": max(pp, default=nan),
            "k1_err_max": max(k1, default=nan), "pair_rot_err_deg_max": max(rot, default=nan),
            "pair_trans_err_mm_max": max(trans, default=nan), "cameras": float(len(names))}
