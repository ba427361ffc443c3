"""2D animation of the sparse point model: 3D points posed, projected by a virtual camera, drawn as a mesh.

Each panel is one motion (e.g. ground truth | prediction) of the same head-frame shape: world points =
R(nod, yaw, roll)·s + t (R = Z·Y·X as geometry.rotations), projected by a pinhole camera placed in front of
the face (its normal found from the reference shape, the nose tip towards the camera, chin down). The mesh
is the triangles given (a markup's own), else the Delaunay triangulation of the reference as the camera sees
it without the long triangles bridging gaps of the face (triangulation). A panel's shapes move the face when
they are per frame: face_shapes builds them from face PCA coefficients and the subject's shape model.
Video is H.264 in .mp4 with the audio as AAC, so it plays in a standard player.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from capture.rates import THESIS_FPS, as_fraction, parse_rate
from geometry.camera import Camera, look_at
from geometry.errors import InputError
from geometry.rotations import euler_to_matrix

NOSE_TIP_68, CHIN_68, NOSE_BRIDGE_68 = 30, 8, 27


@dataclass
class Panel:
    """One motion to draw: head-frame shapes (frames × M × 3, or M × 3 held still) and pose (frames × 6)."""

    title: str
    pose: np.ndarray
    shapes: np.ndarray
    colour: tuple[int, int, int] = (60, 60, 60)


def posed_points(shapes: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World points (frames × M × 3, mm): R(pose angles)·s + t (translation zero when pose has 3 columns)."""
    pose = np.asarray(pose, float)
    s = np.asarray(shapes, float)
    if s.ndim == 2:
        s = np.broadcast_to(s, (len(pose),) + s.shape)
    R = euler_to_matrix(pose[:, :3])
    t = pose[:, 3:6] if pose.shape[1] >= 6 else np.zeros((len(pose), 3))
    return np.einsum("fij,fmj->fmi", R, s[: len(pose)]) + t[:, None, :]


