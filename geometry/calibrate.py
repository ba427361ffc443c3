"""Calibration solvers: intrinsics per camera, stereo per pair, and a joint bundle adjustment of the rig.

Conventions: x_cam = R X_world + t (mm); a pair a-b stores x_b = R x_a + T. Board poses map board points
into a camera (or the world). Intrinsics come from cv2.calibrateCamera with outlier views dropped and
re-solved; pairs from cv2.stereoCalibrate with intrinsics fixed; the rig from a robust (soft-L1) scipy
least-squares over every camera's extrinsics, every frame's board pose and, optionally, the intrinsics,
seeded by chaining the pairwise solutions. Everything is deterministic for the same input.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize._numdiff import approx_derivative, group_columns
from scipy.sparse import lil_matrix

from geometry.board import grid_symmetries, select_spread, tilt_deg
from geometry.camera import Camera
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


def check_not_degenerate(views: list[np.ndarray], obj_mm: np.ndarray, size: tuple[int, int],
                         min_tilt_deg: float, what: str = "") -> None:
    """InputError when every view is nearly fronto-parallel (the focal length is then unconstrained)."""
    tilts = [tilt_deg(v, obj_mm, size[0], size[1]) for v in views]
    if max(tilts, default=0.0) < min_tilt_deg:
        raise InputError(f"{what}degenerate calibration views: the board is nearly fronto-parallel in every "
                         f"view (largest tilt {max(tilts, default=0.0):.1f} deg), so the focal length is "
                         "unconstrained", hint=f"record views with the board tilted by {min_tilt_deg:.0f}-45 "
                         "deg about both of its axes")


def _per_view_rms(obj_mm: np.ndarray, views: list[np.ndarray], K: np.ndarray, dist: np.ndarray,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-view RMS (px) and board poses of every view under fixed intrinsics (solvePnP, refined)."""
    rms = np.full(len(views), np.nan)
    rv = np.zeros((len(views), 3))
    tv = np.zeros((len(views), 3))
    for i, v in enumerate(views):
        ok, r, t = cv2.solvePnP(obj_mm, v.astype(np.float64), K, dist, flags=cv2.SOLVEPNP_IPPE)
        if not ok:
            continue
        r, t = cv2.solvePnPRefineLM(obj_mm, v.astype(np.float64), K, dist, r, t)
        proj, _ = cv2.projectPoints(obj_mm, r, t, K, dist)
        rms[i] = np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - v) ** 2, axis=1)))
        rv[i], tv[i] = r.ravel(), t.ravel()
    return rms, rv, tv


def outlier_threshold(rms: np.ndarray, opt: CalibOptions) -> float:
    """RMS (px) above which a view is an outlier: far above the median of the solve."""
    med = float(np.nanmedian(rms))
    return max(opt.outlier_factor * med, med + opt.outlier_floor_px)


