"""Chequerboard geometry, detection with sub-pixel corners, sharpness, and choice of well-spread views.

Board coordinates: inner corner (i, j) at (j * square, i * square, 0) mm, rows of `cols` corners, the
order OpenCV's detectors return. Detection uses the sector-based detector (cv2.findChessboardCornersSB),
whose corners are sub-pixel by construction; sharpness is OpenCV's mean edge width in pixels (lower is
sharper). A view's verdict is one of REASONS (None when usable).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from geometry.camera import Camera
from geometry.errors import InputError

REASONS = ("not found", "blurred", "partial", "outlier", "excluded", "unselected")
DEFAULT_MAX_EDGE_WIDTH_PX = 4.0
DEFAULT_BORDER_PX = 2.0


@dataclass
class Detection:
    """The board found (or not) in one view: corners (N x 2 px, float32) and the verdict."""

    view: str
    corners: np.ndarray | None
    sharpness_px: float = float("nan")
    reason: str | None = None
    blur: float = float("nan")   # whole-frame blur score (0 sharp .. 1 blurred), measured when not found
    ids: np.ndarray | None = None  # ChArUco: which board points the corners are (None: all, in order)

    @property
    def found(self) -> bool:
        """Whether corners were detected (even if the view is later rejected)."""
        return self.corners is not None

    @property
    def usable(self) -> bool:
        """Whether the view may enter a solve."""
        return self.corners is not None and self.reason is None


@dataclass(frozen=True)
class Charuco:
    """A ChArUco board: a chequerboard of cols x rows INNER corners (squares - 1) with ArUco markers in
    its white squares, so every corner is identified and partial views count."""

    cols: int
    rows: int
    square_mm: float
    marker_mm: float
    dictionary: str = "DICT_4X4_50"
    min_corners: int = 6   # fewer identified corners than this: 'not found'

    def board(self) -> cv2.aruco.CharucoBoard:
        """The OpenCV board (its corner k is our board point k, offset by one square)."""
        d = getattr(cv2.aruco, self.dictionary, None)
        if d is None or not self.dictionary.startswith("DICT_"):
            raise InputError(f"unknown ArUco dictionary {self.dictionary!r}",
                             hint="use an OpenCV name such as DICT_4X4_50, DICT_5X5_100 or DICT_6X6_250")
        if not 0 < self.marker_mm < self.square_mm:
            raise InputError(f"ChArUco marker side {self.marker_mm} mm must be below the square side "
                             f"{self.square_mm} mm", hint="give the marker size, e.g. 0.75 x the square")
        return cv2.aruco.CharucoBoard((self.cols + 1, self.rows + 1), float(self.square_mm),
                                      float(self.marker_mm), cv2.aruco.getPredefinedDictionary(d))


def detect_charuco(image: np.ndarray, spec: Charuco, *, view: str = "") -> Detection:
    """Identified ChArUco corners (sub-pixel, any subset of the board) and the verdict: usable, or
    'not found' with fewer than spec.min_corners.

    OpenCV identifies the markers (on a 2x upsampled frame: the demo rig's markers have ~2 px bits) and
    interpolates the corners between them; the markers are then painted out with their paper's grey, so
    cv2.cornerSubPix refines on a plain chequerboard with a chequerboard-sized window (0.6 of a square,
    2..8 px) instead of one kept clear of marker edges (5 x 5 px on the demo rig). On the demo footage
    the mean corner error is then 0.059 px, against 0.065 with half a square and 0.15 px before.
    """
    gray = to_gray(image)
    corners, ids, quads = _identify_charuco(gray, spec.board())
    flat = ids.ravel() if ids is not None else np.zeros(0, int)
    if (len(flat) < spec.min_corners or len(np.unique(flat // spec.cols)) < 2
            or len(np.unique(flat % spec.cols)) < 2):  # too few, or all on one line: no pose from them
        return Detection(view, None, float("nan"), "not found", blur_score(gray))
    order = np.argsort(flat)
    half = int(np.clip(0.6 * _square_px(quads, spec), 2, 8))
    refined = _subpix(paint_markers(gray, quads), corners[order], half)
    return Detection(view, refined, float("nan"), None, ids=flat[order].astype(np.int64))


def _identify_charuco(gray: np.ndarray, board: cv2.aruco.CharucoBoard) -> tuple:
    """OpenCV's ChArUco corners (N x 2 px), their ids and the detected marker quads (M x 4 x 2 px), found
    on a 2x cubic upsampling (identifies far more of small markers) and mapped back to this image's
    pixels; markers missed at first are searched for again where the board says they must be."""
    params = cv2.aruco.CharucoParameters()
    params.tryRefineMarkers = True
    up = cv2.resize(gray, None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
    corners, ids, quads, _ = cv2.aruco.CharucoDetector(board, params).detectBoard(up)
    quads = (_from_upsampled(quads).reshape(-1, 4, 2) if quads is not None and len(quads)
             else np.zeros((0, 4, 2), np.float32))
    return (_from_upsampled(corners) if corners is not None else None), ids, quads


def _from_upsampled(a) -> np.ndarray:
    """Points (N x 2 px) found on a 2x upsampled image, in the original's pixels (pixel-centre convention)."""
    return (np.asarray(a, np.float32).reshape(-1, 2) - 0.5) / 2


def _square_px(quads: np.ndarray, spec: Charuco) -> float:
    """The board's smallest square side in the image (px), from the shortest detected marker side."""
    if not len(quads):
        return 10.0
    sides = np.linalg.norm(quads - np.roll(quads, 1, axis=1), axis=-1)
    return float(sides.min() * spec.square_mm / spec.marker_mm)


def paint_markers(gray: np.ndarray, quads: np.ndarray, grow: float = 1.1) -> np.ndarray:
    """A copy of the frame with each marker quad (grown by `grow` about its centre) filled with the median
    grey of a thin ring just outside it: the white paper of its square, leaving a plain chequerboard
    (1.1 covers the markers' anti-aliased edges yet keeps clear of the black squares: corner error 0.059 px
    on the demo footage, 0.062 with 1.05, 0.15 with 1.25)."""
    out = gray.copy()
    h, w = gray.shape
    for q in quads:
        if not np.isfinite(q).all():
            continue
        c = q.mean(axis=0)
        lo = np.clip(np.floor((c + (grow + 0.15) * (q - c)).min(0)).astype(int) - 1, 0, [w, h])
        hi = np.clip(np.ceil((c + (grow + 0.15) * (q - c)).max(0)).astype(int) + 2, 0, [w, h])
        if (hi - lo <= 0).any():
            continue
        inner, outer = (np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8) for _ in range(2))
        for mask, g in ((inner, grow), (outer, grow + 0.12)):
            cv2.fillConvexPoly(mask, np.round((c + g * (q - c) - lo) * 16).astype(np.int32), 255, cv2.LINE_8, 4)
        roi = out[lo[1]:hi[1], lo[0]:hi[0]]
        ring = (outer > 0) & (inner == 0)
        if ring.any():
            roi[inner > 0] = np.median(gray[lo[1]:hi[1], lo[0]:hi[0]][ring])
    return out


