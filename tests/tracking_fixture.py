"""A small calibrated three-camera project with tracked landmarks, for the Tracking panel's tests.

A face-like 68-point 3D shape nods slowly in front of three cameras 45° apart; each frame is drawn as
dots at the projected landmarks (so the pictures and the landmarks agree), stored losslessly. A few
frames carry injected faults (a jump, a high fit error) so the bad-frame queue has something to find.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from capture.calibration_store import save_cameras
from capture.media import write_video
from capture.project import MediaRef, Project, Take
from capture.rig import dyadic_rig
from capture.store import STATUS, write_array
from geometry.camera import Camera, look_at
from geometry.rotations import euler_to_matrix

W, H = 160, 200
RATE = Fraction(60000, 1001)
BAD_JUMP, BAD_ERROR = 23, 41


def face_points_mm() -> np.ndarray:
    """68 points on a face-like surface (iBUG order: jaw, brows, nose, eyes, mouth), head frame, mm."""
    pts = []
    for a in np.linspace(-1.2, 1.2, 17):  # jaw
        pts.append([70 * np.sin(a), 30 + 55 * np.cos(a) * 0.9, -40 * (1 - np.cos(a))])
    for side in (-1, 1):  # brows
        for x in np.linspace(15, 55, 5)[:: -side if side < 0 else 1]:
            pts.append([side * x, -40 - 6 * np.sin((x - 15) / 40 * np.pi), 8])
    pts = pts[:17] + pts[17:22][::-1] + pts[22:27]
    for y in np.linspace(-28, 5, 4):  # nose bridge
        pts.append([0, y, 20 + 0.3 * (y + 28)])
    for x in np.linspace(-14, 14, 5):  # nostrils
        pts.append([x, 12, 18 - 0.1 * abs(x)])
    for cx in (-32, 32):  # eyes
        for t in np.linspace(0, 2 * np.pi, 7)[:-1]:
            pts.append([cx + 12 * np.cos(t + np.pi), -22 + 5 * np.sin(t), 5])
    for t in np.linspace(0, 2 * np.pi, 13)[:-1]:  # outer lip
        pts.append([25 * np.cos(t + np.pi), 38 + 10 * np.sin(t), 10])
    for t in np.linspace(0, 2 * np.pi, 9)[:-1]:  # inner lip
        pts.append([16 * np.cos(t + np.pi), 38 + 4 * np.sin(t), 9])
    return np.asarray(pts, float)[:68]


def rig_cameras(subject: str = "A", w: int = W, h: int = H) -> dict[str, Camera]:
    """Left, centre, right cameras 45° apart at 2 m, looking at the origin (portrait frames)."""
    f = 900.0 * w / W
    K = np.array([[f, 0, w / 2], [0, f, h / 2], [0, 0, 1]])
    cams = {}
    for name, ang in (("left", -45), ("centre", 0), ("right", 45)):
        a = np.deg2rad(ang)
        centre = np.array([2000 * np.sin(a), 0.0, -2000 * np.cos(a)])
        R, t = look_at(centre, np.zeros(3), down=(0, 1, 0))
        cams[f"{subject}_{name}"] = Camera(f"{subject}_{name}", K, np.array([-0.05, 0, 0, 0, 0]), R, t, w, h)
    return cams


def truth_motion(frames: int) -> tuple[np.ndarray, np.ndarray]:
    """(angles_deg (F,3), translation_mm (F,3)) of a slow nod and sway."""
    t = np.arange(frames) / float(RATE)
    ang = np.stack([8 * np.sin(2 * np.pi * 0.5 * t), 12 * np.sin(2 * np.pi * 0.3 * t), 3 * np.sin(t)], -1)
    tr = np.stack([10 * np.sin(t), 5 * np.cos(t), np.zeros_like(t)], -1)
    return ang, tr


def draw(uv: np.ndarray, w: int = W, h: int = H) -> np.ndarray:
    """A frame with a dot at each landmark on a textured grey background."""
    yy, xx = np.mgrid[:h, :w]
    img = np.repeat((90 + 20 * np.sin(xx / 7.0) * np.cos(yy / 9.0)).astype(np.uint8)[..., None], 3, axis=2)
    for x, y in uv:
        if np.isfinite(x):
            cv2.circle(img, (int(round(x)), int(round(y))), 2, (230, 230, 230), -1, lineType=cv2.LINE_AA)
    return img


def make_tracked_project(root: Path, frames: int = 120, w: int = W, h: int = H) -> Project:
    """The project described in the module docstring; returns it open."""
    project = Project.create(root, dyadic_rig(width=w, height=h), name="tracked")
    cams = rig_cameras(w=w, h=h)
    shape = face_points_mm()
    ang, tr = truth_motion(frames)
    world = shape[None] @ np.swapaxes(euler_to_matrix(ang), -1, -2) + tr[:, None]
    take = Take(name="T01", frames=frames)
    rng = np.random.default_rng(0)
    with project.store.transaction() as f:
        save_cameras(f, cams, provenance={"source": "test fixture"})
        for name, cam in cams.items():
            uv = cam.project(world)
            rel = f"media/T01/{name}.mkv"
            write_video(root / rel, (draw(u, w, h) for u in uv), RATE, codec="ffv1")
            take.cameras[name] = MediaRef(path=rel)
            lm = uv + rng.normal(scale=0.2, size=uv.shape)
            err = np.abs(rng.normal(1.0, 0.1, frames))
            if name == "A_centre":
                lm[BAD_JUMP] += 12.0
                err[BAD_ERROR] = 9.0
            g = f"takes/T01/{name}"
            write_array(f, f"{g}/landmarks", lm.astype(np.float32), units="px", stage="test")
            write_array(f, f"{g}/fit_error", err.astype(np.float32), units="grey", stage="test")
            write_array(f, f"{g}/status", np.full(frames, STATUS["tracked"], np.uint8), units="code", stage="test")
            write_array(f, f"{g}/point_source", np.full((frames, 68), STATUS["tracked"], np.uint8), units="code",
                        stage="test")
    project.add_take(take)
    return project
