"""Software renderer for the synthetic rig: curtain, torso, head, textured face, marker dots, hand.

The face is drawn by piecewise-affine texture mapping: triangle ids are rasterised (painter's order,
back faces culled) into an id buffer, then every covered pixel gets barycentric coordinates from its
triangle's inverse vertex matrix, which interpolate texture coordinates and Gouraud shading; one
cv2.remap samples the texture. Projected vertices come from geometry.camera (lens distortion included),
so marker dots and landmarks land exactly where the ground truth says.
"""

from __future__ import annotations

import cv2
import numpy as np

from capture.synthetic.face import Face
from geometry.camera import Camera

SHIFT = 4  # fractional bits for cv2 drawing
ONE = 1 << SHIFT
DOT_MM = 3.0


def curtain(width: int, height: int, rng: np.random.Generator) -> np.ndarray:
    """A background curtain: vertical folds with soft lighting falloff (BGR uint8)."""
    x = np.arange(width)[None, :] / width
    y = np.arange(height)[:, None] / height
    period = rng.uniform(0.07, 0.12)
    folds = (0.5 + 0.35 * np.sin(2 * np.pi * x / period + rng.uniform(0, 6))
             + 0.15 * np.sin(2 * np.pi * x / (period * 0.37) + rng.uniform(0, 6)))
    light = 1.0 - 0.35 * ((x - 0.5) ** 2 + (y - 0.4) ** 2)
    base = np.array([rng.uniform(60, 90), rng.uniform(40, 60), rng.uniform(90, 130)])
    img = base[None, None, :] * (0.55 + 0.45 * folds[..., None]) * light[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def noise_bank(width: int, height: int, rng: np.random.Generator, n: int = 3, sigma: float = 2.5) -> list:
    """A few (positive, negative) uint8 sensor-noise frames to cycle through cheaply."""
    out = []
    for _ in range(n):
        z = rng.standard_normal((height, width, 3), dtype=np.float32) * sigma
        out.append((np.clip(z, 0, 255).astype(np.uint8), np.clip(-z, 0, 255).astype(np.uint8)))
    return out


def add_noise(img: np.ndarray, bank: list, i: int) -> np.ndarray:
    """Sensor noise from the bank (saturating add/subtract)."""
    pos, neg = bank[i % len(bank)]
    return cv2.subtract(cv2.add(img, pos), neg)


def oriented_triangles(face: Face) -> np.ndarray:
    """The face's triangles ordered so their normals point out of the face (towards -z, head frame)."""
    tri = face.triangles.copy()
    v = face.vertices
    n = np.cross(v[tri[:, 1]] - v[tri[:, 0]], v[tri[:, 2]] - v[tri[:, 0]])
    flip = n[:, 2] > 0
    tri[flip] = tri[flip][:, [0, 2, 1]]
    return tri


def vertex_normals(verts: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (..., V, 3) for vertices (..., V, 3)."""
    a, b, c = verts[..., tri[:, 0], :], verts[..., tri[:, 1], :], verts[..., tri[:, 2], :]
    fn = np.cross(b - a, c - a)
    inc = np.zeros((verts.shape[-2], len(tri)))
    for j in range(3):
        inc[tri[:, j], np.arange(len(tri))] = 1.0
    vn = np.einsum("vk,...kc->...vc", inc, fn)
    return vn / (np.linalg.norm(vn, axis=-1, keepdims=True) + 1e-12)


def ellipse_points(centre: np.ndarray, axis_u: np.ndarray, axis_v: np.ndarray, n: int = 24) -> np.ndarray:
    """Points (..., n, 3) on a 3D ellipse centre + cos*axis_u + sin*axis_v."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return (centre[..., None, :] + np.cos(a)[:, None] * axis_u[..., None, :]
            + np.sin(a)[:, None] * axis_v[..., None, :])


def hand_outline(head_R: np.ndarray, head_t: np.ndarray, seat_R: np.ndarray, raise_: np.ndarray) -> np.ndarray:
    """World points (T x P x 3) of a hand (palm and fingers) raised over the mouth by `raise_` in 0..1."""
    T = len(raise_)
    centre_head = np.stack([np.full(T, 12.0), 35 + 170 * (1 - raise_), np.full(T, -85.0)], 1)
    centre = np.einsum("tij,tj->ti", head_R, centre_head) + head_t
    u = np.broadcast_to(seat_R @ np.array([48.0, 0, 0]), (T, 3))
    v = np.broadcast_to(seat_R @ np.array([0, 55.0, 0]), (T, 3))
    palm = ellipse_points(centre, u, v, 20)
    tips = centre[:, None, :] + np.stack([seat_R @ np.array([x, -95.0 + abs(x) * 0.4, 0])
                                          for x in (-36, -12, 12, 36)])[None]
    return np.concatenate([palm, tips], 1)


def convex_hulls(pts_px: np.ndarray) -> list[np.ndarray]:
    """Convex hull polygon (P x 2) of each frame's projected points (T x N x 2)."""
    return [cv2.convexHull(p.astype(np.float32))[:, 0, :] for p in pts_px]


def inside_convex(poly: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Whether each point (N x 2) is inside the convex polygon (P x 2, any orientation)."""
    e = np.roll(poly, -1, 0) - poly
    rel = pts[:, None, :] - poly[None]
    cross = e[None, :, 0] * rel[..., 1] - e[None, :, 1] * rel[..., 0]
    return np.all(cross >= 0, 1) | np.all(cross <= 0, 1)


class FaceRenderer:
    """Draws one subject as seen by one camera, frame by frame."""

    def __init__(self, face: Face, camera: Camera, seat_R: np.ndarray, seat_t: np.ndarray) -> None:
        self.face, self.cam = face, camera
        self.seat_R, self.seat_t = seat_R, seat_t
        self.tri = oriented_triangles(face)
        self.tex = face.texture
        self.light = seat_R @ (np.array([-0.3, -0.55, -0.78]) / np.linalg.norm([-0.3, -0.55, -0.78]))
        self.centre = camera.centre_mm
        g = np.random.default_rng(7)
        self.head_pts = (g.normal(0, 1, (160, 3)))
        self.head_pts /= np.linalg.norm(self.head_pts, axis=1, keepdims=True)
        self.head_pts = self.head_pts * [84, 104, 100] + [0, -38, 48]
        self.neck = np.array([[-42, 40, 55], [42, 40, 55], [50, 185, 65], [-50, 185, 65]], float)
        self.torso = np.array([[-70, 165, 70], [70, 165, 70], [220, 230, 90], [250, 700, 90],
                               [-250, 700, 90], [-220, 230, 90]], float)

    def _poly(self, img: np.ndarray, world: np.ndarray, colour: tuple, hull: bool = False) -> None:
        """Fill the projection of world points (convex polygon, or their hull)."""
        if np.any(self.cam.depth(world) < 100):
            return
        px = self.cam.project(world).astype(np.float32)
        if hull:
            px = cv2.convexHull(px)[:, 0, :]
        cv2.fillConvexPoly(img, np.round(px * ONE).astype(np.int32), colour, cv2.LINE_AA, SHIFT)

    def draw(self, img: np.ndarray, verts: np.ndarray, normals: np.ndarray, head_R: np.ndarray,
             head_t: np.ndarray, visible: np.ndarray, hand: np.ndarray | None) -> None:
        """Draw torso, neck, hair, face, dots and (optionally) the hand into `img` (in place)."""
        f = self.face
        shirt = (90, 70, 50) if f.subject.endswith("A") else (60, 90, 60)
        self._poly(img, self.torso @ self.seat_R.T + self.seat_t, shirt)
        neck = tuple(int(0.8 * c) for c in f.skin_bgr)
        self._poly(img, self.neck @ head_R.T + head_t, neck)
        self._poly(img, self.head_pts @ head_R.T + head_t, f.hair_bgr, hull=True)
        self._face(img, verts, normals)
        self._dots(img, verts[: f.n_landmarks], visible)
        if hand is not None:
            hand_col = tuple(int(0.9 * c) for c in f.skin_bgr)
            self._poly(img, hand, hand_col, hull=True)

    def _face(self, img: np.ndarray, verts: np.ndarray, normals: np.ndarray) -> None:
        """Textured, shaded face mesh by barycentric sampling of the texture."""
        cam, tri = self.cam, self.tri
        h, w = img.shape[:2]
        uv = cam.project(verts)
        depth = cam.depth(verts)
        a, b, c = verts[tri[:, 0]], verts[tri[:, 1]], verts[tri[:, 2]]
        fn = np.cross(b - a, c - a)
        front = np.einsum("kc,kc->k", fn, self.centre - (a + b + c) / 3) > 0
        if not front.any():
            return
        lo = np.floor(uv[tri[front]].reshape(-1, 2).min(0)).astype(int) - 1
        hi = np.ceil(uv[tri[front]].reshape(-1, 2).max(0)).astype(int) + 2
        x0, y0 = max(lo[0], 0), max(lo[1], 0)
        x1, y1 = min(hi[0], w), min(hi[1], h)
        if x1 <= x0 or y1 <= y0:
            return
        ids = np.zeros((y1 - y0, x1 - x0), np.uint16)
        order = np.nonzero(front)[0]
        order = order[np.argsort(-depth[tri[order]].mean(1), kind="stable")]
        pix = np.round((uv - [x0, y0]) * ONE).astype(np.int32)
        for k in order:
            cv2.fillConvexPoly(ids, pix[tri[k]], int(k) + 1, cv2.LINE_8, SHIFT)
        ys, xs = np.nonzero(ids)
        if xs.size == 0:
            return
        k = ids[ys, xs].astype(np.intp) - 1
        # Per triangle, (u, v, shade) are affine in the pixel (x, y): C = [TC; S] @ inv(vertex matrix).
        P = np.stack([uv[tri][..., 0], uv[tri][..., 1], np.ones((len(tri), 3))], 1)  # K x 3 x 3
        shade_v = 0.55 + 0.6 * np.clip(normals @ self.light, 0, 1)
        attrs = np.concatenate([np.swapaxes(self.face.texcoords[tri], 1, 2), shade_v[tri][:, None, :]], 1)
        C = (attrs @ np.linalg.inv(P + np.eye(3) * 1e-9)).reshape(len(tri), 9)[k]  # N x 9
        x = (xs + x0).astype(np.float32)
        y = (ys + y0).astype(np.float32)
        u = C[:, 0] * x + C[:, 1] * y + C[:, 2]
        v = C[:, 3] * x + C[:, 4] * y + C[:, 5]
        shade = C[:, 6] * x + C[:, 7] * y + C[:, 8]
        col = cv2.remap(self.tex, u.astype(np.float32)[:, None], v.astype(np.float32)[:, None],
                        cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)[:, 0, :]
        img[ys + y0, xs + x0] = np.clip(col * shade[:, None], 0, 255).astype(np.uint8)

    def _dots(self, img: np.ndarray, lm: np.ndarray, visible: np.ndarray) -> None:
        """Painted marker dots at the visible landmarks' projections."""
        uv = self.cam.project(lm)
        r = np.round(np.maximum(1.5, DOT_MM * self.cam.K[0, 0] / self.cam.depth(lm)) * ONE).astype(int).tolist()
        c = np.round(uv * ONE).astype(int).tolist()
        for i in np.nonzero(visible)[0].tolist():
            cv2.circle(img, tuple(c[i]), r[i], self.face.dot_bgr, -1, cv2.LINE_8, SHIFT)
