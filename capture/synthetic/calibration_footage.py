"""Calibration footage: a chequerboard moved through each subject's three views, with realistic faults.

Board frame (mm): origin at the first inner corner, x along the 9 inner columns, y along the 5 rows,
z = 0 on the printed face. Inner corner (i, j) sits at (i*s, j*s, 0) and is listed at index j*cols + i.
The board is ray-cast per pixel (through the distorted camera model) with analytic anti-aliasing.
Faults per frame and camera are bit flags (FAULTS): motion blur, defocus, noise, specular glare, and the
board partly out of view.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.interpolate import CubicSpline

from capture.rig import Board
from geometry.board import Charuco, charuco_texture, detect, detect_charuco, pixel_rays, render_board
from geometry.calibrate import CalibOptions, RigSolution, solve_rig
from geometry.camera import Camera
from geometry.rotations import euler_to_matrix, matrix_to_euler

FAULTS = {"blur": 1, "defocus": 2, "noise": 4, "glare": 8, "out_of_view": 16}


@dataclass
class BoardClip:
    """One subject's board trajectory and the per-camera truth of each frame."""

    R: np.ndarray  # F x 3 x 3 board -> world
    t: np.ndarray  # F x 3 mm
    corners: dict[str, np.ndarray]  # camera -> F x N x 2 px (all corners, even outside the image)
    in_view: dict[str, np.ndarray]  # camera -> F bool (every corner inside and the face turned to it)
    faults: dict[str, np.ndarray]  # camera -> F uint8 bit flags
    glare: dict[str, np.ndarray]  # camera -> F x 3 (x px, y px, radius px); radius 0 when none


def board_points(board: Board) -> np.ndarray:
    """Inner corners (N x 3 mm) in the board frame."""
    j, i = np.mgrid[0:board.inner_rows, 0:board.inner_cols]
    return np.stack([i.ravel() * board.square_mm, j.ravel() * board.square_mm, np.zeros(i.size)], 1)


def trajectory(rng: np.random.Generator, n_frames: int, n_keys: int, seat_R: np.ndarray, seat_t: np.ndarray,
               board: Board) -> tuple[np.ndarray, np.ndarray]:
    """A smooth board path (R F x 3 x 3, t F x 3) through keyed poses in front of the subject's seat."""
    s = board.square_mm
    centre_off = np.array([(board.inner_cols - 1) * s / 2, (board.inner_rows - 1) * s / 2, 0])
    # Near the head, where the three cameras' narrow views overlap.
    keys_pos = np.stack([rng.uniform(-50, 50, n_keys), rng.uniform(-110, 110, n_keys),
                         rng.uniform(-250, 60, n_keys)], 1)
    keys_ang = np.stack([rng.uniform(-35, 35, n_keys), rng.uniform(-22, 22, n_keys),
                         rng.uniform(-40, 40, n_keys)], 1)
    k_out = int(rng.integers(1, n_keys - 1))  # one key pushes the board partly out of view
    keys_pos[k_out, 0] = rng.choice([-1, 1]) * 200
    u = np.linspace(0, 1, n_keys)
    f = np.linspace(0, 1, n_frames)
    pos = CubicSpline(u, keys_pos, bc_type="natural")(f)
    ang = CubicSpline(u, keys_ang, bc_type="natural")(f)
    R_seat_board = euler_to_matrix(ang)  # board axes start aligned with the seat (face to the cameras)
    R = seat_R @ R_seat_board
    t = (pos - np.einsum("fij,j->fi", R_seat_board, centre_off)) @ seat_R.T + seat_t
    return R, t