def _subpix(gray: np.ndarray, corners: np.ndarray, half: int) -> np.ndarray:
    """cv2.cornerSubPix with a (2 half + 1)^2 window on N x 2 corners."""
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-3)
    return cv2.cornerSubPix(gray, corners.reshape(-1, 1, 2).copy(), (half, half), (-1, -1), crit).reshape(-1, 2)


def charuco_texture(spec: Charuco, px_per_square: int, margin_squares: float = 1.0) -> tuple:
    """Texture of a ChArUco board (grey uint8, white margin), its texture pixels per square and the
    texture pixel of board point 0 (pixel-centre convention), as board_image gives for a chequerboard."""
    sq = px_per_square
    m = int(round(margin_squares * sq))
    img = spec.board().generateImage(((spec.cols + 1) * sq, (spec.rows + 1) * sq), marginSize=0, borderBits=1)
    tex = cv2.copyMakeBorder(img, m, m, m, m, cv2.BORDER_CONSTANT, value=255)
    tex = (20 + tex.astype(np.float32) * (215 / 255)).astype(np.uint8)  # printed black / white paper
    return tex, float(sq), m + sq - 0.5


def board_points(cols: int, rows: int, square_mm: float) -> np.ndarray:
    """Inner-corner coordinates (cols*rows x 3, mm) on the board plane z = 0, row-major."""
    j, i = np.meshgrid(np.arange(cols), np.arange(rows))
    return np.stack([j.ravel() * square_mm, i.ravel() * square_mm, np.zeros(cols * rows)], axis=1)


def to_gray(image: np.ndarray) -> np.ndarray:
    """8-bit single-channel copy of a grey or BGR image."""
    img = np.asarray(image)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    return img


