"""Synthetic calibration footage with known cameras (used by the other test_calib* modules), and checks
that the renderer + detector reproduce the true corner projections."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from geometry.board import (
    blur_score,
    board_points,
    detect,
    grid_symmetries,
    mark_blurred,
    pixel_rays,
    render_board,
)
from geometry.camera import Camera, look_at
from geometry.rotations import euler_to_matrix

COLS, ROWS, SQUARE = 9, 5, 20.0
W, H = 360, 640


@dataclass
class SynthRig:
    """True cameras, per-frame board poses, rendered grey images per camera, and the faults injected."""

    cameras: dict[str, Camera]
    poses: list[tuple[np.ndarray, np.ndarray]]
    images: dict[str, list[np.ndarray]]
    faults: dict[int, str]


def make_cameras(seed: int = 0, names: tuple[str, ...] = ("L", "C", "R")) -> dict[str, Camera]:
    """Three portrait cameras 45 deg apart, ~0.8 m from the origin, mild distortion."""
    rng = np.random.default_rng(seed)
    cams = {}
    for name, az in zip(names, (-45.0, 0.0, 45.0)):
        a = np.deg2rad(az + rng.uniform(-2, 2))
        d = 800 + rng.uniform(-30, 30)
        R, t = look_at(np.array([d * np.sin(a), rng.uniform(-30, 30), -d * np.cos(a)]), np.zeros(3),
                       down=(0, 1, 0))
        f = 800 * rng.uniform(0.97, 1.03)
        K = np.array([[f, 0, W / 2 + rng.normal(0, 4)], [0, f * 1.001, H / 2 + rng.normal(0, 4)], [0, 0, 1]])
        dist = [rng.choice([-1, 1]) * rng.uniform(0.05, 0.1), rng.uniform(-0.05, 0.05), 1e-4, -2e-4, 0]
        cams[name] = Camera(name, K, dist, R, t, W, H)
    return cams


def board_pose(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random board pose near the origin, roughly facing the centre camera (board -> world)."""
    ang = np.array([rng.uniform(-40, 40), rng.uniform(-25, 25), rng.uniform(-30, 30)])
    R = euler_to_matrix(ang)
    centre = np.array([(COLS - 1) * SQUARE / 2, (ROWS - 1) * SQUARE / 2, 0])
    t = np.array([rng.uniform(-70, 70), rng.uniform(-150, 150), rng.uniform(-150, 100)]) - R @ centre
    return R, t


def make_rig(n_frames: int = 20, seed: int = 0, faults: dict[int, str] | None = None,
             names: tuple[str, ...] = ("L", "C", "R"), noise: float = 2.0) -> SynthRig:
    """Render n_frames board poses through the cameras; faults: {frame: 'glare'|'blur'|'edge'}."""
    rng = np.random.default_rng(seed)
    cams = make_cameras(seed, names)
    rays = {n: pixel_rays(c) for n, c in cams.items()}
    poses = [board_pose(rng) for _ in range(n_frames)]
    faults = faults or {}
    images: dict[str, list[np.ndarray]] = {n: [] for n in cams}
    for f, (R, t) in enumerate(poses):
        for n, cam in cams.items():
            img = render_board(cam, R, t, COLS, ROWS, SQUARE, rays=rays[n]).astype(float)
            kind = faults.get(f)
            if kind == "glare":
                uv = cam.project(board_points(COLS, ROWS, SQUARE) @ R.T + t).mean(axis=0)
                mask = np.zeros((H, W), np.uint8)
                cv2.ellipse(mask, (int(uv[0]), int(uv[1])), (70, 45), 30, 0, 360, 255, -1)
                img = np.maximum(img, cv2.GaussianBlur(mask, (0, 0), 6).astype(float))
            elif kind == "blur":
                img = cv2.GaussianBlur(img, (0, 0), 2.5)
            img = img + rng.normal(0, noise, img.shape)
            images[n].append(np.clip(img, 0, 255).astype(np.uint8))
    return SynthRig(cams, poses, images, faults)


def true_corners(rig: SynthRig, cam: str, frame: int) -> np.ndarray:
    """Projection of the board's inner corners in one view (N x 2 px)."""
    R, t = rig.poses[frame]
    return rig.cameras[cam].project(board_points(COLS, ROWS, SQUARE) @ R.T + t)


def label_free_rms(found: np.ndarray, truth: np.ndarray) -> float:
    """RMS distance (px) between corner sets, under the best of the grid's relabellings."""
    return min(float(np.sqrt(np.mean(np.sum((found[p] - truth) ** 2, axis=1))))
               for p in grid_symmetries(COLS, ROWS))


def test_detected_corners_match_projection():
    rig = make_rig(n_frames=4, seed=3)
    errs = []
    for cam in rig.cameras:
        for f in range(4):
            d = detect(rig.images[cam][f], COLS, ROWS)
            if d.usable:
                errs.append(label_free_rms(d.corners, true_corners(rig, cam, f)))
    assert len(errs) >= 8
    assert np.median(errs) < 0.1, errs


def test_faults_get_their_reasons():
    rig = make_rig(n_frames=5, seed=5, faults={0: "glare", 1: "blur"})
    dets = [detect(im, COLS, ROWS) for im in rig.images["C"]]
    found_blur = np.median([blur_score(im) for im, d in zip(rig.images["C"], dets) if d.found])
    reasons = mark_blurred([d.reason for d in dets], [d.blur for d in dets], found_blur)
    assert reasons[0] == "not found"  # glare breaks the detection, and the frame is not blurred
    assert reasons[1] == "blurred"  # by edge width when found, by the whole-frame score when not
    assert reasons[2:4] == [None, None]