def _facing(reference: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centroid, unit normal towards the face's front, unit image-down vector) of a shape (M x 3 mm)."""
    ref = np.asarray(reference, float)
    c = ref.mean(axis=0)
    _, _, Vt = np.linalg.svd(ref - c)
    normal = Vt[2]
    if len(ref) == 68:
        if (ref[NOSE_TIP_68] - c) @ normal < 0:
            normal = -normal
        down = ref[CHIN_68] - ref[NOSE_BRIDGE_68]
    else:  # another markup names no nose or chin: in the head frame z runs into the head and y down
        # (capture/synthetic/external.py), so the front is the normal's -z side and image-down the in-plane axis
        # nearer +y; a shape turned away from that frame falls back to the point furthest out of the plane (nose)
        out = (ref - c) @ normal
        front = -normal[2] if abs(normal[2]) > 0.5 else out[np.argmax(np.abs(out))]
        if front < 0:
            normal = -normal
        down = Vt[0] if abs(Vt[0][1]) > abs(Vt[1][1]) else Vt[1]
        if down[1] < 0:
            down = -down
    down = down - (down @ normal) * normal
    return c, normal, down / np.linalg.norm(down)


def front_camera(reference: np.ndarray, width: int, height: int, distance_mm: float = 700.0,
                 fill: float = 0.75, extent_points: np.ndarray | None = None) -> Camera:
    """A pinhole camera facing the reference shape (M x 3 mm), framed so the points fill `fill` of the image.

    The framing is measured on `extent_points` (any N x 3 mm, e.g. every posed frame of a sequence) when
    given, else on the reference: their projected box is centred and scaled to `fill` of the image.
    """
    c, normal, down = _facing(reference)
    R, t = look_at(c + distance_mm * normal, c, down=down)
    pts = np.asarray(reference if extent_points is None else extent_points, float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    cam_pts = pts @ R.T + t
    cam_pts = cam_pts[cam_pts[:, 2] > 1e-6]
    xy = cam_pts[:, :2] / cam_pts[:, 2:3]           # normalised image coordinates
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    span = np.maximum(hi - lo, 1e-9)
    f = fill * min(width / span[0], height / span[1])
    centre = (lo + hi) / 2
    K = np.array([[f, 0, width / 2 - f * centre[0]], [0, f, height / 2 - f * centre[1]], [0, 0, 1.0]])
    return Camera("animation", K, np.zeros(5), R, t, width, height)


LONG_EDGE_FACTOR = 3.5   # an edge this many times the median edge bridges a gap of the face (mean face: 7 of 111)


def triangulation(points2d: np.ndarray, long_edge_factor: float = LONG_EDGE_FACTOR) -> np.ndarray:
    """Delaunay triangles (K × 3) of 2D points, without those bridging a gap of the face: triangles with an
    edge longer than `long_edge_factor` times the median edge (the long thin ones the convex hull adds across
    the forehead, between brows and jaw) are dropped, longest first, as long as every point keeps a triangle."""
    from scipy.spatial import Delaunay

    pts = np.asarray(points2d, float)
    tris = Delaunay(pts).simplices
    longest = np.stack([np.linalg.norm(pts[tris[:, a]] - pts[tris[:, b]], axis=1)
                        for a, b in ((0, 1), (1, 2), (2, 0))], axis=1)
    limit = long_edge_factor * np.median(longest)
    longest = longest.max(axis=1)
    uses = np.bincount(tris.ravel(), minlength=len(pts))
    keep = np.ones(len(tris), bool)
    for k in np.argsort(-longest):
        if longest[k] <= limit:
            break
        if (uses[tris[k]] > 1).all():      # each corner is still drawn by another triangle
            keep[k] = False
            uses[tris[k]] -= 1
    return tris[keep]


def mesh_edges(tris: np.ndarray) -> np.ndarray:
    """Unique undirected edges (E, 2) of triangles (K, 3): the one copy (animation, tracking and
    reconstruction views draw their meshes with it)."""
    e = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def draw_frame(panels_uv: list[np.ndarray], titles: list[str], colours: list[tuple[int, int, int]],
               edges: np.ndarray, size: tuple[int, int], caption: str = "") -> np.ndarray:
    """One video frame (BGR): the panels side by side, each a wire mesh with its points and title."""
    w, h = size
    img = np.full((h, w * len(panels_uv), 3), 250, np.uint8)
    for k, (uv, title, col) in enumerate(zip(panels_uv, titles, colours, strict=True)):
        off = np.array([k * w, 0.0])
        p = np.round((uv + off) * 4).astype(np.int32)   # 2 fractional bits for smooth lines
        ok = np.all(np.isfinite(uv), axis=1)
        lines = [p[[a, b]] for a, b in edges if ok[a] and ok[b]]
        cv2.polylines(img, lines, False, (170, 170, 170), 1, cv2.LINE_AA, shift=2)
        for q in p[ok]:
            cv2.circle(img, (int(q[0]), int(q[1])), 8, col, -1, cv2.LINE_AA, shift=2)
        cv2.putText(img, title, (k * w + 8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (20, 20, 20), 1, cv2.LINE_AA)
        if k:
            cv2.line(img, (k * w, 0), (k * w, h), (200, 200, 200), 1)
    if caption:
        cv2.putText(img, caption, (8, h - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (90, 90, 90), 1, cv2.LINE_AA)
    return img


def face_shapes(coefficients: np.ndarray, mean_mm: np.ndarray, components: np.ndarray, std_mm: np.ndarray,
                frames: int | None = None) -> np.ndarray:
    """Per-frame head-frame shapes (T × M × 3 mm) from face PCA coefficients (T × K, whitened: the units of
    reconstruction's shape model, geometry.shape_pca): shape = mean + (coefficients · std) @ components, with
    the model's mean (M × 3 mm), components (K × 3M unit rows) and std (K, mm). Frames with a missing
    coefficient stay NaN (not drawn); `frames` pads with the last frame or cuts to that many."""
    c = np.asarray(coefficients, float).reshape(len(coefficients), -1)
    mean = np.asarray(mean_mm, float).reshape(-1)
    comp = np.asarray(components, float)
    std = np.asarray(std_mm, float).reshape(-1)
    if comp.shape != (len(std), len(mean)) or c.shape[1] != len(std):
        raise InputError(f"face coefficients ({c.shape[1]} per frame) do not fit the shape model "
                         f"({comp.shape[0]} components of {len(mean) // 3} points)",
                         hint="use the coefficients of the subject's own shape model")
    if frames is not None and len(c):
        c = c[:frames] if len(c) >= frames else np.concatenate([c, np.repeat(c[-1:], frames - len(c), 0)])
    return ((c * std) @ comp + mean).reshape(len(c), -1, 3)


@dataclass
class Scene:
    """What an animation draws: per panel the projected points (frames × M × 2 px), the mesh edges (E × 2)
    and the frame count."""

    uv: list[np.ndarray]
    edges: np.ndarray
    frames: int


def animation_scene(panels: list[Panel], reference: np.ndarray, size: tuple[int, int] = (320, 360),
                    triangles: np.ndarray | None = None) -> Scene:
    """Pose every panel's shapes, frame them with one front camera and pick the mesh: the given triangles
    (a markup's own), else the reference's camera-view Delaunay without the gap-bridging ones (triangulation)."""
    if not panels:
        raise InputError("nothing to animate", hint="give at least one pose sequence")
    n = min(len(p.pose) for p in panels)
    if n == 0:
        raise InputError("pose sequences are empty", hint="give at least one frame")
    w, h = size
    ref = np.asarray(reference, float)
    first = panels[0]
    cam_ref = posed_points(ref, np.mean(np.asarray(first.pose, float)[:n], axis=0, keepdims=True))[0]
    world = [posed_points(p.shapes, np.asarray(p.pose, float)[:n]) for p in panels]
    cam = front_camera(cam_ref, w, h, extent_points=np.concatenate([x.reshape(-1, 3) for x in world]))
    if triangles is None:
        triangles = triangulation(cam.project(cam_ref))
    return Scene([cam.project(x) for x in world], mesh_edges(np.asarray(triangles, int)), n)


def animation_frames(panels: list[Panel], reference: np.ndarray, size: tuple[int, int] = (320, 360),
                     fps: float | Fraction = THESIS_FPS, triangles: np.ndarray | None = None,
                     scene: Scene | None = None) -> Iterator[np.ndarray]:
    """Frames of the side-by-side animation (as many as the shortest panel); `scene` when already made."""
    sc = scene if scene is not None else animation_scene(panels, reference, size, triangles)
    titles = [p.title for p in panels]
    cols = [p.colour for p in panels]
    for i in range(sc.frames):
        yield draw_frame([u[i] for u in sc.uv], titles, cols, sc.edges, size, f"{i / float(fps):5.2f} s")


def write_animation(path: str | Path, panels: list[Panel], reference: np.ndarray,
                    audio: np.ndarray | None = None, audio_rate_hz: int = 16000, fps: float | Fraction = THESIS_FPS,
                    size: tuple[int, int] = (320, 360), triangles: np.ndarray | None = None) -> dict:
    """Render the panels to an .mp4 (H.264, AAC audio when given); returns {path, frames, duration_s}."""
    from capture.media import write_video

    path = Path(path)
    if path.suffix.lower() != ".mp4":
        raise InputError("animations are written as .mp4", path=str(path), hint="name the file *.mp4")
    w, h = size
    size = (w + w % 2, h + h % 2)       # H.264 4:2:0 needs even sizes (panels side by side stay even)
    try:
        rate = parse_rate(fps)                  # a table rate, exact (NTSC n·1000/1001)
    except InputError:
        rate = as_fraction(fps)
    n = min(len(p.pose) for p in panels)
    aud = None
    if audio is not None:
        a = np.asarray(audio, float).reshape(-1)[: int(round(n / float(rate) * audio_rate_hz))]
        aud = (a, int(audio_rate_hz))
    frames = write_video(path, animation_frames(panels, reference, size, float(rate), triangles), rate,
                         codec="h264", audio=aud)
    return {"path": str(path), "frames": frames, "duration_s": frames / float(rate)}