def find_corners(gray: np.ndarray, cols: int, rows: int, *, refine: bool = True,
                 exhaustive: bool = False) -> np.ndarray | None:
    """Sub-pixel inner corners (N x 2 px) of a cols x rows board, or None when not found.

    The sector-based detector finds the grid; cv2.cornerSubPix then refines each corner with a window
    scaled to the square size (on rendered boards it halves the detector's own ~0.1-0.2 px error).
    """
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | (cv2.CALIB_CB_EXHAUSTIVE if exhaustive else 0)
    ok, corners = cv2.findChessboardCornersSB(gray, (cols, rows), flags=flags)
    if not ok or corners is None:
        return None
    c = corners.reshape(-1, 2).astype(np.float32)
    if refine:
        c = refine_corners(gray, c, cols, rows)
    return _canonical_order(c, cols, rows)


def refine_corners(gray: np.ndarray, corners: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """cv2.cornerSubPix with a half-window of half the smallest square side (2..8 px).

    The window then reaches to, but not past, the neighbouring corners: on the demo footage the mean error
    against the true corners is 0.096 px, against 0.121 px with 30 % of the side and 0.163 px unrefined.
    The 8 px cap keeps windows on large squares of real, distorted lenses small enough for straight edges.
    """
    g = corners.reshape(rows, cols, 2)
    sides = [np.linalg.norm(np.diff(g, axis=a), axis=-1).min() for a in (0, 1) if g.shape[a] > 1]
    half = int(np.clip(0.5 * min(sides), 2, 8)) if sides else 3
    return _subpix(gray, corners, half)


def _canonical_order(c: np.ndarray, cols: int, rows: int) -> np.ndarray:
    """Flip the grid so corner 0 is the one nearest the image's top-left (stable across views of a pair).

    A board with an even x even square count is symmetric, so the detector may return it rotated by
    180 degrees between two cameras; fixing the order by image position keeps cameras of a pair consistent
    for boards held roughly upright, as a calibration board is.
    """
    if c[0, 0] + c[0, 1] > c[-1, 0] + c[-1, 1]:
        c = c[::-1].copy()
    return c


def grid_symmetries(cols: int, rows: int) -> list[np.ndarray]:
    """Index permutations that map the corner grid onto itself (identity, 180 deg, both mirrors).

    Any of them labels the same physical corners consistently, so a detector may return any; cameras
    of a pair must agree, which the stereo solver enforces by picking, per view, the permutation that
    fits the others.
    """
    idx = np.arange(cols * rows).reshape(rows, cols)
    return [idx.ravel(), idx[::-1, ::-1].ravel(), idx[:, ::-1].ravel(), idx[::-1, :].ravel()]


def sharpness_px(gray: np.ndarray, cols: int, rows: int, corners: np.ndarray) -> float:
    """Edge width (px) of the board's squares, the worse of the two edge directions (motion blur is
    directional): ~1.5-3 for sharp views, larger when blurred or defocused."""
    c = np.asarray(corners, np.float32).reshape(-1, 1, 2)
    widths = []
    for vertical in (False, True):
        try:
            scal, _ = cv2.estimateChessboardSharpness(gray, (cols, rows), c, 0.8, vertical)
        except cv2.error:
            continue
        if 0 < scal[0] < 1000:  # OpenCV reports 9999 when it cannot measure (e.g. steeply foreshortened)
            widths.append(float(scal[0]))
    return max(widths) if widths else float("nan")


def touches_border(corners: np.ndarray, width: int, height: int, margin_px: float) -> bool:
    """Whether the outer squares of the board may be cut by the frame (a corner within margin_px of it)."""
    c = np.asarray(corners, float)
    return bool((c[:, 0] < margin_px).any() or (c[:, 1] < margin_px).any()
                or (c[:, 0] > width - 1 - margin_px).any() or (c[:, 1] > height - 1 - margin_px).any())


def detect(image: np.ndarray, cols: int, rows: int, *, view: str = "", exhaustive: bool = False,
           max_edge_width_px: float = DEFAULT_MAX_EDGE_WIDTH_PX,
           border_squares: float = 0.5) -> Detection:
    """Detect the board in one image and give the verdict: usable, 'not found', 'blurred' or 'partial'.

    'partial' means the outer row of squares runs within `border_squares` square widths of the frame
    edge, where the outermost corners are unreliable and an off-frame part of the board is likely.
    """
    gray = to_gray(image)
    corners = find_corners(gray, cols, rows, exhaustive=exhaustive)
    if corners is None:
        return Detection(view, None, float("nan"), "not found", blur_score(gray))
    sharp = sharpness_px(gray, cols, rows, corners)
    square_px = _mean_square_px(corners, cols, rows)
    h, w = gray.shape
    if np.isfinite(sharp) and sharp > max_edge_width_px:
        return Detection(view, corners, sharp, "blurred")
    if touches_border(corners, w, h, max(DEFAULT_BORDER_PX, border_squares * square_px)):
        return Detection(view, corners, sharp, "partial")
    return Detection(view, corners, sharp, None)


def blur_score(gray: np.ndarray) -> float:
    """No-reference blur of a whole frame, 0 (sharp) .. 1 (blurred): how little a 9-px box re-blur lowers
    the neighbour differences (Crete-Roffet et al. 2007), the worse of the two directions, so motion blur
    counts; used to tell a blurred frame from one where the board is simply absent."""
    g = gray.astype(np.float32)
    worst = 0.0
    for axis, k in ((1, np.ones((1, 9), np.float32) / 9), (0, np.ones((9, 1), np.float32) / 9)):
        d_img = np.abs(np.diff(g, axis=axis))
        d_blur = np.abs(np.diff(cv2.filter2D(g, -1, k), axis=axis))
        total = float(d_img.sum())
        if total > 0:
            worst = max(worst, (total - float(np.maximum(0, d_img - d_blur).sum())) / total)
    return worst


def mark_blurred(reasons: list[str | None], blur: list[float], found_blur: float | None = None,
                 *, margin: float = 0.1, floor: float = 0.5) -> list[str | None]:
    """Relabel 'not found' frames as 'blurred' when far blurrier than the camera's usable frames.

    `found_blur` is the median blur score of frames where the board was found (computed from `blur`
    where those are measured); a frame is blurred above max(floor, found_blur + margin).
    """
    if found_blur is None or not np.isfinite(found_blur):
        return list(reasons)
    thr = max(floor, found_blur + margin)
    return ["blurred" if r == "not found" and np.isfinite(b) and b > thr else r for r, b in zip(reasons, blur)]


def _mean_square_px(corners: np.ndarray, cols: int, rows: int) -> float:
    """Mean distance between neighbouring corners along rows (px)."""
    g = corners.reshape(rows, cols, 2)
    return float(np.linalg.norm(np.diff(g, axis=1), axis=-1).mean()) if cols > 1 else 1.0


def guess_board_size(gray: np.ndarray) -> tuple[int, int] | None:
    """The inner-corner count (cols, rows) of whatever chequerboard is in view, or None; for error hints."""
    ok, corners = cv2.findChessboardCornersSB(to_gray(gray), (3, 3), flags=cv2.CALIB_CB_LARGER)
    if not ok or corners is None:
        return None
    c = corners.reshape(-1, 2)
    n = len(c)
    step = np.linalg.norm(np.diff(c, axis=0), axis=1)
    typical = np.median(step)
    jumps = np.nonzero(step > 1.8 * typical)[0]
    cols = int(jumps[0] + 1) if len(jumps) else n
    if cols <= 0 or n % cols:
        return None
    return cols, n // cols


# -- view descriptors and the well-spread subset --------------------------------------------------------

def view_descriptor(corners: np.ndarray, cols: int, rows: int, width: int, height: int) -> np.ndarray:
    """Coverage descriptor of a view: board centre (x, y in 0..1), size (0..1), two tilt terms.

    Tilt terms are the board's foreshortening along its two axes, from the ratio of opposite edge
    lengths (0 when fronto-parallel, signed by which side is nearer), so no intrinsics are needed.
    """
    g = np.asarray(corners, float).reshape(rows, cols, 2)
    centre = g.reshape(-1, 2).mean(axis=0) / np.array([width, height])
    tl, tr, bl, br = g[0, 0], g[0, -1], g[-1, 0], g[-1, -1]
    d1, d2 = br - tl, tr - bl
    area = 0.5 * abs(d1[0] * d2[1] - d1[1] * d2[0])
    size = np.sqrt(area / (width * height))
    top, bottom = np.linalg.norm(tr - tl), np.linalg.norm(br - bl)
    left, right = np.linalg.norm(bl - tl), np.linalg.norm(br - tr)
    tilt_a = (top - bottom) / (top + bottom)
    tilt_b = (left - right) / (left + right)
    return np.array([centre[0], centre[1], size, 4.0 * tilt_a, 4.0 * tilt_b])


def tilt_deg(corners: np.ndarray, obj_mm: np.ndarray, width: int, height: int) -> float:
    """Angle (deg) between board normal and optical axis under a guessed pinhole (f = image diagonal)."""
    f = float(np.hypot(width, height))
    K = np.array([[f, 0, width / 2], [0, f, height / 2], [0, 0, 1]])
    H, _ = cv2.findHomography(obj_mm[:, :2], np.asarray(corners, float).reshape(-1, 2))
    if H is None:
        return 0.0
    M = np.linalg.solve(K, H)
    r1, r2 = M[:, 0] / np.linalg.norm(M[:, 0]), M[:, 1] / np.linalg.norm(M[:, 1])
    n = np.cross(r1, r2)
    n /= np.linalg.norm(n)
    return float(np.degrees(np.arccos(min(1.0, abs(n[2])))))


def select_spread(descriptors: np.ndarray, k: int, *, priority: np.ndarray | None = None) -> np.ndarray:
    """Indices of k well-spread rows (greedy farthest-point sampling), deterministic, in ascending order.

    Starts from the row farthest from the mean (ties: lowest priority value, then lowest index), then
    repeatedly adds the row farthest from everything chosen so far.
    """
    d = np.asarray(descriptors, float)
    n = len(d)
    if n <= k:
        return np.arange(n)
    pr = np.zeros(n) if priority is None else np.asarray(priority, float)
    start_score = np.linalg.norm(d - d.mean(axis=0), axis=1) - 1e-6 * pr
    chosen = [int(np.argmax(start_score))]
    dist = np.linalg.norm(d - d[chosen[0]], axis=1)
    for _ in range(k - 1):
        nxt = int(np.argmax(dist - 1e-6 * pr))
        chosen.append(nxt)
        dist = np.minimum(dist, np.linalg.norm(d - d[nxt], axis=1))
    return np.sort(np.array(chosen))


# -- synthetic views, for tests, benchmarks and the demo rig ---------------------------------------------

def board_image(cols: int, rows: int, px_per_square: int, margin_squares: float = 1.0) -> tuple:
    """Texture of the board (grey uint8, white margin) and its mm->texture-pixel scale and offset."""
    sq = px_per_square
    m = int(round(margin_squares * sq))
    nx, ny = cols + 1, rows + 1
    tex = np.full((ny * sq + 2 * m, nx * sq + 2 * m), 235, np.uint8)
    yy, xx = np.mgrid[0:ny * sq, 0:nx * sq]
    black = ((yy // sq) + (xx // sq)) % 2 == 0
    tex[m:m + ny * sq, m:m + nx * sq][black] = 20
    # texture pixel of board point (0, 0) (the first inner corner), in pixel-centre convention
    offset = m + sq - 0.5
    return tex, float(sq), offset


def pixel_rays(camera: Camera, supersample: int = 2) -> np.ndarray:
    """World ray directions (H*s x W*s x 3) through the sub-pixel sample centres; reuse across renders."""
    w, h, s = camera.width, camera.height, supersample
    u, v = np.meshgrid((np.arange(w * s) + 0.5) / s - 0.5, (np.arange(h * s) + 0.5) / s - 0.5)
    return camera.rays(np.stack([u, v], axis=-1))


def render_board(camera: Camera, R_board: np.ndarray, t_board_mm: np.ndarray, cols: int, rows: int,
                 square_mm: float, *, supersample: int = 2, background: int = 110,
                 rays: np.ndarray | None = None, texture: tuple | None = None) -> np.ndarray:
    """Grey image (H x W uint8) of the board seen by `camera` (distortion included, exact per pixel).

    The board pose maps board points into the world: X = R_board @ p + t_board_mm. Every pixel's ray is
    intersected with the board plane and the chequer texture sampled, with supersampling for
    anti-aliased edges; `texture` (charuco_texture) replaces the plain chequerboard.
    """
    w, h, s = camera.width, camera.height, supersample
    if rays is None:
        rays = pixel_rays(camera, s)
    origin = camera.centre_mm
    Rb = np.asarray(R_board, float)
    o_b = Rb.T @ (origin - np.asarray(t_board_mm, float))
    d_b = rays @ Rb
    with np.errstate(divide="ignore", invalid="ignore"):
        lam = -o_b[2] / d_b[..., 2]
    p = o_b[:2] + lam[..., None] * d_b[..., :2]
    tex, scale, offset = texture or board_image(cols, rows, 64)
    mx = (p[..., 0] / square_mm * scale + offset).astype(np.float32)
    my = (p[..., 1] / square_mm * scale + offset).astype(np.float32)
    bad = ~np.isfinite(lam) | (lam <= 0)
    mx[bad] = -1e4
    my[bad] = -1e4
    img = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=background)
    return cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA) if s > 1 else img
