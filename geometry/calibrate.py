"""Calibration solvers: intrinsics per camera, stereo per pair, and a joint bundle adjustment of the rig.

Conventions: x_cam = R X_world + t (mm); a pair a-b stores x_b = R x_a + T. Board poses map board points
into a camera (or the world). Intrinsics come from cv2.calibrateCamera with outlier views dropped and
re-solved; pairs from cv2.stereoCalibrate with intrinsics fixed; the rig from a robust (soft-L1) scipy
least-squares over every camera's extrinsics, every frame's board pose and, optionally, the intrinsics,
seeded by chaining the pairwise solutions. Everything is deterministic for the same input.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import scipy.linalg
import scipy.sparse
from scipy.sparse.csgraph import breadth_first_order, connected_components

from geometry.board import board_points, grid_symmetries, select_spread, tilt_deg, view_descriptor
from geometry.camera import Camera, distort
from geometry.errors import InputError
from geometry.robust_lm import robust_lm
from geometry.rotations import angle_between_deg, matrix_to_rodrigues, rodrigues_to_matrix


@dataclass
class CalibOptions:
    """Solver options: the model's free parameters and the outlier / degeneracy rules."""

    fix_aspect: bool = False          # fy / fx fixed at 1
    zero_skew: bool = True            # skew estimated (in the bundle adjustment) only when False
    dist_terms: int = 4               # 0, 1 (k1: long lenses), 2 (k1 k2), 4 (+ p1 p2) or 5 (+ k3: wide angle)
    fix_principal_point: bool = False
    min_views: int = 4
    min_tilt_deg: float = 10.0        # below this for every view the focal length is unconstrained
    outlier_factor: float = 3.0       # a view is an outlier above factor x median RMS ...
    outlier_floor_px: float = 0.5     # ... and more than this above the median
    outlier_rounds: int = 2
    refine_intrinsics: bool = True    # free intrinsics in the joint rig refinement
    robust_scale_px: float = 1.0      # soft-L1 scale of the bundle adjustment
    decentering_prior: float = 1e-4   # σ of p1, p2 when held at 0: they trade against the principal point,
    #                                   so its σ must allow for them (0: the lens is known to be centred)


@dataclass
class IntrinsicsResult:
    """One camera's solve: the camera (R = I, t = 0), RMS over used views and per-view RMS for all views."""

    camera: Camera
    rms_px: float
    view_rms_px: np.ndarray           # per input view (NaN where the pose could not be found)
    used: np.ndarray                  # indices of views in the final solve
    outliers: list[int] = field(default_factory=list)
    rvecs: np.ndarray | None = None   # board -> camera, per input view (V x 3)
    tvecs: np.ndarray | None = None   # (V x 3) mm
    std: dict[str, float] = field(default_factory=dict)  # σ of each free intrinsic (OpenCV's estimate)


@dataclass
class PairResult:
    """Stereo relation x_b = R x_a + T (mm) with E, F, RMS and per-view RMS (V x 2)."""

    a: str
    b: str
    R: np.ndarray
    T: np.ndarray
    E: np.ndarray
    F: np.ndarray
    rms_px: float
    view_rms_px: np.ndarray
    used: np.ndarray
    outliers: list[int] = field(default_factory=list)
    baseline_std_mm: float = float("nan")   # σ from the joint solve's covariance
    rotation_std_deg: float = float("nan")

    @property
    def baseline_mm(self) -> float:
        """Distance between the two optical centres (mm)."""
        return float(np.linalg.norm(self.T))


def _flags(opt: CalibOptions) -> int:
    """OpenCV calibration flags for the options' distortion model."""
    f = 0
    if opt.fix_aspect:
        f |= cv2.CALIB_FIX_ASPECT_RATIO
    if opt.fix_principal_point:
        f |= cv2.CALIB_FIX_PRINCIPAL_POINT
    if opt.dist_terms < 5:
        f |= cv2.CALIB_FIX_K3
    if opt.dist_terms < 4:
        f |= cv2.CALIB_ZERO_TANGENT_DIST
    if opt.dist_terms < 2:
        f |= cv2.CALIB_FIX_K2
    if opt.dist_terms < 1:
        f |= cv2.CALIB_FIX_K1
    return f


def check_not_degenerate(views: list[np.ndarray], obj_mm: np.ndarray | list[np.ndarray], size: tuple[int, int],
                         min_tilt_deg: float, what: str = "") -> None:
    """InputError when every view is nearly fronto-parallel (the focal length is then unconstrained);
    obj_mm is the board's points, or per view the points seen."""
    objs = obj_mm if isinstance(obj_mm, list) else [obj_mm] * len(views)
    tilts = [tilt_deg(v, o, size[0], size[1]) for v, o in zip(views, objs)]
    if max(tilts, default=0.0) < min_tilt_deg:
        raise InputError(f"{what}degenerate calibration views: the board is nearly fronto-parallel in every "
                         f"view (largest tilt {max(tilts, default=0.0):.1f} deg), so the focal length is "
                         "unconstrained", hint=f"record views with the board tilted by {min_tilt_deg:.0f}-45 "
                         "deg about both of its axes")


def view_points(obj_mm: np.ndarray, ids: list[np.ndarray | None] | None, n: int) -> list[np.ndarray]:
    """Per view, the board points (mm, float64) its corners are: all of them, or those `ids` name."""
    ids = ids or [None] * n
    return [np.asarray(obj_mm if i is None else obj_mm[np.asarray(i, int)], np.float64) for i in ids]


