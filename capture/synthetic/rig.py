"""The synthetic rig's geometry: sizes, true camera parameters and each subject's seat.

World frame (mm): y down. Subject A sits at the origin facing -z; subject B sits 3.2 m away facing +z.
Each subject's *seat frame* has the axes of that subject's centre camera (x image-right, y down, z away
from the camera) and its origin at the neutral head centroid; head pose is expressed in the seat frame:
X_world = R_seat @ (R_pose @ X_head + t_pose) + t_seat.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from capture.rig import Rig
from geometry.camera import Camera, look_at
from geometry.errors import InputError


@dataclass(frozen=True)
class Size:
    """How big a synthetic session is: resolution, takes, utterances and their length, calibration clip."""

    name: str
    width: int
    height: int
    takes: int
    words: tuple[int, int]  # words per utterance (min, max)
    calibration_frames: int
    calibration_keys: int
    utterances: int = 4  # per take, alternating between the subjects


SIZES = {
    "tiny": Size("tiny", 180, 320, 1, (1, 2), 96, 8),
    "demo": Size("demo", 360, 640, 5, (5, 8), 600, 24, 5),
    "full": Size("full", 720, 1280, 3, (5, 9), 600, 24),
}
FOCAL_FULL_PX = 3400.0  # at 1280 px image height: ~0.75 m of height visible at 2 m
CAMERA_DISTANCE_MM = 2000.0
SUBJECT_GAP_MM = 3200.0


def size_spec(size: str) -> Size:
    """The Size called `size` (InputError otherwise)."""
    if size not in SIZES:
        raise InputError(f"unknown demo size {size!r}", hint=f"use one of {sorted(SIZES)}")
    return SIZES[size]


def rot_y(deg: float) -> np.ndarray:
    """Rotation about the world's vertical (y) axis."""
    a = np.deg2rad(deg)
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def seats(rig: Rig) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(R_seat, t_seat) per subject: seat frame -> world."""
    out = {}
    for i, s in enumerate(rig.subjects):
        out[s.name] = (rot_y(180.0 * (i % 2)), np.array([0.0, 0.0, -SUBJECT_GAP_MM * i]))
    return out


def make_cameras(rig: Rig, size: Size, rng: np.random.Generator) -> dict[str, Camera]:
    """True cameras: left/centre/right ~45 deg apart at ~2 m from each head, mild distortion."""
    seat = seats(rig)
    cams = {}
    azimuth = {"left": -45.0, "centre": 0.0, "right": 45.0}
    scale = size.height / 1280.0
    for spec in rig.cameras:
        R_s, t_s = seat[spec.subject]
        az = azimuth.get(spec.position, 0.0) + rng.uniform(-2, 2)
        d = CAMERA_DISTANCE_MM + rng.uniform(-80, 80)
        a = np.deg2rad(az)
        c_seat = np.array([d * np.sin(a), rng.uniform(-60, 20), -d * np.cos(a)])
        target = np.array([rng.uniform(-15, 15), rng.uniform(-5, 25), 0.0])
        R_wc, t_wc = look_at(R_s @ c_seat + t_s, R_s @ target + t_s, down=(0, 1, 0))
        f = FOCAL_FULL_PX * scale * rng.uniform(0.97, 1.03)
        K = np.array([[f, 0, size.width / 2 - 0.5 + rng.normal(0, 0.01 * size.width)],
                      [0, f * rng.uniform(0.998, 1.002), size.height / 2 - 0.5 + rng.normal(0, 0.01 * size.height)],
                      [0, 0, 1]])
        k1 = rng.choice([-1, 1]) * rng.uniform(0.05, 0.1)
        # decentering (p1, p2) of a well-centred lens: at this ~12 deg field of view a p of 4e-4 shifts the
        # best-fitting principal point by ~3 px, so larger values would leave the true one ill-defined
        dist = np.array([k1, rng.uniform(-0.05, 0.05), rng.normal(0, 5e-5), rng.normal(0, 5e-5), 0.0])
        cams[spec.name] = Camera(spec.name, K, dist, R_wc, t_wc, size.width, size.height)
    return cams
