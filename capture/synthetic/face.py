"""A synthetic face on the iBUG 68-point scheme: per-subject 3D shape, mesh, texture and deformation basis.

Head frame (mm): x towards image-right of a camera facing the subject (the subject's left), y down, z from
the face into the head; origin at the centroid of the 68 neutral landmarks. The mesh is the 68 landmarks
plus a few forehead vertices (not landmarks) so the texture covers the brow region.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial import Delaunay

from capture.mean_face import template_depth_mm as _template_depth
from capture.mean_face import template_xy_mm as _template_xy

N_LANDMARKS = 68
DEFORM_NAMES = ("jaw_open", "lip_round", "lip_spread", "brow_raise", "blink")
TEXTURE_PX = 256


def _forehead_xy() -> np.ndarray:
    """Extra mesh vertices above the brows (mm) so the forehead is textured."""
    a = np.linspace(0.25, np.pi - 0.25, 7)
    return np.stack([-62 * np.cos(a), -62 - 28 * np.sin(a)], -1)


@dataclass
class Face:
    """One subject's face: neutral mesh (V x 3 mm, first 68 = landmarks), triangles, texture, basis."""

    subject: str
    vertices: np.ndarray  # V x 3 neutral, head frame, mm
    triangles: np.ndarray  # K x 3 vertex indices
    texcoords: np.ndarray  # V x 2 texture pixels
    texture: np.ndarray  # TEXTURE_PX x TEXTURE_PX x 3 BGR uint8
    basis: np.ndarray  # len(DEFORM_NAMES) x V x 3 mm per unit parameter
    dot_bgr: tuple[int, int, int]
    hair_bgr: tuple[int, int, int]
    skin_bgr: tuple[int, int, int]
    n_landmarks: int = N_LANDMARKS  # the first n vertices are landmarks

    @property
    def reference(self) -> np.ndarray:
        """The neutral landmarks (n_landmarks x 3 mm, head frame)."""
        return self.vertices[: self.n_landmarks]

    def deform(self, params: np.ndarray) -> np.ndarray:
        """Mesh vertices (T x V x 3 mm, head frame) for deformation parameters (T x len(DEFORM_NAMES))."""
        return self.vertices[None] + np.einsum("tk,kvc->tvc", np.asarray(params, float), self.basis)


def make_face(subject: str, rng: np.random.Generator) -> Face:
    """A plausible face for `subject`, its proportions drawn from `rng` (so subjects differ)."""
    xy = _template_xy()
    z = _template_depth(xy)
    sx, sy = rng.uniform(0.9, 1.1), rng.uniform(0.92, 1.08)
    pts = np.column_stack([xy[:, 0] * sx, xy[:, 1] * sy, z])
    pts[27:36, 2] -= rng.uniform(-4, 6)  # nose protrusion
    pts[27:31, 1] *= rng.uniform(0.92, 1.08)  # nose length
    pts[36:48, 0] *= rng.uniform(0.94, 1.06)  # eye spacing
    pts[48:68, 0] *= rng.uniform(0.9, 1.12)  # mouth width
    pts[:17, 0] *= rng.uniform(0.92, 1.06)  # jaw width
    pts[5:12, 1] += rng.uniform(-5, 6)  # chin height
    fh = _forehead_xy() * [sx, sy]
    fh3 = np.column_stack([fh, -8 + 0.01 * fh[:, 0] ** 2 + 0.2 * (fh[:, 1] + 62)])
    verts = np.concatenate([pts, fh3])
    centroid = verts[:N_LANDMARKS].mean(0)
    verts = verts - centroid
    tri = triangulate_frontal(verts[:, :2])
    lo, hi = verts[:, :2].min(0) - 8, verts[:, :2].max(0) + 8
    tc = (verts[:, :2] - lo) / (hi - lo).max() * (TEXTURE_PX - 1)
    skin = np.array([rng.uniform(90, 150), rng.uniform(120, 170), rng.uniform(170, 225)])
    hair = tuple(int(v) for v in rng.uniform(20, 70, 3))
    texture = _paint_texture(tc, skin, hair, rng)
    dot = (235, 60, 30) if subject.endswith("A") else (235, 40, 120)
    return Face(subject, verts, tri, tc, texture, deformation_basis(verts), dot, hair, tuple(int(v) for v in skin))


def triangulate_frontal(xy: np.ndarray) -> np.ndarray:
    """Delaunay triangles of the frontal projection, dropping slivers along the hull."""
    tri = Delaunay(xy).simplices
    p = xy[tri]
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    edges = np.stack([np.linalg.norm(p[:, i] - p[:, (i + 1) % 3], axis=1) for i in range(3)], 1)
    quality = area / (edges.max(1) ** 2 + 1e-9)
    return tri[quality > 0.02].astype(np.int32)