def _per_view_rms(objs: list[np.ndarray], views: list[np.ndarray], K: np.ndarray, dist: np.ndarray,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-view RMS (px) and board poses of every view under fixed intrinsics (solvePnP, refined)."""
    rms = np.full(len(views), np.nan)
    rv = np.zeros((len(views), 3))
    tv = np.zeros((len(views), 3))
    for i, (v, obj) in enumerate(zip(views, objs)):
        ok, r, t = cv2.solvePnP(obj, v.astype(np.float64), K, dist, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            continue
        r, t = cv2.solvePnPRefineLM(obj, v.astype(np.float64), K, dist, r, t)
        proj, _ = cv2.projectPoints(obj, r, t, K, dist)
        rms[i] = np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - v) ** 2, axis=1)))
        rv[i], tv[i] = r.ravel(), t.ravel()
    return rms, rv, tv


def outlier_threshold(rms: np.ndarray, opt: CalibOptions) -> float:
    """RMS (px) above which a view is an outlier: far above the median of the solve."""
    med = float(np.nanmedian(rms))
    return max(opt.outlier_factor * med, med + opt.outlier_floor_px)


def calibrate_intrinsics(views: list[np.ndarray], obj_mm: np.ndarray, size: tuple[int, int], *,
                         name: str = "camera", options: CalibOptions | None = None,
                         ids: list[np.ndarray | None] | None = None) -> IntrinsicsResult:
    """Intrinsics and distortion of one camera from board views (N x 2 px each; `ids` name the board
    points of partial views); outliers dropped, re-solved."""
    opt = options or CalibOptions()
    if len(views) < opt.min_views:
        raise InputError(f"camera {name}: too few usable board views ({len(views)}; at least {opt.min_views} "
                         "needed)", hint="record more frames with the whole board in view, sharp, at varied "
                         "positions and tilts")
    objs = view_points(obj_mm, ids, len(views))
    check_not_degenerate(views, objs, size, opt.min_tilt_deg, f"camera {name}: ")
    active = np.arange(len(views))
    outliers: list[int] = []
    for _ in range(opt.outlier_rounds + 1):
        K0 = np.array([[max(size), 0, size[0] / 2], [0, max(size), size[1] / 2], [0, 0, 1.0]])
        rms, K, dist, _, _, sd, _, pve = cv2.calibrateCameraExtended(
            [objs[i].astype(np.float32) for i in active], [views[i].astype(np.float32) for i in active],
            tuple(size), K0, np.zeros(5), flags=_flags(opt),
            criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12))
        pve = np.asarray(pve).ravel()
        thr = outlier_threshold(pve, opt)
        bad = pve > thr
        if not bad.any() or len(active) - bad.sum() < opt.min_views:
            break
        worst = np.argsort(-pve)[: max(1, int(np.ceil(0.1 * len(active))))]
        drop = [int(active[j]) for j in worst if bad[j]]
        outliers += drop
        active = np.array([i for i in active if i not in drop])
    dist = np.asarray(dist, float).ravel()[:5]
    cam = Camera(name, K, dist, width=size[0], height=size[1])
    view_rms, rv, tv = _per_view_rms(objs, views, cam.K, cam.dist)
    result = IntrinsicsResult(cam, float(rms), view_rms, active, sorted(outliers), rv, tv, _opencv_std(sd, opt))
    if not opt.zero_skew:
        result = _refine_with_skew(result, views, obj_mm, opt, ids)
    return result


def _opencv_std(sd: np.ndarray, opt: CalibOptions) -> dict[str, float]:
    """calibrateCameraExtended's σ (fx fy cx cy k1 k2 p1 p2 k3 ...) of the parameters it left free."""
    sd = np.asarray(sd, float).ravel()
    names = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
    free = set(_free_intrinsics(opt, False))
    return {n: float(v) for n, v in zip(names, sd) if n in free}


def _refine_with_skew(res: IntrinsicsResult, views: list[np.ndarray], obj_mm: np.ndarray,
                      opt: CalibOptions, ids: list[np.ndarray | None] | None = None) -> IntrinsicsResult:
    """Re-solve one camera's intrinsics with skew free (OpenCV keeps skew at zero)."""
    ids = ids or [None] * len(views)
    obs = [Observation(res.camera.name, int(i), views[i], ids[i]) for i in res.used]
    poses = {int(i): (rodrigues_to_matrix(res.rvecs[i]), res.tvecs[i]) for i in res.used}
    cams = {res.camera.name: res.camera}
    ba = bundle_adjust(cams, obs, obj_mm, poses, reference=res.camera.name, options=opt, skew=True)
    cam = ba.cameras[res.camera.name]
    cam.R, cam.t = np.eye(3), np.zeros(3)
    view_rms, rv, tv = _per_view_rms(view_points(obj_mm, ids, len(views)), views, cam.K, cam.dist)
    return IntrinsicsResult(cam, ba.rms_px, view_rms, res.used, res.outliers, rv, tv,
                            ba.intrinsics_std[res.camera.name])


# -- stereo pairs --------------------------------------------------------------------------------------

def align_orders(obj_mm: np.ndarray, views_a: list[np.ndarray], views_b: list[np.ndarray], cam_a: Camera,
                 cam_b: Camera, cols: int, rows: int, max_angle_deg: float = 10.0,
                 ) -> tuple[list[np.ndarray], np.ndarray]:
    """Relabel b's corners so both cameras number the same physical corners alike.

    The board's grid symmetries let a detector label corners in four ways; for each view the labelling
    of b whose implied relative pose agrees with the consensus of all views is kept. Returns b's views
    relabelled and a mask of views that agree with the consensus at all.
    """
    perms = grid_symmetries(cols, rows)
    obj = obj_mm.astype(np.float64)
    cands = []  # per view: list of relative rotations (per permutation)
    for va, vb in zip(views_a, views_b):
        Ra = _pnp_rotation(obj, va, cam_a)
        cands.append([_pnp_rotation(obj, vb[p], cam_b) @ Ra.T for p in perms])
    flat = [(v, p, R) for v, rs in enumerate(cands) for p, R in enumerate(rs)]
    allR = np.array([R for _, _, R in flat])
    votes = [int((angle_between_deg(allR, R[None]) < max_angle_deg).sum()) for _, _, R in flat]
    ref = allR[int(np.argmax(votes))]
    out, ok = [], np.zeros(len(views_b), bool)
    for v, rs in enumerate(cands):
        ang = angle_between_deg(np.array(rs), ref[None])
        p = int(np.argmin(ang))
        ok[v] = ang[p] < max_angle_deg
        out.append(views_b[v][perms[p]])
    return out, ok


def _pnp_rotation(obj: np.ndarray, uv: np.ndarray, cam: Camera) -> np.ndarray:
    """Board -> camera rotation of one view by PnP."""
    _, r, _ = cv2.solvePnP(obj, uv.astype(np.float64), cam.K, cam.dist, flags=cv2.SOLVEPNP_IPPE)
    return rodrigues_to_matrix(np.asarray(r).ravel())


def fundamental_from(R: np.ndarray, T: np.ndarray, Ka: np.ndarray, Kb: np.ndarray) -> tuple:
    """Essential E = [T]x R and fundamental F = Kb^-T E Ka^-1 (x_b^T F x_a = 0), F scaled to unit norm."""
    tx = np.array([[0, -T[2], T[1]], [T[2], 0, -T[0]], [-T[1], T[0], 0]])
    E = tx @ R
    F = np.linalg.inv(Kb).T @ E @ np.linalg.inv(Ka)
    return E, F / np.linalg.norm(F)


def common_points(views_a: list[np.ndarray], views_b: list[np.ndarray], ids_a: list[np.ndarray | None],
                  ids_b: list[np.ndarray | None], obj_mm: np.ndarray,
                  ) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """Per simultaneous view, the board points both cameras saw (mm) and their corners in a and in b."""
    objs, out_a, out_b = [], [], []
    for va, vb, ia, ib in zip(views_a, views_b, ids_a, ids_b):
        ia = np.arange(len(obj_mm)) if ia is None else np.asarray(ia, int)
        ib = np.arange(len(obj_mm)) if ib is None else np.asarray(ib, int)
        both, ka, kb = np.intersect1d(ia, ib, return_indices=True)
        objs.append(obj_mm[both])
        out_a.append(np.asarray(va)[ka])
        out_b.append(np.asarray(vb)[kb])
    return objs, out_a, out_b


def calibrate_pair(views_a: list[np.ndarray], views_b: list[np.ndarray], obj_mm: np.ndarray,
                   cam_a: Camera, cam_b: Camera, *, cols: int, rows: int,
                   options: CalibOptions | None = None, ids_a: list[np.ndarray | None] | None = None,
                   ids_b: list[np.ndarray | None] | None = None) -> PairResult:
    """Stereo extrinsics of a pair from simultaneous views, intrinsics fixed; outlier views dropped.

    Whole chequerboards are relabelled to agree (their grid is symmetric); partial (ChArUco) views with
    point ids enter with the points both cameras saw.
    """
    opt = options or CalibOptions()
    a, b = cam_a.name, cam_b.name
    if len(views_a) == 0:
        raise InputError(f"pair {a}-{b}: the board is never seen whole by both cameras in the same frame",
                         hint="record the board where both cameras see it at once, or remove the pair")
    if len(views_a) < 3:
        raise InputError(f"pair {a}-{b}: only {len(views_a)} frames show the board to both cameras (at least "
                         "3 needed)", hint="record more frames with the board in both views")
    if ids_a is None or all(i is None for i in list(ids_a) + list(ids_b or [])):
        views_b, agree = align_orders(obj_mm, views_a, views_b, cam_a, cam_b, cols, rows)
        objs = [obj_mm] * len(views_a)
    else:
        objs, views_a, views_b = common_points(views_a, views_b, ids_a, ids_b or [None] * len(views_b), obj_mm)
        agree = np.array([len(o) >= 6 for o in objs])
    active = np.nonzero(agree)[0]
    outliers = [int(i) for i in np.nonzero(~agree)[0]]
    for _ in range(opt.outlier_rounds + 1):
        rms, _, _, _, _, R, T, E, F, _, _, pve = cv2.stereoCalibrateExtended(
            [objs[i].astype(np.float32) for i in active], [views_a[i].astype(np.float32) for i in active],
            [views_b[i].astype(np.float32) for i in active], cam_a.K, cam_a.dist, cam_b.K, cam_b.dist,
            (cam_a.width, cam_a.height), None, None, flags=cv2.CALIB_FIX_INTRINSIC,
            criteria=(cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12))
        pve = np.asarray(pve).reshape(len(active), 2)
        worst_cam = pve.max(axis=1)
        bad = worst_cam > outlier_threshold(worst_cam, opt)
        if not bad.any() or len(active) - bad.sum() < 3:
            break
        drop = [int(active[j]) for j in np.argsort(-worst_cam)[: max(1, int(np.ceil(0.1 * len(active))))]
                if bad[j]]
        outliers += drop
        active = np.array([i for i in active if i not in drop])
    R, T = np.asarray(R, float), np.asarray(T, float).ravel()
    E, F = fundamental_from(R, T, cam_a.K, cam_b.K)
    full = np.full((len(views_a), 2), np.nan)
    full[active] = pve
    return PairResult(a, b, R, T, E, F, float(rms), full, active, sorted(outliers))


# -- joint refinement of the rig ----------------------------------------------------------------------

@dataclass
class Observation:
    """Corners (N x 2 px) of the board seen by `camera` in common frame `frame`; `ids` index the board's
    points (None: every point, in order)."""

    camera: str
    frame: int
    corners: np.ndarray
    ids: np.ndarray | None = None


@dataclass
class RigResult:
    """Refined cameras (common world frame = the reference camera), per-observation RMS, overall RMS, and
    the parameters' covariance at the solution (for the uncertainties)."""

    cameras: dict[str, Camera]
    reference: str
    rms_px: float
    camera_rms_px: dict[str, float]
    observation_rms_px: np.ndarray
    observations: list[Observation]
    outliers: list[int]
    board_poses: dict[int, tuple[np.ndarray, np.ndarray]]
    intrinsics_std: dict[str, dict[str, float]] = field(default_factory=dict)
    problem: _Problem | None = None
    x: np.ndarray | None = None
    covariance: np.ndarray | None = None  # of the moving cameras' extrinsics, then intrinsics (frames marginalised)


_INTR = ("fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3")


def _free_intrinsics(opt: CalibOptions, skew: bool) -> list[str]:
    """Names of intrinsic parameters free in the bundle adjustment."""
    free = ["fx"] + ([] if opt.fix_aspect else ["fy"])
    if not opt.fix_principal_point:
        free += ["cx", "cy"]
    if skew:
        free.append("skew")
    free += {0: [], 1: ["k1"], 2: ["k1", "k2"], 4: ["k1", "k2", "p1", "p2"]}.get(opt.dist_terms,
                                                                      ["k1", "k2", "p1", "p2", "k3"])
    return free


def _intr_vector(cam: Camera) -> np.ndarray:
    """(fx, fy, cx, cy, skew, k1, k2, p1, p2, k3) of a camera."""
    K = cam.K
    return np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2], K[0, 1]], cam.dist])


