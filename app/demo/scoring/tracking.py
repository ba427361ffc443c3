"""Demo step `tracking`: hand labels from the ground truth (standing in for a wrangler), one AAM per camera,
every stream tracked, then the landmarks and the failure spans scored against the ground truth."""

from __future__ import annotations

import os
import warnings
from typing import Any

import numpy as np

from app.demo.annotation import choose_training_frames
from app.jobs import track
from app.jobs.base import JobContext
from app.jobs.stage import execute
from capture import groundtruth
from capture.groundtruth import GroundTruth
from capture.store import STATUS
from geometry.smoothing import true_runs


def demo_step(project, ctx: JobContext, state: dict[str, Any]) -> dict[str, float]:
    """Annotate extreme poses from the ground truth, build one AAM per camera, track all, score."""
    from tracking.annotations import annotate
    from tracking.markup import markup_for

    gt = groundtruth.load(project.root)
    subject_of = {c.name: c.subject for c in project.config.rig.cameras}
    takes = sorted(project.config.takes)
    n_train = {"tiny": 6, "demo": 8, "full": 10}.get(state.get("size", "demo"), 8)
    ctx.report(0.0, "annotating training frames")
    cameras = sorted({c for t in takes for c in project.take(t).cameras})
    modelled = []
    anchors = 0
    every = int(state.get("anchor_every_frames", 120))
    for cam in cameras:
        take = takes[0]
        labels, usable = demo_annotation(gt, take, cam, subject_of[cam])
        frames = choose_training_frames(gt.pose[take][subject_of[cam]], usable, n_train, labels, n_train // 2,
                                        markup_for(project, labels.shape[1]).mouth_points())
        if len(frames) < 4:
            continue  # a camera that never sees its subject well gets no model
        for fr in frames:  # streams and annotations are on the take clock, as the ground truth is
            annotate(project, take, cam, fr, labels[fr], len(labels))
        modelled.append(cam)
        # the wrangler also corrects one frame every `every` frames of each stream: anchors to track from
        for tk in takes:
            lab, use = demo_annotation(gt, tk, cam, subject_of[cam])
            for fr in anchor_frames(use, every, exclude=frames if tk == take else []):
                project.journal.append("set_points", take=tk, camera=cam, frame=int(fr),
                                       points=list(range(lab.shape[1])), xy=lab[fr].tolist(),
                                       n_points=lab.shape[1], frames=len(lab), source="corrected")
                anchors += 1
    project.checkpoint()
    build_models(ctx.sub(0.05, 0.3), project, modelled)
    # the stage's own run: every stream tracked, then lost frames recovered from the other views
    res = execute("track", ctx.sub(0.3, 1.0), project, track.Settings.for_project(
        project, cameras=modelled, workers=int(state.get("track_workers", min(os.cpu_count() or 1, 4)))))
    summary = res.to_json()
    state["tracking"] = summary
    cv = summary["cross_view"]
    return {**score(project, gt, summary), "anchor_frames": float(anchors),
            "cross_view_recovered": float(cv.get("recovered", 0)), "cross_view_tried": float(cv.get("tried", 0)),
            **recovered_scores(project, gt, cv)}


def build_models(ctx: JobContext, project, cameras: list[str]) -> None:
    """Build and save each camera's AAM from its annotations, two cameras at a time in spawned processes (a
    build is single-threaded: mostly detection, decoding and the cascade's regressions), or here when one core."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from app.jobs.base import die_with_parent

    if (os.cpu_count() or 1) < 2 or len(cameras) < 2:
        for i, cam in enumerate(cameras):
            ctx.report(i / len(cameras), f"AAM {cam}")
            _build_one(str(project.root), cam)
        return
    with ProcessPoolExecutor(2, mp_context=get_context("spawn"), initializer=die_with_parent,
                             initargs=(os.getpid(),)) as pool:
        futures = [pool.submit(_build_one, str(project.root), cam) for cam in cameras]
        for i, (cam, fut) in enumerate(zip(cameras, futures, strict=True)):
            fut.result()
            ctx.report((i + 1) / len(cameras), f"AAM {cam}")


def _build_one(root: str, camera: str) -> None:
    """Worker: build and save one camera's AAM in the project at `root` (its own handle on the project)."""
    from capture.project import Project
    from tracking.annotations import build_camera_model

    project = Project.open(root)
    try:
        build_camera_model(project, camera)
    finally:
        project.close()


