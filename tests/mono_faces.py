"""Realistic moving 120-point faces for the monocular-pose tests: one subject, several clips.

The subject's neutral mesh comes from capture.synthetic.mesh120; each clip has its own head motion (the
thesis' speaker statistics, nod 5.9 deg, yaw 2.7 deg, roll 3.7 deg std) and face motion: jaw, lips and brows
move a lot (syllable-rate jaw opening, rounding, spreading, brow raises, blinks) and every point wanders
0.3-1 mm on its own. Shapes are head frame (mm); the truth rotation is head -> camera with the head facing it.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from capture.synthetic import mesh120, motion
from geometry.rotations import euler_to_matrix

FPS = 25.0
HEAD_STD_DEG = (5.9, 2.7, 3.7)


def subject_mesh(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(neutral 120-point mesh (120, 3) mm, its deformation basis (5, 120, 3)) of one subject."""
    rng = np.random.default_rng(1000 + seed)
    verts = mesh120.neutral_mesh_mm(rng)
    return verts, mesh120._basis120(verts)


def _pulses(rng: np.random.Generator, T: int, rate_hz: float, width_s: float, fps: float) -> np.ndarray:
    """0..1 smooth bumps at random times, about `rate_hz` per second."""
    x = (rng.random(T) < rate_hz / fps).astype(float) * rng.uniform(0.4, 1.0, T)
    y = gaussian_filter1d(x, width_s * fps) * width_s * fps * np.sqrt(2 * np.pi)
    return np.clip(y, 0, 1)


def skin_slide_mm(rng: np.random.Generator, T: int, M: int, fps: float) -> np.ndarray:
    """Each point's own smooth wander (T, M, 3) mm, RMS drawn in 0.3-1 mm per point (as mesh120's)."""
    x = gaussian_filter1d(rng.normal(0, 1, (T + 60, M, 3)), 0.15 * fps, axis=0)[30:-30]
    x /= np.sqrt((x ** 2).sum(-1).mean(0))[None, :, None] + 1e-12
    return x * rng.uniform(0.3, 1.0, M)[None, :, None]


def clip(verts: np.ndarray, basis: np.ndarray, seed: int, frames: int = 250, fps: float = FPS
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(shapes (T, 120, 3) head frame mm, rotation (T, 3) nod/yaw/roll deg, translation (T, 3) mm) of a clip
    whose first 0.4 s is a neutral hold."""
    rng = np.random.default_rng(seed)
    T = frames
    still = np.zeros(T)
    still[: int(0.4 * fps)] = 1.0
    talk = 1 - gaussian_filter1d(still, 0.08 * fps)
    jaw = _pulses(rng, T, 4.0, 0.06, fps)
    params = np.stack([jaw, _pulses(rng, T, 1.0, 0.12, fps), _pulses(rng, T, 1.0, 0.12, fps),
                       _pulses(rng, T, 0.5, 0.15, fps), _pulses(rng, T, 0.3, 0.05, fps) * 3], 1)
    params = np.clip(params, 0, 1) * talk[:, None]
    shapes = verts[None] + np.einsum("tk,kvc->tvc", params, basis)
    shapes += skin_slide_mm(rng, T, shapes.shape[1], fps) * (1 - 0.8 * still)[:, None, None]
    rot = np.stack([motion.smooth_noise(rng, T, fps, c) * s for c, s in zip((1.2, 0.7, 1.0), HEAD_STD_DEG)], 1)
    rot *= talk[:, None]
    R = euler_to_matrix(rot)
    trans = motion.NECK_PIVOT_MM - R @ motion.NECK_PIVOT_MM
    trans += np.stack([motion.smooth_noise(rng, T, fps, 0.3) for _ in range(3)], 1) * [3.0, 2.0, 4.0]
    return shapes, rot, trans


def project(camera, shapes: np.ndarray, rot_deg: np.ndarray, trans_mm: np.ndarray, distance_mm: float = 600.0,
            noise_px: float = 0.0, seed: int = 0) -> np.ndarray:
    """Pixels (T, M, 2) of head-frame shapes posed by (rotation, translation) `distance_mm` in front of the
    camera (head frame axes = camera axes when facing it), distortion included, plus Gaussian noise."""
    R = euler_to_matrix(rot_deg)
    cam_pts = shapes @ np.swapaxes(R, -1, -2) + (trans_mm + [0.0, 0.0, distance_mm])[:, None, :]
    world = (cam_pts - camera.t) @ camera.R  # camera.to_camera inverts this
    uv = camera.project(world)
    return uv + np.random.default_rng(seed).normal(0, noise_px, uv.shape) if noise_px else uv


def neutral_reference(shapes: np.ndarray, n: int = 10) -> np.ndarray:
    """The mean of a clip's first n (neutral) frames, centred."""
    ref = shapes[:n].mean(0)
    return ref - ref.mean(0)


def rms_after_mean_deg(est: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-axis RMS (deg) of est - truth after removing the mean difference, over finite frames."""
    d = est - truth
    d = d[np.isfinite(d).all(1)]
    return np.sqrt(((d - d.mean(0)) ** 2).mean(0))