def skin_texture(skin: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Plain skin with blotchy variation (BGR), TEXTURE_PX square."""
    n = TEXTURE_PX
    low = cv2.resize(rng.normal(0, 1, (16, 16)).astype(np.float32), (n, n), interpolation=cv2.INTER_CUBIC)
    fine = cv2.GaussianBlur(rng.normal(0, 1, (n, n)).astype(np.float32), (0, 0), 1.5)
    tex = skin[None, None, :] * (1 + 0.06 * low[..., None] + 0.04 * fine[..., None])
    return np.clip(tex, 0, 255).astype(np.uint8)


def _paint_texture(tc: np.ndarray, skin: np.ndarray, hair: tuple, rng: np.random.Generator) -> np.ndarray:
    """Skin with blotchy variation, darker brows, reddish lips, dark eyes and mouth interior (BGR)."""
    img = skin_texture(skin, rng)
    pts = (tc * 16).round().astype(np.int32)  # 4 fractional bits for cv2's shift argument

    def poly(idx: list[int], colour: tuple, closed: bool = True, thick: int = 0) -> None:
        p = pts[idx].reshape(-1, 1, 2)
        if thick:
            cv2.polylines(img, [p], closed, colour, thick, cv2.LINE_AA, shift=4)
        else:
            cv2.fillPoly(img, [p], colour, cv2.LINE_AA, shift=4)

    brow = tuple(int(0.8 * c) for c in hair)
    poly(list(range(17, 22)), brow, closed=False, thick=7)
    poly(list(range(22, 27)), brow, closed=False, thick=7)
    lip = (int(skin[0] * 0.6), int(skin[1] * 0.55), int(min(255, skin[2] * 0.85)))
    poly(list(range(48, 60)), lip)
    poly(list(range(60, 68)), (40, 30, 60))
    for eye in (range(36, 42), range(42, 48)):
        poly(list(eye), (225, 230, 235))
        c = tc[list(eye)].mean(0)
        cv2.circle(img, tuple(int(v) for v in (c * 16).round()), 5 * 16, (60, 45, 35), -1, cv2.LINE_AA, shift=4)
        cv2.circle(img, tuple(int(v) for v in (c * 16).round()), 2 * 16, (10, 10, 10), -1, cv2.LINE_AA, shift=4)
        poly(list(eye), (50, 40, 40), thick=3)
    nost = tuple(int(0.55 * c) for c in skin)
    for i in (32, 34):
        cv2.circle(img, tuple(int(v) for v in pts[i]), 3 * 16, nost, -1, cv2.LINE_AA, shift=4)
    return img


def deformation_basis(verts: np.ndarray) -> np.ndarray:
    """Displacement (mm per unit parameter) of every vertex for each named deformation."""
    V = len(verts)
    b = np.zeros((len(DEFORM_NAMES), V, 3))
    # jaw_open: the chin, lower lips and lower jaw swing down about a hinge near the ears.
    hinge = np.array([0.0, verts[0, 1], verts[0, 2]])
    w = np.zeros(V)
    w[3:14] = np.sin(np.pi * (np.arange(3, 14) - 2) / 12)
    w[[55, 56, 57, 58, 59, 65, 66, 67]] = 1.0
    w[[48, 54, 60, 64]] = 0.5
    rel = verts - hinge
    ang = np.deg2rad(14.0)  # a full opening
    b[0, :, 1] = w * (rel[:, 1] * (np.cos(ang) - 1) + rel[:, 2] * np.sin(ang))
    b[0, :, 2] = w * (-rel[:, 1] * np.sin(ang) + rel[:, 2] * (np.cos(ang) - 1))
    mouth = np.arange(48, 68)
    mc = verts[mouth].mean(0)
    b[1, mouth, 0] = -0.3 * (verts[mouth, 0] - mc[0])  # rounding: narrower and forward
    b[1, mouth, 2] = -5.0
    b[2, mouth, 0] = 0.18 * (verts[mouth, 0] - mc[0])  # spreading: wider, corners up a little
    b[2, [48, 54, 60, 64], 1] = -1.5
    b[3, 17:27, 1] = -5.0  # brows up
    b[3, 68:, 1] = -1.5
    for up, low in ((37, 41), (38, 40), (43, 47), (44, 46)):  # upper lids meet the lower lids
        b[4, up] = verts[low] - verts[up]
    return b