def recovered_scores(project, gt, cross_view: dict[str, Any]) -> dict[str, float]:
    """The frames the cross-view pass recovered, scored against the truth: the mean and 95th-percentile
    landmark error (px, visible points) over every recovered frame (NaN when none was recovered)."""
    errs = []
    for s in cross_view.get("streams", []):
        take, cam = s["take"], s["camera"]
        frames = [f for a, b in s.get("recovered_frames", []) for f in range(a, b)]
        if not frames:
            continue
        lm = project.store.array(f"takes/{take}/{cam}/landmarks")[frames]
        d = np.linalg.norm(lm - gt.landmarks2d[take][cam][frames], axis=-1)
        errs.append(d[gt.visible[take][cam][frames]])
    e = np.concatenate(errs) if errs else np.zeros(0)
    return {"cross_view_err_px_mean": float(e.mean()) if e.size else float("nan"),
            "cross_view_err_px_p95": float(np.percentile(e, 95)) if e.size else float("nan")}


def demo_annotation(gt, take: str, camera: str, subject: str) -> tuple[np.ndarray, np.ndarray]:
    """All-68-point 'hand' labels (frames, 68, 2) and which frames are usable for training.

    Visible points come from the 2D ground truth; self-occluded ones (side views) where a wrangler would
    place them, i.e. the projection of the 3D truth. Usable: recorded, in frame, not occluded, >= 80 % visible.
    """
    truth = gt.landmarks2d[take][camera]
    proj = gt.cameras[camera].project(gt.shape3d_world[take][subject].reshape(-1, 3)).reshape(truth.shape)
    labels = np.where(np.isfinite(truth), truth, proj)
    vis = gt.visible[take][camera]
    usable = (gt.in_frame[take][camera] & ~gt.occluded[take][camera] & gt.recorded[take][camera]
              & (vis.mean(-1) >= 0.8) & np.isfinite(labels).all((1, 2)))
    return labels, usable


def anchor_frames(usable: np.ndarray, every: int, exclude=()) -> list[int]:
    """One usable frame near each multiple of `every` (the frames a wrangler would correct to anchor tracking)."""
    idx = np.flatnonzero(usable)
    out = []
    for target in range(0, len(usable), max(every, 1)):
        if len(idx) == 0:
            break
        f = int(idx[np.argmin(np.abs(idx - target))])
        if abs(f - target) < every // 2 and f not in out and f not in exclude:
            out.append(f)
    return out


def score(project, gt, summary: dict[str, Any]) -> dict[str, float]:
    """Landmark error on tracked frames, bad spans marked tracked, and the fit rate, against ground truth."""
    errs: list[np.ndarray] = []
    missed = spans = wrong = 0
    for s in summary["streams"]:
        take, cam = s["take"], s["camera"]
        g = f"takes/{take}/{cam}"
        lm = project.store.array(f"{g}/landmarks")
        status = project.store.array(f"{g}/status")
        truth = gt.landmarks2d[take][cam]  # both on the take clock
        vis = gt.visible[take][cam]
        n = min(len(lm), len(truth))
        tracked = status[:n] == STATUS["tracked"]
        d = np.linalg.norm(lm[:n] - truth[:n], axis=-1)
        errs.append(d[tracked[:, None] & vis[:n]])
        recorded = gt.recorded[take][cam][:n]
        bad = (gt.occluded[take][cam][:n] | ~gt.in_frame[take][cam][:n]) & recorded
        for a, b in true_runs(bad):
            spans += 1
            missed += bool(tracked[a:b].any())
            # a tracked frame in the span whose visible landmarks are off by > 3 px carried a wrong shape
            err_in = np.where(vis[a:b], d[a:b], np.nan)
            with np.errstate(invalid="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                wrong += bool((tracked[a:b] & (np.nanmean(err_in, axis=1) > 3.0)).any())
    e = np.concatenate(errs) if errs else np.zeros(0)
    fits = sum(s["fits"] for s in summary["streams"])
    fit_s = sum(s["fit_seconds"] for s in summary["streams"])
    return {"landmark_err_px_mean": float(e.mean()) if e.size else float("nan"),
            "landmark_err_px_p95": float(np.percentile(e, 95)) if e.size else float("nan"),
            "failure_spans_missed": float(missed), "failure_spans": float(spans),
            "failure_spans_wrong_shape": float(wrong),
            "fits_per_s": fits / max(fit_s, 1e-9)}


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