def calibrate_intrinsics(views: list[np.ndarray], obj_mm: np.ndarray, size: tuple[int, int], *,
                         name: str = "camera", options: CalibOptions | None = None) -> IntrinsicsResult:
    """Intrinsics and distortion of one camera from board views (N x 2 px each); outliers dropped, re-solved."""
    opt = options or CalibOptions()
    if len(views) < opt.min_views:
        raise InputError(f"camera {name}: too few usable board views ({len(views)}; at least {opt.min_views} "
                         "needed)", hint="record more frames with the whole board in view, sharp, at varied "
                         "positions and tilts")
    check_not_degenerate(views, obj_mm, size, opt.min_tilt_deg, f"camera {name}: ")
    obj = obj_mm.astype(np.float32)
    active = np.arange(len(views))
    outliers: list[int] = []
    for _ in range(opt.outlier_rounds + 1):
        K0 = np.array([[max(size), 0, size[0] / 2], [0, max(size), size[1] / 2], [0, 0, 1.0]])
        rms, K, dist, _, _, _, _, pve = cv2.calibrateCameraExtended(
            [obj] * len(active), [views[i].astype(np.float32) for i in active], tuple(size), K0,
            np.zeros(5), flags=_flags(opt),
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
    view_rms, rv, tv = _per_view_rms(obj_mm.astype(np.float64), views, cam.K, cam.dist)
    result = IntrinsicsResult(cam, float(rms), view_rms, active, sorted(outliers), rv, tv)
    if not opt.zero_skew:
        result = _refine_with_skew(result, views, obj_mm, opt)
    return result


def _refine_with_skew(res: IntrinsicsResult, views: list[np.ndarray], obj_mm: np.ndarray,
                      opt: CalibOptions) -> IntrinsicsResult:
    """Re-solve one camera's intrinsics with skew free (OpenCV keeps skew at zero)."""
    obs = [Observation(res.camera.name, int(i), views[i]) for i in res.used]
    poses = {int(i): (rodrigues_to_matrix(res.rvecs[i]), res.tvecs[i]) for i in res.used}
    cams = {res.camera.name: res.camera}
    ba = bundle_adjust(cams, obs, obj_mm, poses, reference=res.camera.name, options=opt, skew=True)
    cam = ba.cameras[res.camera.name]
    cam.R, cam.t = np.eye(3), np.zeros(3)
    view_rms, rv, tv = _per_view_rms(obj_mm.astype(np.float64), views, cam.K, cam.dist)
    return IntrinsicsResult(cam, ba.rms_px, view_rms, res.used, res.outliers, rv, tv)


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


def calibrate_pair(views_a: list[np.ndarray], views_b: list[np.ndarray], obj_mm: np.ndarray,
                   cam_a: Camera, cam_b: Camera, *, cols: int, rows: int,
                   options: CalibOptions | None = None) -> PairResult:
    """Stereo extrinsics of a pair from simultaneous views, intrinsics fixed; outlier views dropped."""
    opt = options or CalibOptions()
    a, b = cam_a.name, cam_b.name
    if len(views_a) == 0:
        raise InputError(f"pair {a}-{b}: the board is never seen whole by both cameras in the same frame",
                         hint="record the board where both cameras see it at once, or remove the pair")
    if len(views_a) < 3:
        raise InputError(f"pair {a}-{b}: only {len(views_a)} frames show the board to both cameras (at least "
                         "3 needed)", hint="record more frames with the board in both views")
    views_b, agree = align_orders(obj_mm, views_a, views_b, cam_a, cam_b, cols, rows)
    active = np.nonzero(agree)[0]
    outliers = [int(i) for i in np.nonzero(~agree)[0]]
    obj = obj_mm.astype(np.float32)
    for _ in range(opt.outlier_rounds + 1):
        rms, _, _, _, _, R, T, E, F, _, _, pve = cv2.stereoCalibrateExtended(
            [obj] * len(active), [views_a[i].astype(np.float32) for i in active],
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
    """Corners (N x 2 px) of the board seen by `camera` in common frame `frame`."""

    camera: str
    frame: int
    corners: np.ndarray


@dataclass
class RigResult:
    """Refined cameras (common world frame = the reference camera), per-observation RMS, overall RMS."""

    cameras: dict[str, Camera]
    reference: str
    rms_px: float
    camera_rms_px: dict[str, float]
    observation_rms_px: np.ndarray
    observations: list[Observation]
    outliers: list[int]
    board_poses: dict[int, tuple[np.ndarray, np.ndarray]]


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


def project_batch(obj_mm: np.ndarray, R_frame: np.ndarray, t_frame: np.ndarray, R_cam: np.ndarray,
                  t_cam: np.ndarray, intr: np.ndarray) -> np.ndarray:
    """Pixels (M x N x 2) of board points through M (frame pose, camera) combinations, vectorised."""
    X = np.einsum("mij,nj->mni", R_frame, obj_mm) + t_frame[:, None]
    Xc = np.einsum("mij,mnj->mni", R_cam, X) + t_cam[:, None]
    x, y = Xc[..., 0] / Xc[..., 2], Xc[..., 1] / Xc[..., 2]
    fx, fy, cx, cy, s, k1, k2, p1, p2, k3 = (intr[:, i:i + 1] for i in range(10))
    r2 = x * x + y * y
    rad = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    xd = x * rad + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * rad + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([fx * xd + s * yd + cx, fy * yd + cy], axis=-1)


def bundle_adjust(cameras: dict[str, Camera], observations: list[Observation], obj_mm: np.ndarray,
                  board_poses: dict[int, tuple[np.ndarray, np.ndarray]], *, reference: str,
                  options: CalibOptions | None = None, skew: bool = False,
                  active: np.ndarray | None = None) -> RigResult:
    """Robust joint refinement of cameras (extrinsics, optionally intrinsics) and board poses (world).

    The reference camera's extrinsics stay fixed (they define the world frame); soft-L1 loss with
    scale options.robust_scale_px; the Jacobian's sparsity (each view touches one camera and one
    frame) keeps it fast.
    """
    opt = options or CalibOptions()
    names = sorted(cameras)
    moving = [n for n in names if n != reference]
    frames = sorted(board_poses)
    free = _free_intrinsics(opt, skew) if opt.refine_intrinsics else []
    free_idx = [_INTR.index(k) for k in free]
    obs = [o for i, o in enumerate(observations) if active is None or active[i]]
    cam_i = np.array([names.index(o.camera) for o in obs])
    frm_i = np.array([frames.index(o.frame) for o in obs])
    uv = np.stack([o.corners for o in obs]).astype(float)
    n_pts = uv.shape[1]
    intr0 = np.stack([_intr_vector(cameras[n]) for n in names])
    nc, nf, ni = len(moving), len(frames), len(free_idx)

    x0 = np.concatenate(
        [np.concatenate([matrix_to_rodrigues(cameras[n].R), cameras[n].t]) for n in moving]
        + [np.concatenate([matrix_to_rodrigues(board_poses[f][0]), board_poses[f][1]]) for f in frames]
        + [intr0[:, free_idx].ravel()])

    def unpack(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        ce = x[: 6 * nc].reshape(nc, 6)
        fe = x[6 * nc: 6 * nc + 6 * nf].reshape(nf, 6)
        Rc = np.stack([cameras[n].R for n in names]).copy()
        tc = np.stack([cameras[n].t for n in names]).copy()
        for k, n in enumerate(moving):
            Rc[names.index(n)] = rodrigues_to_matrix(ce[k, :3])
            tc[names.index(n)] = ce[k, 3:]
        intr = intr0.copy()
        if ni:
            intr[:, free_idx] = x[6 * (nc + nf):].reshape(len(names), ni)
        if opt.fix_aspect:
            intr[:, 1] = intr[:, 0] * (intr0[:, 1] / intr0[:, 0])
        return Rc, tc, rodrigues_to_matrix(fe[:, :3]), fe[:, 3:], intr

    def residuals(x: np.ndarray) -> np.ndarray:
        Rc, tc, Rf, tf, intr = unpack(x)
        proj = project_batch(obj_mm, Rf[frm_i], tf[frm_i], Rc[cam_i], tc[cam_i], intr[cam_i])
        return (proj - uv).ravel()

    sparsity = lil_matrix((len(obs) * n_pts * 2, len(x0)), dtype=np.uint8)
    for m in range(len(obs)):
        rows = slice(m * n_pts * 2, (m + 1) * n_pts * 2)
        name = names[cam_i[m]]
        if name != reference:
            k = moving.index(name)
            sparsity[rows, 6 * k: 6 * k + 6] = 1
        sparsity[rows, 6 * nc + 6 * frm_i[m]: 6 * nc + 6 * frm_i[m] + 6] = 1
        if ni:
            base = 6 * (nc + nf) + cam_i[m] * ni
            sparsity[rows, base: base + ni] = 1
    sparse = sparsity.tocsc()
    groups = group_columns(sparse)

    def jacobian(x: np.ndarray):
        return approx_derivative(residuals, x, method="2-point", sparsity=(sparse, groups))

    sol = robust_lm(residuals, jacobian, x0, f_scale=opt.robust_scale_px, max_iter=40, ftol=1e-10, xtol=1e-10)
    Rc, tc, Rf, tf, intr = unpack(sol.x)
    res = sol.fun.reshape(len(obs), n_pts, 2)
    obs_rms = np.sqrt(np.mean(np.sum(res ** 2, axis=-1), axis=1))
    out_cams = {}
    cam_rms = {}
    for i, n in enumerate(names):
        fx, fy, cx, cy, s = intr[i, :5]
        K = np.array([[fx, s, cx], [0, fy, cy], [0, 0, 1]])
        src = cameras[n]
        out_cams[n] = Camera(n, K, intr[i, 5:], Rc[i], tc[i], src.width, src.height)
        sel = cam_i == i
        cam_rms[n] = float(np.sqrt(np.mean(obs_rms[sel] ** 2))) if sel.any() else float("nan")
    full_rms = np.full(len(observations), np.nan)
    idx = np.arange(len(observations)) if active is None else np.nonzero(active)[0]
    full_rms[idx] = obs_rms
    poses = {f: (Rf[k], tf[k]) for k, f in enumerate(frames)}
    return RigResult(out_cams, reference, float(np.sqrt(np.mean(obs_rms ** 2))), cam_rms, full_rms,
                     observations, [], poses)


def components(cameras: list[str], pairs: list[tuple[str, str]]) -> list[list[str]]:
    """Connected groups of cameras under the stereo pairs (each group gets its own world frame)."""
    seen: set[str] = set()
    out = []
    for c in cameras:
        if c in seen:
            continue
        group, queue = [], deque([c])
        seen.add(c)
        while queue:
            n = queue.popleft()
            group.append(n)
            for a, b in pairs:
                for x, y in ((a, b), (b, a)):
                    if x == n and y not in seen:
                        seen.add(y)
                        queue.append(y)
        out.append([x for x in cameras if x in group])
    return out


def reference_camera(group: list[str], pairs: list[tuple[str, str]]) -> str:
    """The camera in most pairs (first in rig order on ties): the world origin of its group."""
    deg = [sum(c in p for p in pairs) for c in group]
    return group[int(np.argmax(deg))]


def chain_extrinsics(group: list[str], reference: str, pair_results: dict[tuple[str, str], PairResult],
                     ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """World -> camera (R, t) of each camera of a group by walking the pairs out from the reference."""
    ext = {reference: (np.eye(3), np.zeros(3))}
    queue = deque([reference])
    while queue:
        n = queue.popleft()
        Rn, tn = ext[n]
        for (a, b), p in pair_results.items():
            if a == n and b not in ext:
                ext[b] = (p.R @ Rn, p.R @ tn + p.T)
                queue.append(b)
            elif b == n and a not in ext:
                Rinv = p.R.T
                ext[a] = (Rinv @ Rn, Rinv @ (tn - p.T))
                queue.append(a)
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


def _noop(fraction: float, message: str) -> None:
    """Progress sink that ignores everything."""


def solve_rig(corners: dict[str, list[np.ndarray | None]], reasons: dict[str, list[str | None]],
              sizes: dict[str, tuple[int, int]], cols: int, rows: int, square_mm: float,
              pairs: list[tuple[str, str]], *, options: CalibOptions | None = None, max_views: int = 30,
              progress=_noop) -> RigSolution:
    """Calibrate every camera, every pair and the joint rig from per-frame detections.

    `corners[cam][frame]` holds the N x 2 corners (None when not found) and `reasons[cam][frame]` the
    detection verdict (None = usable); frames are common (synchronised) indices across cameras.
    """
    from geometry.board import board_points, view_descriptor

    opt = options or CalibOptions()
    obj = board_points(cols, rows, square_mm)
    names = list(corners)
    verdicts = {c: list(reasons[c]) for c in names}
    usable = {c: [f for f, r in enumerate(reasons[c]) if r is None and corners[c][f] is not None] for c in names}

    def desc(c: str, f: int) -> np.ndarray:
        return view_descriptor(corners[c][f], cols, rows, *sizes[c])

    # 1. intrinsics on a well-spread subset of each camera's usable views
    intr: dict[str, IntrinsicsResult] = {}
    chosen: dict[str, list[int]] = {}
    for k, c in enumerate(names):
        progress(0.05 + 0.35 * k / len(names), f"intrinsics {c}")
        frames = usable[c]
        if not frames:
            raise InputError(f"camera {c}: no usable board view", hint="see the per-view reasons; a wrong "
                             "inner-corner count is the usual cause when the board is never found")
        d = np.array([desc(c, f) for f in frames])
        pick = [frames[i] for i in select_spread(d, max_views)]
        res = calibrate_intrinsics([corners[c][f] for f in pick], obj, sizes[c], name=c, options=opt)
        chosen[c] = [pick[i] for i in res.used]
        for i in res.outliers:
            verdicts[c][pick[i]] = "outlier"
        intr[c] = res

    # 2. stereo per pair on well-spread simultaneous views
    pair_res: dict[tuple[str, str], PairResult] = {}
    pair_frames: dict[tuple[str, str], list[int]] = {}
    for k, (a, b) in enumerate(pairs):
        progress(0.4 + 0.2 * k / max(1, len(pairs)), f"stereo {a}-{b}")
        common = sorted((set(usable[a]) & set(usable[b])) - {f for f in range(len(verdicts[a]))
                                                             if verdicts[a][f] == "outlier"
                                                             or verdicts[b][f] == "outlier"})
        pick = []
        if common:
            d = np.array([np.concatenate([desc(a, f), desc(b, f)]) for f in common])
            pick = [common[i] for i in select_spread(d, max_views)]
        p = calibrate_pair([corners[a][f] for f in pick], [corners[b][f] for f in pick], obj,
                           intr[a].camera, intr[b].camera, cols=cols, rows=rows, options=opt)
        pair_res[(a, b)] = p
        pair_frames[(a, b)] = [pick[i] for i in p.used]

    # 3. joint refinement per connected group
    cameras: dict[str, Camera] = {}
    rms: dict[str, float] = {}
    used_count: dict[str, int] = {}
    view_rms = {c: np.full(len(verdicts[c]), np.nan) for c in names}
    references: dict[str, str] = {}
    used_frames: dict[str, set[int]] = {c: set() for c in names}
    for gi, group in enumerate(components(names, pairs)):
        progress(0.6 + 0.35 * gi / len(names), f"rig refinement {', '.join(group)}")
        ref = reference_camera(group, pairs)
        gp = {k: v for k, v in pair_res.items() if k[0] in group}
        ext = chain_extrinsics(group, ref, gp)
        seeds = {c: Camera(c, intr[c].camera.K, intr[c].camera.dist, ext[c][0], ext[c][1], *sizes[c])
                 for c in group}
        frames = _rig_frames(group, chosen, pair_frames, max_views, desc)
        obs, poses = _seed_observations(group, frames, corners, verdicts, usable, seeds, obj, cols, rows)
        rig = bundle_adjust(seeds, obs, obj, poses, reference=ref, options=opt, skew=not opt.zero_skew)
        bad = rig.observation_rms_px > outlier_threshold(rig.observation_rms_px, opt)
        if bad.any():
            rig = bundle_adjust(rig.cameras, obs, obj, rig.board_poses, reference=ref, options=opt,
                                skew=not opt.zero_skew, active=~bad)
        for i, o in enumerate(obs):
            if bad[i]:
                verdicts[o.camera][o.frame] = "outlier"
            else:
                view_rms[o.camera][o.frame] = rig.observation_rms_px[i]
                used_frames[o.camera].add(o.frame)
        for c in group:
            cameras[c] = rig.cameras[c]
            rms[c] = rig.camera_rms_px[c]
            references[c] = ref
        for (a, b), p in gp.items():
            R, T = pair_from_cameras(rig.cameras[a], rig.cameras[b])
            E, F = fundamental_from(R, T, rig.cameras[a].K, rig.cameras[b].K)
            both = [i for i, o in enumerate(obs) if not bad[i] and o.camera in (a, b)
                    and o.frame in used_frames[a] & used_frames[b]]
            prms = float(np.sqrt(np.mean(rig.observation_rms_px[both] ** 2))) if both else p.rms_px
            pair_res[(a, b)] = PairResult(a, b, R, T, E, F, prms, p.view_rms_px, p.used, p.outliers)
    for c in names:
        for f in usable[c]:
            if verdicts[c][f] is None and f not in used_frames[c]:
                verdicts[c][f] = "unselected"
        used_count[c] = len(used_frames[c])
    progress(1.0, "calibrated")
    return RigSolution(cameras, intr, {f"{a}-{b}": p for (a, b), p in pair_res.items()}, rms, used_count,
                       verdicts, view_rms, references)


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


def _seed_observations(group: list[str], frames: list[int], corners: dict, verdicts: dict, usable: dict,
                       seeds: dict[str, Camera], obj: np.ndarray, cols: int, rows: int,
                       ) -> tuple[list[Observation], dict[int, tuple[np.ndarray, np.ndarray]]]:
    """Observations of the chosen frames (labels made consistent) and each frame's seeded world pose."""
    obs: list[Observation] = []
    poses: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for f in frames:
        seen = [c for c in group if f in usable[c] and verdicts[c][f] is None]
        if not seen:
            continue
        first = seen[0]
        cam = seeds[first]
        ok, r, t = cv2.solvePnP(obj, corners[first][f].astype(np.float64), cam.K, cam.dist,
                                flags=cv2.SOLVEPNP_IPPE)
        Rp = rodrigues_to_matrix(np.asarray(r).ravel())
        tp = np.asarray(t, float).ravel()
        pose = (cam.R.T @ Rp, cam.R.T @ (tp - cam.t))
        poses[f] = pose
        for c in seen:
            o = Observation(c, f, np.asarray(corners[c][f], float))
            if c != first:
                o.corners, _ = relabel_to_fit(o, seeds[c], pose, obj, cols, rows)
            obs.append(o)
    return obs, poses
