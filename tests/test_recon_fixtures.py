"""Shared synthetic fixtures for the reconstruction tests (no tests here): a 3-camera rig, a face-like
68-point shape, rigid head motions with known answers."""

from __future__ import annotations

import numpy as np

from geometry.camera import Camera, look_at
from geometry.rotations import euler_to_matrix

STABLE = [27, 28, 39, 42]


def rig(distortion: bool = True) -> list[Camera]:
    """Left, centre, right cameras 1 m from a head at the origin, 30 degrees apart, with lens distortion."""
    cams = []
    for name, ang in (("left", -30.0), ("centre", 0.0), ("right", 30.0)):
        a = np.deg2rad(ang)
        centre = np.array([1000 * np.sin(a), 0.0, -1000 * np.cos(a)])
        R, t = look_at(centre, np.zeros(3), down=(0, 1, 0))
        K = np.array([[1800.0, 0, 960], [0, 1800.0, 540], [0, 0, 1]])
        dist = np.array([-0.12, 0.08, 0.0005, -0.0003, 0.0]) if distortion else np.zeros(5)
        cams.append(Camera(name, K, dist, R, t, 1920, 1080))
    return cams


def face(rng: np.random.Generator, m: int = 68) -> np.ndarray:
    """A face-sized point cloud (m, 3) in mm, head frame (x through the ears, y down, z away from the face)."""
    pts = rng.normal(size=(m, 3)) * np.array([35.0, 45.0, 15.0])
    pts[:, 2] -= 20.0
    return pts


def motion(rng: np.random.Generator, frames: int, max_deg: float = 25.0) -> tuple[np.ndarray, np.ndarray]:
    """Random smooth-ish head poses: angles (frames, 3) deg and translations (frames, 3) mm."""
    ang = rng.uniform(-max_deg, max_deg, size=(frames, 3))
    trans = rng.normal(size=(frames, 3)) * 20.0
    return ang, trans


def world_shapes(head: np.ndarray, ang: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """Head-frame shapes (frames, m, 3) (or one (m,3)) placed in the world: R(ang) x + t."""
    R = euler_to_matrix(ang)
    return np.einsum("fij,f...mj->f...mi", R, np.broadcast_to(head, (len(ang),) + head.shape[-2:])) + \
        trans[:, None, :]
