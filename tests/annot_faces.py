"""A drawn 'face' with known iBUG-68 landmarks, for synthetic one- and two-camera projects (no real data)."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np


def _arc(cx: float, cy: float, rx: float, ry: float, a0: float, a1: float, n: int) -> np.ndarray:
    t = np.linspace(a0, a1, n)
    return np.stack([cx + rx * np.cos(t), cy + ry * np.sin(t)], 1)


def template(mouth_open: float = 0.0) -> np.ndarray:
    """68 iBUG-ordered points of a frontal face about 100 px wide, centred on (0, 0)."""
    jaw = _arc(0, -10, 52, 70, np.pi, 0, 17)[::-1] * [1, 1]
    jaw[:, 1] = np.abs(jaw[:, 1] + 10) - 10  # a U below the eyes
    brow_r = _arc(-24, -28, 14, 6, np.pi, 2 * np.pi, 5)
    brow_l = _arc(24, -28, 14, 6, np.pi, 2 * np.pi, 5)
    bridge = np.stack([np.zeros(4), np.linspace(-18, 6, 4)], 1)
    nostrils = np.stack([np.linspace(-9, 9, 5), [12, 14, 15, 14, 12]], 1)
    eye_r = _arc(-22, -14, 9, 4, np.pi, 3 * np.pi, 7)[:6]
    eye_l = _arc(22, -14, 9, 4, np.pi, 3 * np.pi, 7)[:6]
    outer = _arc(0, 34, 20, 7 + mouth_open, np.pi, 3 * np.pi, 13)[:12]
    inner = _arc(0, 34, 12, 2 + mouth_open, np.pi, 3 * np.pi, 9)[:8]
    return np.concatenate([jaw, brow_r, brow_l, bridge, nostrils, eye_r, eye_l, outer, inner]).astype(float)


def draw(shape: np.ndarray, hw: tuple[int, int] = (200, 180)) -> np.ndarray:
    """A BGR picture of the face whose landmarks are `shape` (68, 2) px."""
    img = np.full((*hw, 3), 60, np.uint8)
    s = np.round(shape * 4).astype(np.int32)
    kw = {"shift": 2, "lineType": cv2.LINE_AA}
    cv2.fillPoly(img, [np.concatenate([s[:17], s[17:27][::-1]])], (150, 170, 200), **kw)
    for a, b in ((17, 22), (22, 27), (27, 31), (31, 36)):
        cv2.polylines(img, [s[a:b]], False, (40, 50, 70), 2 * 4 // 4, **kw)
    for a, b, colour in ((36, 42, (30, 30, 30)), (42, 48, (30, 30, 30)), (48, 60, (60, 60, 150)),
                         (60, 68, (20, 10, 40))):
        cv2.fillPoly(img, [s[a:b]], colour, **kw)
    return cv2.GaussianBlur(img, (3, 3), 0)


def truth(n_frames: int, centre=(90.0, 100.0)) -> np.ndarray:
    """Per-frame landmarks (n, 68, 2): the face drifts a few px and the mouth opens and closes."""
    t = np.arange(n_frames)
    out = np.stack([template(3 + 3 * np.sin(i / 4)) for i in t])
    out += np.stack([centre[0] + 4 * np.sin(t / 9), centre[1] + 3 * np.cos(t / 7)], 1)[:, None]
    return out


def write_clip(path: Path, shapes: np.ndarray, fps: Fraction, audio_rate_hz: int = 44100) -> np.ndarray:
    """A video of the drawn faces with a mono audio track (a 440 Hz tone from 0.5 s); returns the audio."""
    from capture.media import write_video

    n_s = int(audio_rate_hz * len(shapes) / float(fps))
    t = np.arange(n_s) / audio_rate_hz
    audio = (0.5 * np.sin(2 * np.pi * 440 * t) * (t > 0.5)).astype(np.float32)
    write_video(path, (draw(s) for s in shapes), fps, audio=(audio, audio_rate_hz))
    return audio
