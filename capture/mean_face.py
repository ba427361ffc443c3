"""An average face on the iBUG 68-point markup, in millimetres: the default shape to draw a pose with.

Head frame: x towards image-right of a camera facing the subject, y down, z from the face into the head;
`mean_face_68()` is centred on the 68 points' centroid. The synthetic demo faces are drawn around it.
"""

from __future__ import annotations

import numpy as np


def template_xy_mm() -> np.ndarray:
    """Frontal (x, y) mm of the 68 iBUG points of an average face (y down, nose tip near the origin)."""
    phi = np.pi * np.arange(17) / 16
    jaw = np.stack([-70 * np.cos(phi), -30 + 105 * np.sin(phi) ** 1.15], -1)
    brow_r = np.stack([np.linspace(-58, -16, 5), -50 - 7 * np.sin(np.linspace(0.3, 2.8, 5))], -1)
    brow_l = brow_r[::-1] * [-1, 1]
    bridge = np.stack([np.zeros(4), [-38, -26, -13, 0]], -1)
    nostrils = np.array([[-14, 8], [-7, 10.5], [0, 11.5], [7, 10.5], [14, 8]], float)
    eye_r = np.array([[-45, -35], [-37, -39.5], [-27, -39.5], [-19, -34], [-27, -31], [-37, -31]], float)
    eye_l = eye_r[[3, 2, 1, 0, 5, 4]] * [-1, 1]
    outer = np.array([[-25, 32], [-15, 27], [-6, 24], [0, 25], [6, 24], [15, 27], [25, 32],
                      [15, 39], [6, 42], [0, 43], [-6, 42], [-15, 39]], float)
    inner = np.array([[-21, 32], [-7, 31], [0, 31], [7, 31], [21, 32], [7, 33], [0, 33], [-7, 33]], float)
    return np.concatenate([jaw, brow_r, brow_l, bridge, nostrils, eye_r, eye_l, outer, inner])


def template_depth_mm(xy: np.ndarray) -> np.ndarray:
    """Depth z (mm, into the head) of each template point: a curved face with a protruding nose."""
    x = xy[:, 0]
    z = -10 + 0.009 * x ** 2
    phi = np.pi * np.arange(17) / 16
    z[:17] = -15 + 95 * np.cos(phi) ** 2
    z[27:31] = [-18, -24, -30, -37]
    z[31:36] = [-18, -24, -27, -24, -18]
    z[36:48] = -12 + 0.008 * x[36:48] ** 2
    z[48:68] = -24 + 0.012 * x[48:68] ** 2
    return z


def mean_face_68() -> np.ndarray:
    """The average face's 68 landmarks (68 x 3 mm, head frame, centred on their centroid)."""
    xy = template_xy_mm()
    pts = np.column_stack([xy, template_depth_mm(xy)])
    return pts - pts.mean(axis=0)