def project_points(obj_mm: np.ndarray, R_board: np.ndarray, t_board: np.ndarray, intr: np.ndarray,
                   ) -> np.ndarray:
    """Pixels (P x 2) of P board points, each through its own board -> camera pose and intrinsics."""
    Xc = np.einsum("pij,pj->pi", R_board, obj_mm) + t_board
    xy = distort(Xc[:, :2] / Xc[:, 2:3], intr[:, 5:10])
    fx, fy, cx, cy, s = intr[:, :5].T
    return np.stack([fx * xy[:, 0] + s * xy[:, 1] + cx, fy * xy[:, 1] + cy], axis=-1)


@dataclass
class _Problem:
    """The bundle adjustment's layout: parameter vector = moving cameras' extrinsics (6 each), frames'
    board poses (6 each), then each camera's free intrinsics; one row pair per observed board point."""

    cameras: dict[str, Camera]
    names: list[str]
    moving: list[str]
    frames: list[int]
    free_idx: list[int]
    fix_aspect: bool
    obs_i: np.ndarray     # per point: its observation
    cam_i: np.ndarray     # per observation: camera index
    frm_i: np.ndarray     # per observation: frame index
    obj: np.ndarray       # per point: board coordinates (P x 3 mm)
    uv: np.ndarray        # per point: detected pixels (P x 2)

    @property
    def ni(self) -> int:
        """Free intrinsics per camera."""
        return len(self.free_idx)

    @property
    def frame_cols(self) -> tuple[int, int]:
        """Column range of the frames' board poses."""
        return 6 * len(self.moving), self.ext_cols

    @property
    def ext_cols(self) -> int:
        """Columns before the intrinsics (camera and frame poses)."""
        return 6 * (len(self.moving) + len(self.frames))

    def unpack(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Camera rotations, translations, frame rotations, translations and intrinsics from x."""
        nc, nf = len(self.moving), len(self.frames)
        ce = x[: 6 * nc].reshape(nc, 6)
        fe = x[6 * nc: self.ext_cols].reshape(nf, 6)
        Rc, tc, intr0 = self._fixed
        Rc, tc, intr = Rc.copy(), tc.copy(), intr0.copy()
        if nc:
            Rc[self._moving_idx], tc[self._moving_idx] = rodrigues_to_matrix(ce[:, :3]), ce[:, 3:]
        if self.ni:
            intr[:, self.free_idx] = x[self.ext_cols:].reshape(len(self.names), self.ni)
        if self.fix_aspect:
            intr[:, 1] = intr[:, 0] * (intr0[:, 1] / intr0[:, 0])
        return Rc, tc, rodrigues_to_matrix(fe[:, :3]), fe[:, 3:], intr

    def residuals(self, x: np.ndarray) -> np.ndarray:
        """Reprojection residuals (2P,) px: board -> camera poses composed per observation, then per point."""
        Rc, tc, Rf, tf, intr = self.unpack(x)
        Ro = Rc[self.cam_i] @ Rf[self.frm_i]
        to = np.einsum("oij,oj->oi", Rc[self.cam_i], tf[self.frm_i]) + tc[self.cam_i]
        o = self.obs_i
        return (project_points(self.obj, Ro[o], to[o], intr[self.cam_i][o]) - self.uv).ravel()

    def structure(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Non-zeros (rows, cols) of the Jacobian and a colouring of its columns: columns of one colour
        never share a row (cameras, frames and intrinsics blocks each touch disjoint observations), so
        one finite difference per colour gives them all."""
        nc, ni = len(self.moving), self.ni
        rows = np.arange(2 * len(self.obs_i))
        c, f = self.cam_i[self.obs_i[rows // 2]], self.frm_i[self.obs_i[rows // 2]]
        mov = np.array([self.moving.index(n) if n in self.moving else -1 for n in self.names])[c]
        blocks = [np.where(mov[:, None] >= 0, 6 * mov[:, None] + np.arange(6), -1),
                  6 * nc + 6 * f[:, None] + np.arange(6)]
        if ni:
            blocks.append(self.ext_cols + ni * c[:, None] + np.arange(ni))
        cols = np.concatenate(blocks, axis=1)
        keep = cols >= 0
        r = np.broadcast_to(rows[:, None], cols.shape)[keep]
        cols = cols[keep]
        n = self.ext_cols + ni * len(self.names)
        colour = np.empty(n, int)
        colour[: 6 * nc] = np.tile(np.arange(6), nc)
        colour[6 * nc: self.ext_cols] = 6 + np.tile(np.arange(6), len(self.frames))
        colour[self.ext_cols:] = 12 + np.tile(np.arange(ni), len(self.names))
        return r, cols, colour

    def jacobian(self, x: np.ndarray) -> scipy.sparse.csr_matrix:
        """Forward-difference Jacobian (sparse), one residual evaluation per column colour."""
        rows, cols, colour = self._structure
        f0 = self.residuals(x)
        h = np.sqrt(np.finfo(float).eps) * np.maximum(1.0, np.abs(x))
        h = (x + h) - x
        diff = np.zeros((colour.max() + 1, len(f0)))
        for g in np.unique(colour):
            xg = x.copy()
            sel = colour == g
            xg[sel] += h[sel]
            diff[g] = self.residuals(xg) - f0
        vals = diff[colour[cols], rows] / h[cols]
        return scipy.sparse.csr_matrix((vals, (rows, cols)), shape=(len(f0), len(x)))

    def __post_init__(self) -> None:
        self._fixed = (np.stack([self.cameras[n].R for n in self.names]),
                       np.stack([self.cameras[n].t for n in self.names]),
                       np.stack([_intr_vector(self.cameras[n]) for n in self.names]))
        self._moving_idx = [self.names.index(n) for n in self.moving]
        self._structure = self.structure()


def _problem(cameras: dict[str, Camera], obs: list[Observation], obj_mm: np.ndarray, frames: list[int],
             reference: str, free_idx: list[int], fix_aspect: bool) -> _Problem:
    """The flattened problem of a set of observations (full or partial boards)."""
    names = sorted(cameras)
    ids = [np.arange(len(obj_mm)) if o.ids is None else np.asarray(o.ids, int) for o in obs]
    obs_i = np.repeat(np.arange(len(obs)), [len(i) for i in ids])
    return _Problem(cameras, names, [n for n in names if n != reference], frames, free_idx, fix_aspect,
                    obs_i, np.array([names.index(o.camera) for o in obs]),
                    np.array([frames.index(o.frame) for o in obs]), obj_mm[np.concatenate(ids)],
                    np.concatenate([np.asarray(o.corners, float).reshape(-1, 2) for o in obs]))


def parameter_covariance(J: scipy.sparse.spmatrix, residuals: np.ndarray, prior: np.ndarray | None = None,
                         dof: int | None = None, frames: tuple[int, int] = (0, 0)) -> np.ndarray:
    """(JᵀJ)⁻¹ · residual variance (Σr² / (m − n)): the parameters' covariance at a least-squares
    solution, as OpenCV's calibrateCameraExtended reports it; `prior` adds Gaussian prior precisions
    (1/σ², 0 = none) of parameters held by assumption. The board-pose columns frames[0]:frames[1] (6 per
    frame, block-diagonal in JᵀJ) are marginalised out by the Schur complement, so the result covers the
    other parameters, in order, at the cost of a small dense inverse however many frames."""
    m, n = J.shape
    var = float(residuals @ residuals) / max(1, m - n if dof is None else dof)
    A = (J.T @ J).tocsr() / var
    if prior is not None:
        A = A + scipy.sparse.diags(prior)
    lo, hi = frames
    keep = np.r_[0:lo, hi:n]
    S = A[keep][:, keep].toarray()
    if hi > lo:
        nf = (hi - lo) // 6
        ff = A[lo:hi, lo:hi].tocoo()
        blocks = np.zeros((nf, 6, 6))
        np.add.at(blocks, (ff.row // 6, ff.row % 6, ff.col % 6), ff.data)
        cf = A[keep][:, lo:hi].toarray().reshape(len(keep), nf, 6)
        T = np.einsum("kfi,fij->kfj", cf, np.linalg.inv(blocks))
        S -= T.reshape(len(keep), -1) @ cf.reshape(len(keep), -1).T
    d = np.sqrt(np.maximum(np.diag(S), 1e-300))
    inv = scipy.linalg.pinvh(S / np.outer(d, d))  # scaled for conditioning (px, mm and radians mix)
    return inv / np.outer(d, d)


def _intrinsics_std(p: _Problem, cov: np.ndarray, names: list[str]) -> dict[str, dict[str, float]]:
    """Per camera, σ of the intrinsics `names` (fy follows fx when the aspect is fixed)."""
    sd = np.sqrt(np.maximum(np.diag(cov), 0))
    out = {}
    for i, n in enumerate(p.names):
        base = 6 * len(p.moving) + i * p.ni  # the covariance leaves out the frames' poses
        s = {_INTR[k]: float(sd[base + j]) for j, k in enumerate(p.free_idx) if _INTR[k] in names}
        if p.fix_aspect and "fx" in s:
            K = p.cameras[n].K
            s["fy"] = s["fx"] * K[1, 1] / K[0, 0]
        out[n] = s
    return out


def pair_uncertainty(rig: RigResult, a: str, b: str) -> tuple[float, float]:
    """σ of a pair's baseline (mm) and of its relative rotation (deg, RMS over the three axes), by
    propagating the joint solve's covariance through x_b = R x_a + T."""
    p, x, cov = rig.problem, rig.x, rig.covariance
    if p is None or cov is None:
        return float("nan"), float("nan")
    cols = [6 * p.moving.index(c) + np.arange(6) for c in (a, b) if c in p.moving]
    if not cols:
        return 0.0, 0.0
    cols = np.concatenate(cols)

    def relation(xv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Rc, tc, *_ = p.unpack(xv)
        ia, ib = p.names.index(a), p.names.index(b)
        R = Rc[ib] @ Rc[ia].T
        return R, tc[ib] - R @ tc[ia]

    R0, T0 = relation(x)
    G = np.zeros((4, len(cols)))
    for k, c in enumerate(cols):
        h = 1e-6 * max(1.0, abs(x[c]))
        xs = x.copy()
        xs[c] += h
        R, T = relation(xs)
        G[0, k] = (np.linalg.norm(T) - np.linalg.norm(T0)) / h
        G[1:, k] = matrix_to_rodrigues(R @ R0.T) / h
    C = G @ cov[np.ix_(cols, cols)] @ G.T
    return float(np.sqrt(max(C[0, 0], 0.0))), float(np.degrees(np.sqrt(max(np.trace(C[1:, 1:]), 0.0))))


def bundle_adjust(cameras: dict[str, Camera], observations: list[Observation], obj_mm: np.ndarray,
                  board_poses: dict[int, tuple[np.ndarray, np.ndarray]], *, reference: str,
                  options: CalibOptions | None = None, skew: bool = False,
                  active: np.ndarray | None = None) -> RigResult:
    """Robust joint refinement of cameras (extrinsics, optionally intrinsics) and board poses (world).

    The reference camera's extrinsics stay fixed (they define the world frame); soft-L1 loss with
    scale options.robust_scale_px; the Jacobian's sparsity (each view touches one camera and one
    frame) keeps it fast. The covariance of every parameter comes from the Jacobian at the solution.
    """
    opt = options or CalibOptions()
    free = _free_intrinsics(opt, skew) if opt.refine_intrinsics else []
    obs = [o for i, o in enumerate(observations) if active is None or active[i]]
    frames = sorted(board_poses)
    p = _problem(cameras, obs, obj_mm, frames, reference, [_INTR.index(k) for k in free], opt.fix_aspect)
    x0 = np.concatenate(
        [np.concatenate([matrix_to_rodrigues(cameras[n].R), cameras[n].t]) for n in p.moving]
        + [np.concatenate([matrix_to_rodrigues(board_poses[f][0]), board_poses[f][1]]) for f in frames]
        + [np.stack([_intr_vector(cameras[n]) for n in p.names])[:, p.free_idx].ravel()])
    sol = robust_lm(p.residuals, p.jacobian, x0, f_scale=opt.robust_scale_px, max_iter=40, ftol=1e-10,
                    xtol=1e-10)
    return _rig_result(p, sol.x, sol.fun, observations, active, reference, *_covariance(p, sol.x, sol.fun, opt))


def _covariance(p: _Problem, x: np.ndarray, r: np.ndarray, opt: CalibOptions,
                ) -> tuple[_Problem, np.ndarray, np.ndarray]:
    """The solve's covariance (problem, parameters, covariance); decentering held at zero enters as free
    with its prior σ (options.decentering_prior), so the principal point's σ allows for it."""
    held = [_INTR.index(k) for k in ("p1", "p2") if _INTR.index(k) not in p.free_idx]
    if not (held and p.ni and opt.decentering_prior > 0):
        return p, x, parameter_covariance(p.jacobian(x), r, frames=p.frame_cols)
    q = replace(p, free_idx=p.free_idx + held)
    xq = np.concatenate([x[:p.ext_cols], p.unpack(x)[4][:, q.free_idx].ravel()])
    prior = np.zeros(len(xq))
    prior[q.ext_cols:] = np.tile([0.0] * p.ni + [opt.decentering_prior ** -2] * len(held), len(p.names))
    return q, xq, parameter_covariance(q.jacobian(xq), r, prior, dof=len(r) - len(x), frames=q.frame_cols)


def _rig_result(p: _Problem, x: np.ndarray, r: np.ndarray, observations: list[Observation],
                active: np.ndarray | None, reference: str, q: _Problem, xq: np.ndarray, cov: np.ndarray,
                ) -> RigResult:
    """Cameras, per-observation and per-camera RMS of a solved problem p, and the uncertainties from the
    covariance `cov` of problem q at xq (p, or p with held terms under their priors)."""
    Rc, tc, Rf, tf, intr = p.unpack(x)
    sq = np.sum(r.reshape(-1, 2) ** 2, axis=1)
    n_obs = len(p.cam_i)
    obs_rms = np.sqrt(np.bincount(p.obs_i, sq, n_obs) / np.maximum(np.bincount(p.obs_i, None, n_obs), 1))
    out_cams, cam_rms = {}, {}
    for i, n in enumerate(p.names):
        fx, fy, cx, cy, s = intr[i, :5]
        src = p.cameras[n]
        out_cams[n] = Camera(n, [[fx, s, cx], [0, fy, cy], [0, 0, 1]], intr[i, 5:], Rc[i], tc[i], src.width,
                             src.height)
        sel = p.cam_i == i
        cam_rms[n] = float(np.sqrt(np.mean(obs_rms[sel] ** 2))) if sel.any() else float("nan")
    full_rms = np.full(len(observations), np.nan)
    full_rms[np.arange(len(observations)) if active is None else np.nonzero(active)[0]] = obs_rms
    poses = {f: (Rf[k], tf[k]) for k, f in enumerate(p.frames)}
    return RigResult(out_cams, reference, float(np.sqrt(np.mean(obs_rms ** 2))), cam_rms, full_rms,
                     observations, [], poses, _intrinsics_std(q, cov, [_INTR[k] for k in p.free_idx]), q, xq,
                     cov)


def components(cameras: list[str], pairs: list[tuple[str, str]]) -> list[list[str]]:
    """Connected groups of cameras under the stereo pairs (each group gets its own world frame)."""
    _, label = connected_components(_pair_graph(cameras, pairs), directed=False)
    return [[c for c, lab in zip(cameras, label) if lab == g] for g in dict.fromkeys(label)]


def _pair_graph(cameras: list[str], pairs: list[tuple[str, str]]) -> scipy.sparse.csr_matrix:
    """Adjacency matrix of the cameras (rig order) under the stereo pairs."""
    n = len(cameras)
    ij = np.array([(cameras.index(a), cameras.index(b)) for a, b in pairs if a in cameras and b in cameras],
                  int).reshape(-1, 2)
    return scipy.sparse.csr_matrix((np.ones(len(ij)), (ij[:, 0], ij[:, 1])), shape=(n, n))


def reference_camera(group: list[str], pairs: list[tuple[str, str]]) -> str:
    """The camera in most pairs (first in rig order on ties): the world origin of its group."""
    deg = [sum(c in p for p in pairs) for c in group]
    return group[int(np.argmax(deg))]


def chain_extrinsics(group: list[str], reference: str, pair_results: dict[tuple[str, str], PairResult],
                     ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World -> camera (R, t) of each camera of a group by walking the pairs out from the reference
    (breadth first, so each camera is reached by the fewest pairs)."""
    order, parent = breadth_first_order(_pair_graph(group, list(pair_results)), group.index(reference),
                                        directed=False)
    ext = {reference: (np.eye(3), np.zeros(3))}
    for k in order[1:]:
        n, c = group[parent[k]], group[k]
        Rn, tn = ext[n]
        if (n, c) in pair_results:
            p = pair_results[(n, c)]
            ext[c] = (p.R @ Rn, p.R @ tn + p.T)
        else:
            p = pair_results[(c, n)]
            ext[c] = (p.R.T @ Rn, p.R.T @ (tn - p.T))
    return {c: ext[c] for c in group if c in ext}


def relabel_to_fit(obs: Observation, cam: Camera, pose_world: tuple[np.ndarray, np.ndarray],
                   obj_mm: np.ndarray, cols: int, rows: int) -> tuple[np.ndarray, float]:
    """The labelling of an observation's corners that best fits a board pose, and its RMS (px)."""
    X = obj_mm @ pose_world[0].T + pose_world[1]
    proj = cam.project(X)
    best, best_rms = obs.corners, np.inf
    for p in grid_symmetries(cols, rows):
        c = obs.corners[p]
        rms = float(np.sqrt(np.mean(np.sum((c - proj) ** 2, axis=1))))
        if rms < best_rms:
            best, best_rms = c, rms
    return best, best_rms


def pair_from_cameras(ca: Camera, cb: Camera) -> tuple[np.ndarray, np.ndarray]:
    """x_b = R x_a + T from two cameras' world extrinsics."""
    R = cb.R @ ca.R.T
    return R, cb.t - R @ ca.t


# -- the whole rig, from per-camera detections ------------------------------------------------------------

@dataclass
class RigSolution:
    """Everything one calibration produced: cameras in their group's world frame, pairs, verdicts."""

    cameras: dict[str, Camera]
    intrinsics: dict[str, IntrinsicsResult]
    pairs: dict[str, PairResult]
    rms_px: dict[str, float]
    views_used: dict[str, int]
    verdicts: dict[str, list[str | None]]      # per camera, per frame: None = used, else the reason
    view_rms_px: dict[str, np.ndarray]          # per camera, per frame (NaN when not in the final solve)
    references: dict[str, str] = field(default_factory=dict)  # camera -> its group's reference camera
    std: dict[str, dict[str, float]] = field(default_factory=dict)  # camera -> σ of each free intrinsic
    warnings: list[str] = field(default_factory=list)  # plain sentences: what is poorly pinned and why


def _noop(fraction: float, message: str) -> None:
    """Progress sink that ignores everything."""


@dataclass
class _RigState:
    """What solve_rig's steps share: the detections, the options and everything solved so far."""

    corners: dict[str, list[np.ndarray | None]]
    ids: dict[str, list[np.ndarray | None]]
    sizes: dict[str, tuple[int, int]]
    cols: int
    rows: int
    obj: np.ndarray
    opt: CalibOptions
    max_views: int
    progress: Callable[[float, str], None]
    verdicts: dict[str, list[str | None]]
    usable: dict[str, list[int]]
    intr: dict[str, IntrinsicsResult] = field(default_factory=dict)
    chosen: dict[str, list[int]] = field(default_factory=dict)
    pair_res: dict[tuple[str, str], PairResult] = field(default_factory=dict)
    pair_frames: dict[tuple[str, str], list[int]] = field(default_factory=dict)
    cameras: dict[str, Camera] = field(default_factory=dict)
    rms: dict[str, float] = field(default_factory=dict)
    std: dict[str, dict[str, float]] = field(default_factory=dict)
    references: dict[str, str] = field(default_factory=dict)
    view_rms: dict[str, np.ndarray] = field(default_factory=dict)
    used_frames: dict[str, set[int]] = field(default_factory=dict)

    @property
    def names(self) -> list[str]:
        """Cameras in rig order."""
        return list(self.corners)

    def desc(self, c: str, f: int) -> np.ndarray:
        """Coverage descriptor of camera c's view in frame f."""
        return view_descriptor(self.full_corners(c, f), self.cols, self.rows, *self.sizes[c])

    def full_corners(self, c: str, f: int) -> np.ndarray:
        """Every board point of a view in pixels: detected, or (partial views) mapped by the homography."""
        ids = self.ids[c][f]
        if ids is None:
            return self.corners[c][f]
        H, _ = cv2.findHomography(self.obj[ids, :2], np.asarray(self.corners[c][f], float).reshape(-1, 2))
        full = cv2.perspectiveTransform(self.obj[None, :, :2].astype(np.float64), H)
        return full.reshape(-1, 2)


def solve_rig(corners: dict[str, list[np.ndarray | None]], reasons: dict[str, list[str | None]],
              sizes: dict[str, tuple[int, int]], cols: int, rows: int, square_mm: float,
              pairs: list[tuple[str, str]], *, options: CalibOptions | None = None, max_views: int = 30,
              progress=_noop, ids: dict[str, list[np.ndarray | None]] | None = None) -> RigSolution:
    """Calibrate every camera, every pair and the joint rig from per-frame detections.

    `corners[cam][frame]` holds the N x 2 corners (None when not found) and `reasons[cam][frame]` the
    detection verdict (None = usable); frames are common (synchronised) indices across cameras. `ids`
    (ChArUco) gives, per view, which board points the corners are (None: the whole board in order).
    """
    obj = board_points(cols, rows, square_mm)
    names = list(corners)
    st = _RigState(corners, ids or {c: [None] * len(corners[c]) for c in names}, sizes, cols, rows, obj,
                   options or CalibOptions(), max_views, progress, {c: list(reasons[c]) for c in names},
                   {c: [f for f, r in enumerate(reasons[c]) if r is None and corners[c][f] is not None]
                    for c in names})
    st.view_rms = {c: np.full(len(st.verdicts[c]), np.nan) for c in names}
    st.used_frames = {c: set() for c in names}
    for k, c in enumerate(names):
        progress(0.05 + 0.35 * k / len(names), f"intrinsics {c}")
        _solve_intrinsics(st, c)
    for k, (a, b) in enumerate(pairs):
        progress(0.4 + 0.2 * k / max(1, len(pairs)), f"stereo {a}-{b}")
        _solve_pair(st, a, b)
    for gi, group in enumerate(components(names, pairs)):
        progress(0.6 + 0.35 * gi / len(names), f"rig refinement {', '.join(group)}")
        _refine_group(st, group, pairs)
    used_count = {}
    for c in names:
        for f in st.usable[c]:
            if st.verdicts[c][f] is None and f not in st.used_frames[c]:
                st.verdicts[c][f] = "unselected"
        used_count[c] = len(st.used_frames[c])
    progress(1.0, "calibrated")
    sol = RigSolution(st.cameras, st.intr, {f"{a}-{b}": p for (a, b), p in st.pair_res.items()}, st.rms,
                      used_count, st.verdicts, st.view_rms, st.references, st.std)
    sol.warnings = calibration_warnings(sol, {c: [st.full_corners(c, f) if st.ids[c][f] is None
                                                  else st.corners[c][f] for f in sorted(st.used_frames[c])]
                                              for c in names})
    return sol


def _views(st: _RigState, c: str, frames: list[int]) -> tuple[list[np.ndarray], list[np.ndarray | None]]:
    """Corners and point ids of camera c's views in `frames`."""
    return [st.corners[c][f] for f in frames], [st.ids[c][f] for f in frames]


def _solve_intrinsics(st: _RigState, c: str) -> None:
    """Step 1: intrinsics of one camera on a well-spread subset of its usable views."""
    frames = st.usable[c]
    if not frames:
        raise InputError(f"camera {c}: no usable board view", hint="see the per-view reasons; a wrong "
                         "inner-corner count is the usual cause when the board is never found")
    d = np.array([st.desc(c, f) for f in frames])
    pick = [frames[i] for i in select_spread(d, st.max_views)]
    views, ids = _views(st, c, pick)
    res = calibrate_intrinsics(views, st.obj, st.sizes[c], name=c, options=st.opt, ids=ids)
    st.chosen[c] = [pick[i] for i in res.used]
    for i in res.outliers:
        st.verdicts[c][pick[i]] = "outlier"
    st.intr[c] = res


def _solve_pair(st: _RigState, a: str, b: str) -> None:
    """Step 2: stereo extrinsics of one pair on well-spread simultaneous views."""
    bad = {f for f in range(len(st.verdicts[a])) if "outlier" in (st.verdicts[a][f], st.verdicts[b][f])}
    common = sorted((set(st.usable[a]) & set(st.usable[b])) - bad)
    pick = []
    if common:
        d = np.array([np.concatenate([st.desc(a, f), st.desc(b, f)]) for f in common])
        pick = [common[i] for i in select_spread(d, st.max_views)]
    (va, ia), (vb, ib) = _views(st, a, pick), _views(st, b, pick)
    p = calibrate_pair(va, vb, st.obj, st.intr[a].camera, st.intr[b].camera, cols=st.cols, rows=st.rows,
                       options=st.opt, ids_a=ia, ids_b=ib)
    st.pair_res[(a, b)] = p
    st.pair_frames[(a, b)] = [pick[i] for i in p.used]


def _refine_group(st: _RigState, group: list[str], pairs: list[tuple[str, str]]) -> None:
    """Step 3: the robust joint solve of one connected group, outlier views dropped and re-solved."""
    opt = st.opt
    ref = reference_camera(group, pairs)
    gp = {k: v for k, v in st.pair_res.items() if k[0] in group}
    ext = chain_extrinsics(group, ref, gp)
    seeds = {c: Camera(c, st.intr[c].camera.K, st.intr[c].camera.dist, ext[c][0], ext[c][1], *st.sizes[c])
             for c in group}
    frames = _rig_frames(group, st.chosen, st.pair_frames, st.max_views, st.desc)
    obs, poses = _seed_observations(st, group, frames, seeds)
    rig = bundle_adjust(seeds, obs, st.obj, poses, reference=ref, options=opt, skew=not opt.zero_skew)
    bad = rig.observation_rms_px > outlier_threshold(rig.observation_rms_px, opt)
    if bad.any():
        rig = bundle_adjust(rig.cameras, obs, st.obj, rig.board_poses, reference=ref, options=opt,
                            skew=not opt.zero_skew, active=~bad)
    for i, o in enumerate(obs):
        if bad[i]:
            st.verdicts[o.camera][o.frame] = "outlier"
        else:
            st.view_rms[o.camera][o.frame] = rig.observation_rms_px[i]
            st.used_frames[o.camera].add(o.frame)
    for c in group:
        st.cameras[c], st.rms[c], st.references[c] = rig.cameras[c], rig.camera_rms_px[c], ref
        st.std[c] = rig.intrinsics_std.get(c, {}) or st.intr[c].std
    for (a, b), p in gp.items():
        st.pair_res[(a, b)] = _refined_pair(st, rig, obs, bad, p)


def _refined_pair(st: _RigState, rig: RigResult, obs: list[Observation], bad: np.ndarray,
                  p: PairResult) -> PairResult:
    """A pair's relation, RMS and uncertainty from the joint solve."""
    a, b = p.a, p.b
    R, T = pair_from_cameras(rig.cameras[a], rig.cameras[b])
    E, F = fundamental_from(R, T, rig.cameras[a].K, rig.cameras[b].K)
    both = [i for i, o in enumerate(obs) if not bad[i] and o.camera in (a, b)
            and o.frame in st.used_frames[a] & st.used_frames[b]]
    prms = float(np.sqrt(np.mean(rig.observation_rms_px[both] ** 2))) if both else p.rms_px
    base_sd, rot_sd = pair_uncertainty(rig, a, b)
    return PairResult(a, b, R, T, E, F, prms, p.view_rms_px, p.used, p.outliers, base_sd, rot_sd)


def _rig_frames(group: list[str], chosen: dict[str, list[int]], pair_frames: dict[tuple[str, str], list[int]],
                max_views: int, desc) -> list[int]:
    """Frames for a group's bundle adjustment: a well-spread set of up to 2 x max_views frames seen by
    several cameras (they tie the rig together), plus up to max_views / 3 single-camera frames per camera
    (they keep each camera's coverage), so the solve stays small however long the footage."""
    shared = sorted(set().union(*[set(v) for k, v in pair_frames.items() if k[0] in group]))
    if len(shared) > 2 * max_views:
        d = np.array([np.concatenate([desc(c, f) if f in chosen[c] or any(f in v for k, v in pair_frames.items()
                                                                          if c in k) else np.zeros(5)
                                      for c in group]) for f in shared])
        shared = [shared[i] for i in select_spread(d, 2 * max_views)]
    out = set(shared)
    for c in group:
        own = [f for f in chosen[c] if f not in out]
        if len(own) > max_views // 3:
            own = [own[i] for i in select_spread(np.array([desc(c, f) for f in own]), max_views // 3)]
        out |= set(own)
    return sorted(out)


def _seed_observations(st: _RigState, group: list[str], frames: list[int], seeds: dict[str, Camera],
                       ) -> tuple[list[Observation], dict[int, tuple[np.ndarray, np.ndarray]]]:
    """Observations of the chosen frames (labels made consistent) and each frame's seeded world pose."""
    obs: list[Observation] = []
    poses: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for f in frames:
        seen = [c for c in group if f in st.usable[c] and st.verdicts[c][f] is None]
        if not seen:
            continue
        first, cam = seen[0], seeds[seen[0]]
        Rp, tp = _pnp(st.obj if st.ids[first][f] is None else st.obj[st.ids[first][f]], st.corners[first][f],
                      cam)
        pose = (cam.R.T @ Rp, cam.R.T @ (tp - cam.t))
        poses[f] = pose
        for c in seen:
            o = Observation(c, f, np.asarray(st.corners[c][f], float), st.ids[c][f])
            if c != first and o.ids is None:
                o.corners, _ = relabel_to_fit(o, seeds[c], pose, st.obj, st.cols, st.rows)
            obs.append(o)
    return obs, poses


def _pnp(obj_mm: np.ndarray, uv: np.ndarray, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
    """Board -> camera rotation and translation (mm) of one view by planar PnP."""
    _, r, t = cv2.solvePnP(obj_mm.astype(np.float64), np.asarray(uv, np.float64), cam.K, cam.dist,
                           flags=cv2.SOLVEPNP_IPPE)
    return rodrigues_to_matrix(np.asarray(r).ravel()), np.asarray(t, float).ravel()


# -- what the solve cannot pin down ------------------------------------------------------------------------

PRINCIPAL_POINT_WARN_PX = 1.0
BASELINE_WARN_MM = 1.0
_REGIONS = (("top-left corner", "top edge", "top-right corner"), ("left edge", "centre", "right edge"),
            ("bottom-left corner", "bottom edge", "bottom-right corner"))


def _region_counts(views: list[np.ndarray], width: int, height: int) -> np.ndarray:
    """Board points of the views per part of the image (3 x 3: rows top..bottom, columns left..right)."""
    pts = np.concatenate([np.asarray(v, float).reshape(-1, 2) for v in views]) if views else np.zeros((0, 2))
    ix = np.clip((pts[:, 0] * 3 // max(width, 1)).astype(int), 0, 2)
    iy = np.clip((pts[:, 1] * 3 // max(height, 1)).astype(int), 0, 2)
    return np.bincount(iy * 3 + ix, minlength=9).reshape(3, 3)


def coverage_gaps(views: list[np.ndarray], width: int, height: int, min_share: float = 0.02) -> list[str]:
    """Parts of the image (a 3 x 3 grid: corners, edges, centre) that hold under `min_share` of the
    board points of the views used, i.e. where the solve saw too little of the board."""
    counts = _region_counts(views, width, height)
    share = counts / max(1, counts.sum())
    return [_REGIONS[i][j] for i in range(3) for j in range(3) if share[i, j] < min_share]


def least_covered(views: list[np.ndarray], width: int, height: int) -> list[str]:
    """The corner or edge of the image (3 x 3 grid, centre left out) holding the fewest used board points."""
    counts = _region_counts(views, width, height).astype(float)
    counts[1, 1] = np.inf
    i, j = np.unravel_index(int(np.argmin(counts)), counts.shape)
    return [_REGIONS[i][j]]


def calibration_warnings(sol: RigSolution, used_views: dict[str, list[np.ndarray]]) -> list[str]:
    """Plain sentences for every principal point known worse than ±1 px and baseline worse than ±1 mm,
    naming the camera, its σ and where in the image board views are missing."""
    out = []
    for c, cam in sol.cameras.items():
        s = sol.std.get(c, {})
        sd = max(s.get("cx", 0.0), s.get("cy", 0.0))
        if sd > PRINCIPAL_POINT_WARN_PX:
            gaps = coverage_gaps(used_views.get(c, []), cam.width, cam.height) or \
                least_covered(used_views.get(c, []), cam.width, cam.height)
            where = f"add board views near the {', '.join(gaps)}, tilted"
            out.append(f"{c}'s principal point is known to ±{sd:.1f} px: {where}")
    for key, p in sol.pairs.items():
        if p.baseline_std_mm > BASELINE_WARN_MM:
            out.append(f"pair {key}'s baseline is known to ±{p.baseline_std_mm:.1f} mm: add frames where both "
                       "cameras see the board, tilted and at several distances")
    return out