def sweep_keys(rng: np.random.Generator, camera: Camera, board: Board, n_keys: int,
               fill: float = 0.45, max_tilt_deg: float = 45.0) -> tuple[np.ndarray, np.ndarray]:
    """Key poses (R k x 3 x 3 board -> world, centre k x 3 mm) sweeping one camera's whole frame.

    The board faces the camera at a distance where it spans about `fill` of the image width, tilted by up
    to `max_tilt_deg` about its own axes, its centre on a jittered grid over the frame whose outer cells sit
    on the frame's edges and corners, pulled towards the middle only as far as needed to keep every inner
    corner in view.
    """
    s = board.square_mm
    width_mm = (board.inner_cols + 1) * s
    d = camera.K[0, 0] * width_mm / (fill * camera.width)
    g = int(np.ceil(np.sqrt(n_keys)))
    cells = [(i, j) for i in range(g) for j in range(g)]
    order = rng.permutation(len(cells))[:n_keys]
    centre_off = np.array([(board.inner_cols - 1) * s / 2, (board.inner_rows - 1) * s / 2, 0])
    Rs, Cs = [], []
    axes = camera.R.T  # columns: the camera's x, y, z in world; the board's +z points away from the camera
    for k in order:
        i, j = cells[k]
        # edge cells push the board against the frame's edge (then pulled in just enough below): corners
        # along every border are what pins the principal point of a long lens
        u = 0.0 if i == 0 else 1.0 if i == g - 1 else (i + rng.uniform(0.2, 0.8)) / g
        v = 0.0 if j == 0 else 1.0 if j == g - 1 else (j + rng.uniform(0.2, 0.8)) / g
        tilt = np.array([rng.uniform(-1, 1) * max_tilt_deg, rng.uniform(-1, 1) * max_tilt_deg,
                         rng.uniform(-30, 30)])
        if abs(tilt[0]) < 0.5 * max_tilt_deg and abs(tilt[1]) < 0.5 * max_tilt_deg:  # most views well tilted
            tilt[int(rng.integers(2))] = rng.choice([-1, 1]) * rng.uniform(0.6, 1.0) * max_tilt_deg
        R = axes @ euler_to_matrix(tilt)
        for shrink in np.linspace(1.0, 0.0, 41):
            px = np.array([camera.width * (0.5 + (u - 0.5) * shrink), camera.height * (0.5 + (v - 0.5) * shrink)])
            ray = camera.rays(px[None])[0]
            C = camera.centre_mm + ray * d / float(ray @ axes[:, 2])
            t = C - R @ centre_off
            uv, ok = corners_px(camera, board, R[None], t[None])
            if ok[0] and (uv[0] > 6).all() and (uv[0, :, 0] < camera.width - 7).all() \
                    and (uv[0, :, 1] < camera.height - 7).all():
                break
        Rs.append(R)
        Cs.append(C)
    return np.asarray(Rs), np.asarray(Cs)


