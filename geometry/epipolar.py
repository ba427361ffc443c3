"""Epipolar curves: the image in one camera of the ray through a pixel of another.

Under lens distortion the epipolar line bends, so it is drawn as the projection of points sampled along the
ray (geometrically spaced in depth, denser near the camera where the curve moves fastest). One function,
used by the Calibration panel's pair check and by the Tracking panel's cross-view guides.
"""

from __future__ import annotations

import numpy as np

from geometry.camera import Camera


def epipolar_curve(cam_from: Camera, cam_to: Camera, uv_px: np.ndarray,
                   depths_mm: tuple[float, float] = (300.0, 6000.0), samples: int = 64) -> np.ndarray:
    """(K, 2) px in `cam_to` of the ray through pixel `uv_px` of `cam_from`: points in front of `cam_to`
    whose image lies within one image size of its frame (far-off samples would only stretch the view)."""
    ray = cam_from.rays(np.asarray(uv_px, float).reshape(1, 2))[0]
    depth_mm = np.geomspace(*depths_mm, samples)
    pts_mm = cam_from.centre_mm + depth_mm[:, None] * ray
    uv = cam_to.project(pts_mm[cam_to.depth(pts_mm) > 0])
    if cam_to.width and cam_to.height:
        w, h = cam_to.width, cam_to.height
        uv = uv[(uv[:, 0] > -w) & (uv[:, 0] < 2 * w) & (uv[:, 1] > -h) & (uv[:, 1] < 2 * h)]
    return uv