def rig_trajectory(rng: np.random.Generator, n_frames: int, n_keys: int, seat_R: np.ndarray, seat_t: np.ndarray,
                   board: Board, cameras: list[Camera]) -> tuple[np.ndarray, np.ndarray]:
    """The board path: near the head where all views overlap (stereo), then across each camera's whole frame
    in turn (intrinsics coverage), back through the shared view between sweeps. Keys are splined in the seat
    frame (position and Euler angles)."""
    s = board.square_mm
    centre_off = np.array([(board.inner_cols - 1) * s / 2, (board.inner_rows - 1) * s / 2, 0])
    shared_R, shared_t = trajectory(rng, max(n_keys, 4), max(n_keys, 4), seat_R, seat_t, board)
    shared = [(r, r @ centre_off + t) for r, t in zip(shared_R, shared_t)]
    per_cam = max(4, (n_keys * 9) // 16)
    seq: list[tuple[np.ndarray, np.ndarray]] = shared[:2]
    for i, cam in enumerate(cameras):
        Rk, Ck = sweep_keys(rng, cam, board, per_cam)
        seq += list(zip(Rk, Ck))
        seq.append(shared[(2 + i) % len(shared)])
    seq += shared[2 + len(cameras):]
    R_seat = np.stack([seat_R.T @ r for r, _ in seq])
    pos = np.stack([seat_R.T @ (c - seat_t) for _, c in seq])
    ang = matrix_to_euler(R_seat)
    u = np.linspace(0, 1, len(seq))
    f = np.linspace(0, 1, n_frames)
    pos_f = CubicSpline(u, pos, bc_type="natural")(f)
    ang_f = CubicSpline(u, np.unwrap(np.deg2rad(ang), axis=0), bc_type="natural")(f)
    R_f = seat_R @ euler_to_matrix(np.rad2deg(ang_f))
    C_f = pos_f @ seat_R.T + seat_t
    return R_f, C_f - np.einsum("fij,j->fi", R_f, centre_off)


class BoardRenderer:
    """Per-camera ray caster for the chequerboard over a static background."""

    def __init__(self, camera: Camera, board: Board, background: np.ndarray) -> None:
        self.cam, self.board, self.bg = camera, board, background
        h, w = background.shape[:2]
        ys, xs = np.mgrid[0:h, 0:w]
        xy = camera.undistort_points(np.stack([xs, ys], -1).astype(float))
        self.rays = np.concatenate([xy, np.ones((h, w, 1))], -1).astype(np.float32)  # camera frame, z = 1

    def render(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        """The frame with the board at pose (R, t) board -> world (BGR uint8)."""
        cam, b = self.cam, self.board
        img = self.bg.copy()
        Rc = cam.R @ R
        tc = cam.R @ t + cam.t
        s = b.square_mm
        margin = 0.6 * s
        outline = np.array([[-s - margin, -s - margin, 0], [b.inner_cols * s + margin, -s - margin, 0],
                            [b.inner_cols * s + margin, b.inner_rows * s + margin, 0],
                            [-s - margin, b.inner_rows * s + margin, 0]])
        world = outline @ R.T + t
        if np.any(cam.depth(world) < 50):
            return img
        px = cam.project(world)
        h, w = img.shape[:2]
        x0, y0 = np.clip(np.floor(px.min(0)).astype(int) - 2, 0, [w, h])
        x1, y1 = np.clip(np.ceil(px.max(0)).astype(int) + 3, 0, [w, h])
        if x1 - x0 < 3 or y1 - y0 < 3:
            return img
        rays = self.rays[y0:y1, x0:x1]
        n = Rc[:, 2].astype(np.float32)
        denom = rays @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            depth = np.float32(n @ tc) / denom
        # board (u, v) = Rc[:, :2]^T (depth * ray - tc)
        uv = depth[..., None] * (rays @ Rc[:, :2].astype(np.float32)) - (tc @ Rc[:, :2]).astype(np.float32)
        span_px = max(float(np.linalg.norm(px[1] - px[0])), float(np.linalg.norm(px[2] - px[1])) * 1.67, 1.0)
        fp = (b.inner_cols + 1) * s / span_px + 1e-6  # mm per pixel across the board (foreshortening ignored)
        su = np.clip(np.sin(np.pi * uv[..., 0] / s) * (s / np.pi) / fp, -1, 1)
        sv = np.clip(np.sin(np.pi * uv[..., 1] / s) * (s / np.pi) / fp, -1, 1)
        inside_sq = ((uv[..., 0] > -s) & (uv[..., 0] < (b.inner_cols) * s)
                     & (uv[..., 1] > -s) & (uv[..., 1] < (b.inner_rows) * s))
        value = np.where(inside_sq, 0.5 - 0.5 * su * sv, 1.0)
        on = ((uv[..., 0] > -s - margin) & (uv[..., 0] < b.inner_cols * s + margin)
              & (uv[..., 1] > -s - margin) & (uv[..., 1] < b.inner_rows * s + margin) & (depth > 0))
        shade = 0.55 + 0.4 * abs(float(n[2]))
        grey = (25 + 205 * value) * shade
        roi = img[y0:y1, x0:x1]
        roi[on] = np.clip(grey[on], 0, 255).astype(np.uint8)[:, None]
        return img


def corners_px(camera: Camera, board: Board, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(corners F x N x 2 px, in_view F bool) of the board's inner corners in one camera."""
    X = np.einsum("fij,nj->fni", R, board_points(board)) + t[:, None, :]
    uv = camera.project(X)
    inside = ((uv[..., 0] >= 2) & (uv[..., 0] <= camera.width - 3) & (uv[..., 1] >= 2)
              & (uv[..., 1] <= camera.height - 3)).all(1)
    facing = np.einsum("fi,fi->f", R[:, :, 2], camera.centre_mm - t) < 0  # printed face is -z
    return uv, inside & facing & (camera.depth(X) > 0).all(1)


def choose_faults(rng: np.random.Generator, n: int, speed_px: np.ndarray) -> np.ndarray:
    """Bit flags per frame: blur where the board moves fast, plus random defocus, noise and glare."""
    flags = np.zeros(n, np.uint8)
    fast = speed_px > np.percentile(speed_px, 88)
    flags[fast] |= FAULTS["blur"]
    flags[rng.random(n) < 0.05] |= FAULTS["defocus"]
    flags[rng.random(n) < 0.10] |= FAULTS["noise"]
    flags[rng.random(n) < 0.05] |= FAULTS["glare"]
    return flags


def apply_faults(img: np.ndarray, flags: int, motion_px: np.ndarray, glare: np.ndarray,
                 rng: np.random.Generator) -> np.ndarray:
    """Degrade one frame according to its fault flags (in the order a camera would)."""
    scale = img.shape[0] / 640.0
    if flags & FAULTS["glare"] and glare[2] > 0:
        h, w = img.shape[:2]
        r = int(np.ceil(glare[2] * 1.5))
        x0, y0 = max(int(glare[0]) - r, 0), max(int(glare[1]) - r, 0)
        x1, y1 = min(int(glare[0]) + r + 1, w), min(int(glare[1]) + r + 1, h)
        if x1 > x0 and y1 > y0:
            yy, xx = np.mgrid[y0:y1, x0:x1]
            d2 = ((xx - glare[0]) ** 2 + (yy - glare[1]) ** 2) / glare[2] ** 2
            blob = np.clip(1.6 * np.exp(-d2 ** 2), 0, 1)[..., None]
            img = img.copy()
            img[y0:y1, x0:x1] = np.clip(img[y0:y1, x0:x1] * (1 - blob) + 255 * blob, 0, 255).astype(np.uint8)
    if flags & FAULTS["blur"]:
        length = int(np.clip(np.linalg.norm(motion_px) * 2 + 4 * scale, 3, 18 * scale + 3))
        k = np.zeros((length, length), np.float32)
        ang = np.arctan2(motion_px[1], motion_px[0])
        c = (length - 1) / 2
        p0 = (int(round(c - c * np.cos(ang))), int(round(c - c * np.sin(ang))))
        p1 = (int(round(c + c * np.cos(ang))), int(round(c + c * np.sin(ang))))
        cv2.line(k, p0, p1, 1.0, 1)
        img = cv2.filter2D(img, -1, k / k.sum())
    if flags & FAULTS["defocus"]:
        img = cv2.GaussianBlur(img, (0, 0), 3.0 * scale + 0.8)
    if flags & FAULTS["noise"]:
        img = np.clip(img + rng.normal(0, 14, img.shape), 0, 255).astype(np.uint8)
    return img


def board_frames(camera: Camera, board: Board, R: np.ndarray, t: np.ndarray, rng: np.random.Generator, *,
                 charuco: Charuco | None = None, noise: float = 2.0) -> list[np.ndarray]:
    """Grey frames (uint8) of a board path (R F x 3 x 3, t F x 3 mm, board -> world) through one camera,
    ray-cast exactly through its distortion: the chequerboard, or the ChArUco board `charuco` printed at
    the same squares, with sensor noise; for comparing board types on the same footage."""
    rays = pixel_rays(camera)
    texture = charuco_texture(charuco, 64) if charuco is not None else None
    out = []
    for Rk, tk in zip(R, t):
        img = render_board(camera, Rk, tk, board.inner_cols, board.inner_rows, board.square_mm, rays=rays,
                           texture=texture).astype(np.float32)
        out.append(np.clip(img + rng.normal(0, noise, img.shape), 0, 255).astype(np.uint8))
    return out


def charuco_of(board: Board, marker_share: float = 0.75) -> Charuco:
    """The ChArUco board with the squares of `board` and markers `marker_share` of a square."""
    return Charuco(board.inner_cols, board.inner_rows, board.square_mm,
                   board.marker_mm or marker_share * board.square_mm, board.dictionary)


@dataclass
class BoardTrial:
    """One board type's calibration of synthetic footage: the solution, every used corner's error against
    the truth (px), per camera which frames were usable, and how many used views showed part of the board."""

    solution: RigSolution
    corner_err_px: np.ndarray
    usable: dict[str, np.ndarray]
    partial_views: int


def detect_footage(cams: dict[str, Camera], R: np.ndarray, t: np.ndarray, board: Board, *,
                   charuco: Charuco | None = None, seed: int = 0) -> dict[str, list]:
    """Render a board path through every camera (the chequerboard, or `charuco` on the same squares) and
    detect it: per camera, per frame, (Detection, true corners N x 2 px)."""
    rng = np.random.default_rng(seed)
    out = {}
    for n, cam in cams.items():
        frames = board_frames(cam, board, R, t, rng, charuco=charuco)
        dets = [detect_charuco(im, charuco) if charuco else detect(im, board.inner_cols, board.inner_rows)
                for im in frames]
        out[n] = list(zip(dets, corners_px(cam, board, R, t)[0]))
    return out


def board_trial(cams: dict[str, Camera], found: dict[str, list], board: Board, pairs: list[tuple[str, str]], *,
                only: dict[str, np.ndarray] | None = None, max_views: int = 40) -> BoardTrial:
    """Solve the rig (k1 only) from detect_footage's detections; `only` {camera: F bool} keeps just those
    frames (e.g. the chequerboard's usable ones, for a same-views comparison of board types)."""
    corners, reasons, ids, errs, usable = {}, {}, {}, [], {}
    n_points = board.inner_cols * board.inner_rows
    for n, views in found.items():
        keep = np.ones(len(views), bool) if only is None else np.asarray(only[n], bool)
        corners[n] = [d.corners for d, _ in views]
        reasons[n] = [d.reason if k else "excluded" for (d, _), k in zip(views, keep)]
        ids[n] = [d.ids for d, _ in views]
        usable[n] = np.array([d.usable for d, _ in views])
        errs += [np.linalg.norm(d.corners - (tr if d.ids is None else tr[d.ids]), axis=1)
                 for (d, tr), k in zip(views, keep) if d.usable and k]
    charuco = any(i is not None for v in ids.values() for i in v)
    sol = solve_rig(corners, reasons, {n: (c.width, c.height) for n, c in cams.items()}, board.inner_cols,
                    board.inner_rows, board.square_mm, pairs, options=CalibOptions(dist_terms=1),
                    max_views=max_views, ids=ids if charuco else None)
    partial = sum(i is not None and len(i) < n_points and v is None
                  for n in cams for i, v in zip(ids[n], sol.verdicts[n]))
    return BoardTrial(sol, np.concatenate(errs) if errs else np.zeros(0), usable, partial)
