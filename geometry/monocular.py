"""Head pose from one camera: a 3-D face model (geometry.face_model) fitted to one view's 2-D landmarks.

Per frame the rigid pose (R, t: head frame -> camera, mm) and the model's whitened shape coefficients c are
found by minimising a robust reprojection error:

    sum_m  conf_m h_m |f (pi(R (ref_m + B_m c) + t) - x_m)|^2 / v_m   +   |c|^2,

x_m the undistorted normalised landmark, pi the pinhole division, f the focal length (so residuals are px),
h_m a Huber weight and v_m = noise_px^2 + (f / z_m)^2 spread_m^2 the point's variance: the tracker's noise
plus the part of the face's deformation the model cannot explain, seen from depth z_m. The noise is estimated
from the residuals unless given. OpenCV's SQPnP on the least-deforming half of the points starts each frame;
Gauss-Newton, batched over all frames at once, refines the pose alone, then pose and shape together.

Each frame's covariance is the inverse of the Gauss-Newton normal matrix (scaled by the frame's own residual
variance where that is larger than typical), carried to the Euler angles (nod about x, yaw about y, roll about
z, degrees, R = Z.Y.X: thesis Eq. 3.21, geometry.rotations) by their derivative. A constant-velocity
Rauch-Tung-Striebel smoother then runs along time over the six pose values with those variances (its process
noise set so that it passes head motion up to `smoothing_hz`), giving the smoothed pose and its sigma.

Status per frame: failed (too few points, no solution, behind the camera, or a reprojection error over 3 x
`uncertain_reproj` x the sequence's median: pose NaN), uncertain (a rotation sigma over `uncertain_sigma_deg`,
or a reprojection error over `uncertain_reproj` x the median), ok.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from geometry.camera import Camera
from geometry.errors import InputError
from geometry.face_model import FaceModel
from geometry.rotations import euler_to_matrix, matrix_to_euler

STATUS_NAMES = ("ok", "uncertain", "failed")
OK, UNCERTAIN, FAILED = 0, 1, 2


@dataclass
class MonoSettings:
    """Fit settings: smoothing cut-off (0 = off), joint shape fit, Gauss-Newton iterations (pose-only, then
    joint), Huber threshold (in sigmas), the tracker's noise (None: estimated), minimum points and confidence,
    and the status thresholds."""

    smoothing_hz: float = 6.0
    shape: bool = True
    pose_iterations: int = 2
    joint_iterations: int = 3
    huber_k: float = 2.5
    noise_px: float | None = None
    min_points: int = 6
    min_confidence: float = 0.05
    uncertain_sigma_deg: float = 3.0
    uncertain_reproj: float = 3.0  # x the sequence's median reprojection error (failed: 3x that)


@dataclass
class MonoPose:
    """A monocular fit of T frames: rotation_matrix (T,3,3) head -> camera; angles_deg (T,3) nod, yaw, roll;
    translation_mm (T,3) where the model's centroid is in the camera frame; rotation_sigma_deg and
    translation_sigma_mm (T,3); coefficients (T,K) whitened shape; reproj_err_px (T,) RMS over the points;
    status (T,) 0 ok / 1 uncertain / 2 failed; raw_angles_deg (T,3) before smoothing; noise_px the
    tracker noise used; points (T,) how many points each frame used."""

    rotation_matrix: np.ndarray
    angles_deg: np.ndarray
    translation_mm: np.ndarray
    rotation_sigma_deg: np.ndarray
    translation_sigma_mm: np.ndarray
    coefficients: np.ndarray
    reproj_err_px: np.ndarray
    status: np.ndarray
    raw_angles_deg: np.ndarray
    noise_px: float
    points: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def valid(self) -> np.ndarray:
        """(T,) frames with a pose (ok or uncertain)."""
        return self.status != FAILED

    def summary(self) -> dict:
        """JSON-ready numbers: reprojection error, sigma per axis (mean, p95), share of frames per status."""
        v = self.valid
        e = self.reproj_err_px[v]
        s = self.rotation_sigma_deg[v]
        T = max(len(self.status), 1)
        axes = ("nod", "yaw", "roll")
        return {
            "frames": int(len(self.status)),
            "share_ok": float(np.mean(self.status == OK)) if len(self.status) else 0.0,
            "share_uncertain": float(np.sum(self.status == UNCERTAIN) / T),
            "share_failed": float(np.sum(self.status == FAILED) / T),
            "reproj_err_px_mean": float(e.mean()) if e.size else None,
            "reproj_err_px_p95": float(np.percentile(e, 95)) if e.size else None,
            "noise_px": float(self.noise_px),
            "sigma_deg_mean": {a: float(s[:, i].mean()) if s.size else None for i, a in enumerate(axes)},
            "sigma_deg_p95": {a: float(np.percentile(s[:, i], 95)) if s.size else None for i, a in enumerate(axes)},
            **self.info,
        }


# -- inputs ----------------------------------------------------------------------------------------------------
def _inputs(uv_px: np.ndarray, confidence: np.ndarray | None, camera: Camera, model: FaceModel,
            min_confidence: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(undistorted normalised points (T,M,2), weights (T,M) 0 where missing, focal (2,) px)."""
    uv = np.asarray(uv_px, float)
    if uv.ndim == 2:
        uv = uv[None]
    if uv.ndim != 3 or uv.shape[-1] != 2:
        raise InputError(f"landmarks must be T x M x 2 pixels, got shape {uv.shape}")
    if uv.shape[1] != model.n_points:
        raise InputError(f"landmarks have {uv.shape[1]} points but the face model has {model.n_points}",
                         hint="use a model of the same markup (--model or --markup)")
    w = np.ones(uv.shape[:2]) if confidence is None else np.clip(np.asarray(confidence, float), 0.0, 1.0)
    if w.shape != uv.shape[:2]:
        w = np.broadcast_to(w.reshape(w.shape + (1,) * (2 - w.ndim)), uv.shape[:2]).astype(float)
    ok = np.isfinite(uv).all(-1) & np.isfinite(w) & (w >= min_confidence)
    xn = camera.undistort_points(np.where(ok[..., None], uv, 0.0))
    return np.where(ok[..., None], xn, 0.0), np.where(ok, w, 0.0), np.array([camera.K[0, 0], camera.K[1, 1]])


# -- start: SQPnP on the stillest points ------------------------------------------------------------------------
def initial_pose(xn: np.ndarray, w: np.ndarray, model: FaceModel, min_points: int = 6
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per frame cv2.solvePnP (SQPnP) of the model's reference on the least-deforming half of the seen points
    (all seen points when that half is too small) -> (rvec (T,3), t (T,3) mm, solved (T,))."""
    T, M = w.shape
    order = model.stable_order()
    rank = np.empty(M, int)
    rank[order] = np.arange(M)
    half = rank < max(M // 2, min_points)
    obj = model.reference_mm
    rv, tv, solved = np.zeros((T, 3)), np.zeros((T, 3)), np.zeros(T, bool)
    K = np.eye(3)
    seen_all = w > 0
    for i in range(T):
        seen = seen_all[i]
        if seen.sum() < min_points:
            continue
        use = seen & half
        if use.sum() < min_points:
            use = seen
        ok, r, t = cv2.solvePnP(obj[use], xn[i, use], K, None, flags=cv2.SOLVEPNP_SQPNP)
        if ok and t[2, 0] > 0:
            rv[i], tv[i], solved[i] = r[:, 0], t[:, 0], True
    return rv, tv, solved


# -- Gauss-Newton, batched over frames ---------------------------------------------------------------------------
@dataclass
class _State:
    R: np.ndarray  # (T,3,3)
    t: np.ndarray  # (T,3)
    c: np.ndarray  # (T,K)


def _residuals(st: _State, xn: np.ndarray, model: FaceModel, f: np.ndarray, shape: bool
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(residuals (T,M,2) px, rotated model points Y (T,M,3), camera points X (T,M,3), model shapes S)."""
    S = model.shape(st.c) if shape and model.n_components else np.broadcast_to(model.reference_mm, xn.shape[:2] + (3,))
    Y = S @ np.swapaxes(st.R, -1, -2)
    X = Y + st.t[:, None, :]
    z = X[..., 2]
    zs = np.where(z > 1e-6, z, 1e-6)
    r = (X[..., :2] / zs[..., None] - xn) * f
    return r, Y, X, S


def _jacobian(st: _State, Y: np.ndarray, X: np.ndarray, model: FaceModel, f: np.ndarray, shape: bool) -> np.ndarray:
    """d residual / d (rotation increment, translation, coefficients): (T, M, 2, P) px per rad / mm / unit."""
    z = np.where(X[..., 2] > 1e-6, X[..., 2], 1e-6)
    iz = 1.0 / z
    pu, pv = X[..., 0] * iz, X[..., 1] * iz
    fu, fv = f[0] * iz, f[1] * iz
    Yx, Yy, Yz = Y[..., 0], Y[..., 1], Y[..., 2]
    K = model.n_components if shape else 0
    T, M = iz.shape
    J = np.empty((T, M, 2, 6 + K))
    ju, jv = J[:, :, 0], J[:, :, 1]
    ju[..., 0] = -fu * pu * Yy
    ju[..., 1] = fu * (Yz + pu * Yx)
    ju[..., 2] = -fu * Yy
    ju[..., 3] = fu
    ju[..., 4] = 0.0
    ju[..., 5] = -fu * pu
    jv[..., 0] = -fv * (Yz + pv * Yy)
    jv[..., 1] = fv * pv * Yx
    jv[..., 2] = fv * Yx
    jv[..., 3] = 0.0
    jv[..., 4] = fv
    jv[..., 5] = -fv * pv
    if K:
        # the rotated basis R B (x, y, z rows) of every frame from one matrix product: (M K, 3) x (3, 3 T)
        G = (model.basis_mkc.reshape(M * K, 3) @ st.R.reshape(T * 3, 3).T).reshape(M, K, T, 3)
        G = np.moveaxis(G, 2, 0)  # (T, M, K, 3) view
        ju[..., 6:] = fu[..., None] * (G[..., 0] - pu[..., None] * G[..., 2])
        jv[..., 6:] = fv[..., None] * (G[..., 1] - pv[..., None] * G[..., 2])
    return J


def _weights(r: np.ndarray, X: np.ndarray, w: np.ndarray, spread_mm: np.ndarray, f: np.ndarray, noise_px: float,
             huber_k: float) -> tuple[np.ndarray, np.ndarray]:
    """(IRLS weights (T,M): confidence x Huber / variance; variances (T,M) px^2)."""
    z = np.where(X[..., 2] > 1e-6, X[..., 2], 1e-6)
    g = f.mean() / z
    var = noise_px ** 2 + (g * spread_mm) ** 2
    e = np.sqrt((r * r).sum(-1) / (2 * var))
    h = np.where(e > huber_k, huber_k / np.maximum(e, 1e-12), 1.0)
    return w * h / var, var


def _normal(J: np.ndarray, r: np.ndarray, W: np.ndarray, st: _State, n_pose: int
            ) -> tuple[np.ndarray, np.ndarray]:
    """(normal matrix (T,P,P), gradient (T,P)) with the unit-normal prior on the shape coefficients."""
    T, M, _, P = J.shape
    sw = np.sqrt(W)[..., None, None]
    Jw = (J * sw).reshape(T, 2 * M, P)
    rw = (r * sw[..., 0]).reshape(T, 2 * M)
    A = np.swapaxes(Jw, 1, 2) @ Jw
    g = (np.swapaxes(Jw, 1, 2) @ rw[..., None])[..., 0]
    if P > n_pose:
        idx = np.arange(n_pose, P)
        A[:, idx, idx] += 1.0
        g[:, n_pose:] += st.c
    return A, g


def _step(st: _State, d: np.ndarray, shape: bool) -> _State:
    """Apply increments (T,P): rotation on the left (camera frame), translation, coefficients."""
    dR = Rotation.from_rotvec(d[:, :3]).as_matrix()
    c = st.c + d[:, 6:] if shape and d.shape[1] > 6 else st.c
    return _State(dR @ st.R, st.t + d[:, 3:6], c)


def gauss_newton(st: _State, xn: np.ndarray, w: np.ndarray, model: FaceModel, f: np.ndarray, noise_px: float,
                 huber_k: float, iterations: int, shape: bool, final: bool = True
                 ) -> tuple[_State, np.ndarray | None, np.ndarray, np.ndarray]:
    """Iterate IRLS Gauss-Newton on all frames; -> (state, normal matrix at the solution (None unless
    `final`: it is for the covariance), residuals px, variances px^2 at the solution)."""
    use_shape = shape and model.n_components > 0
    for _ in range(iterations):
        r, Y, X, _ = _residuals(st, xn, model, f, use_shape)
        W, _ = _weights(r, X, w, model.spread(use_shape), f, noise_px, huber_k)
        J = _jacobian(st, Y, X, model, f, use_shape)
        A, g = _normal(J, r, W, st, 6)
        n = A.shape[1]
        A[:, np.arange(n), np.arange(n)] *= 1.0 + 1e-9
        A[:, np.arange(n), np.arange(n)] += 1e-12
        try:
            d = -np.linalg.solve(A, g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            d = -np.stack([np.linalg.lstsq(a, b, rcond=None)[0] for a, b in zip(A, g)])
        d = np.where(np.isfinite(d), d, 0.0)
        st = _step(st, d, use_shape)
    r, Y, X, _ = _residuals(st, xn, model, f, use_shape)
    W, var = _weights(r, X, w, model.spread(use_shape), f, noise_px, huber_k)
    A = None
    if final:
        A, _ = _normal(_jacobian(st, Y, X, model, f, use_shape), r, W, st, 6)
    return st, A, r, var


def estimate_noise_px(r: np.ndarray, X: np.ndarray, w: np.ndarray, spread_mm: np.ndarray, f: np.ndarray,
                      n_params: int) -> float:
    """The tracker's noise (px per coordinate): the value at which the frames' median residual variance
    factor (chi^2 over its degrees of freedom, with the model's own spread in each point's variance) is one."""
    z = np.where(X[..., 2] > 1e-6, X[..., 2], 1e-6)
    g2 = (f.mean() / z * spread_mm) ** 2
    seen = w > 0
    n = seen.sum(1)
    good = n >= max(n_params // 2 + 3, 4)
    if not good.any():
        return 1.0
    r2 = np.where(seen, (r * r).sum(-1), 0.0)[good]
    g2, seen, dof = g2[good], seen[good], np.maximum(2 * n[good] - n_params, 1)
    cap = 25.0  # a point's chi^2 counts at most this much (outliers do not inflate the noise)

    def factor(sigma: float) -> float:
        e2 = np.minimum(r2 / (sigma ** 2 + g2), cap)
        return float(np.median(np.where(seen, e2, 0.0).sum(1) / dof))

    lo, hi = np.log(0.02), np.log(50.0)
    if factor(np.exp(lo)) <= 1.0:
        return float(np.exp(lo))
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if factor(np.exp(mid)) > 1.0 else (lo, mid)
    return float(np.exp(0.5 * (lo + hi)))


# -- covariance --------------------------------------------------------------------------------------------------
def _euler_jacobian(R: np.ndarray, angles_deg: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    """d Euler (deg) / d left rotation increment (rad): (T,3,3), numerically."""
    cols = []
    for i in range(3):
        v = np.zeros((len(R), 3))
        v[:, i] = eps
        Ri = Rotation.from_rotvec(v).as_matrix() @ R
        d = matrix_to_euler(Ri) - angles_deg
        cols.append((d + 180.0) % 360.0 - 180.0)
    return np.stack(cols, -1) / eps


def pose_covariance(A: np.ndarray, r: np.ndarray, var: np.ndarray, w: np.ndarray, n_params: int) -> np.ndarray:
    """Covariance (T,6,6) of (rotation increment rad, translation mm): the inverse normal matrix, scaled by the
    frame's residual variance factor where that exceeds one (misfit the noise model does not explain)."""
    seen = w > 0
    n = 2 * seen.sum(1)
    chi2 = np.where(seen, (r * r).sum(-1) / var, 0.0).sum(1)
    s2 = np.maximum(chi2 / np.maximum(n - n_params, 1), 1.0)
    try:
        inv = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        inv = np.linalg.pinv(A)
    return inv[:, :6, :6] * s2[:, None, None]


# -- temporal smoothing ------------------------------------------------------------------------------------------
def _cv_filter(z: np.ndarray, r: np.ndarray, ok: np.ndarray, q: np.ndarray, dt: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """Constant-velocity Kalman filter and RTS smoother along axis 0 of z (L, N) (observation variances r,
    mask ok, process noise densities q (N,)), the 2 x 2 algebra written out so all N series run at once ->
    (smoothed values, smoothed variances) (L, N)."""
    L, N = z.shape
    q00, q01, q11 = q * dt ** 3 / 3, q * dt ** 2 / 2, q * dt
    x0, x1 = np.zeros(N), np.zeros(N)
    p00, p01, p11 = np.full(N, 1e8), np.zeros(N), np.full(N, 1e8)
    keep = np.zeros((10, L, N))  # predicted x0 x1 p00 p01 p11, filtered x0 x1 p00 p01 p11
    for k in range(L):
        if k:
            x0 = x0 + dt * x1
            p00, p01, p11 = p00 + 2 * dt * p01 + dt * dt * p11 + q00, p01 + dt * p11 + q01, p11 + q11
        keep[0:5, k] = x0, x1, p00, p01, p11
        m = ok[k]
        s = p00 + r[k]
        k0, k1 = np.where(m, p00 / s, 0.0), np.where(m, p01 / s, 0.0)
        y = np.where(m, z[k] - x0, 0.0)
        x0, x1 = x0 + k0 * y, x1 + k1 * y
        p00, p01, p11 = p00 - k0 * p00, p01 - k0 * p01, p11 - k1 * p01
        keep[5:10, k] = x0, x1, p00, p01, p11
    xs0, xs1 = np.empty((L, N)), np.empty((L, N))
    v = np.empty((L, N))
    a0, a1, s00, s01, s11 = keep[5:10, L - 1]
    xs0[-1], xs1[-1], v[-1] = a0, a1, s00
    for k in range(L - 2, -1, -1):
        f0, f1, f00, f01, f11 = keep[5:10, k]
        b0, b1, b00, b01, b11 = keep[0:5, k + 1]
        det = b00 * b11 - b01 * b01
        g00, g01 = f00 + dt * f01, f01  # Pf F^T
        g10, g11 = f01 + dt * f11, f11
        c00, c01 = (g00 * b11 - g01 * b01) / det, (g01 * b00 - g00 * b01) / det  # C = Pf F^T Pp^-1
        c10, c11 = (g10 * b11 - g11 * b01) / det, (g11 * b00 - g10 * b01) / det
        e0, e1 = a0 - b0, a1 - b1
        a0, a1 = f0 + c00 * e0 + c01 * e1, f1 + c10 * e0 + c11 * e1
        d00, d01, d11 = s00 - b00, s01 - b01, s11 - b11
        t00, t01 = c00 * d00 + c01 * d01, c00 * d01 + c01 * d11  # C D
        t10, t11 = c10 * d00 + c11 * d01, c10 * d01 + c11 * d11
        s00 = f00 + t00 * c00 + t01 * c01
        s01 = f01 + t00 * c10 + t01 * c11
        s11 = f11 + t10 * c10 + t11 * c11
        xs0[k], xs1[k], v[k] = a0, a1, s00
    return xs0, v


def rts_smooth(z: np.ndarray, var: np.ndarray, fps: float, cutoff_hz: float, chunk: int = 64
               ) -> tuple[np.ndarray, np.ndarray]:
    """Constant-velocity Rauch-Tung-Striebel smoother of independent series z (T, D) with observation variances
    var (T, D) (NaN: missing); process noise q = median(var) dt (2 pi cutoff)^4, the spline smoother whose gain
    halves near `cutoff_hz`. -> (smoothed values, their variances). Time is cut into chunks of `chunk` frames
    smoothed side by side, each with a margin of several smoother time constants on both sides (what lies
    beyond has no measurable influence), so the Python loop is short whatever T is."""
    z = np.asarray(z, float)
    T, D = z.shape
    dt = 1.0 / fps
    ok = np.isfinite(z) & np.isfinite(var) & (var > 0)
    if not ok.any():
        return z.copy(), np.full_like(z, np.nan)
    rmed = np.array([np.median(var[ok[:, d], d]) if ok[:, d].any() else 1.0 for d in range(D)])
    q = rmed * dt * (2 * np.pi * cutoff_hz) ** 4
    tau = fps / (2 * np.pi * cutoff_hz)
    margin = int(min(max(32, np.ceil(20 * tau)), T))
    n = int(np.ceil(T / chunk))
    idx = np.arange(n)[:, None] * chunk + np.arange(-margin, chunk + margin)[None, :]  # (n, W)
    inside = (idx >= 0) & (idx < T)
    idc = np.clip(idx, 0, T - 1)
    zz = np.where(inside[..., None] & ok[idc], z[idc], 0.0)  # (n, W, D)
    rr = np.where(inside[..., None] & ok[idc], var[idc], 1.0)
    mm = inside[..., None] & ok[idc]
    W = idx.shape[1]
    flat = lambda a: np.moveaxis(a, 1, 0).reshape(W, n * D)  # noqa: E731
    xs, vs = _cv_filter(flat(zz), flat(rr), flat(mm), np.tile(q, n), dt)
    xs = np.moveaxis(xs.reshape(W, n, D), 0, 1)[:, margin:margin + chunk].reshape(-1, D)[:T]
    vs = np.moveaxis(vs.reshape(W, n, D), 0, 1)[:, margin:margin + chunk].reshape(-1, D)[:T]
    return xs, vs


# -- the fit -----------------------------------------------------------------------------------------------------
BLOCK_FRAMES = 2000  # frames fitted together: the batched Jacobians stay ~60 MB at 120 points


def _fit_block(xn: np.ndarray, w: np.ndarray, f: np.ndarray, model: FaceModel, s: MonoSettings, K: int
               ) -> tuple[_State, np.ndarray, np.ndarray, np.ndarray, float]:
    """Start, Gauss-Newton (pose, then pose and shape; the noise estimated in between) and covariance of one
    block of frames -> (state, covariance (T,6,6), RMS reprojection (T,) px, solved (T,), noise px)."""
    T = len(xn)
    rv, tv, solved = initial_pose(xn, w, model, s.min_points)
    st = _State(Rotation.from_rotvec(rv).as_matrix(), tv, np.zeros((T, model.n_components)))
    noise = 1.0 if s.noise_px is None else float(s.noise_px)
    st, _, r, _ = gauss_newton(st, xn, w, model, f, noise, s.huber_k, s.pose_iterations, False, final=False)
    st, _, r, _ = gauss_newton(st, xn, w, model, f, noise, s.huber_k, max(s.joint_iterations - 1, 0), K > 0,
                               final=False)
    if s.noise_px is None:  # the noise from the residuals of the full model, then one more step with it
        _, _, X, _ = _residuals(st, xn, model, f, K > 0)
        noise = estimate_noise_px(r[solved], X[solved], w[solved], model.spread(K > 0), f, 6 + K)
    st, A, r, var = gauss_newton(st, xn, w, model, f, noise, s.huber_k, 1, K > 0)
    cov = pose_covariance(A, r, var, w, 6 + K)
    seen = w > 0
    rms = np.sqrt(np.where(seen, (r * r).sum(-1), 0.0).sum(1) / np.maximum(seen.sum(1), 1))
    return st, cov, rms, solved, noise


def fit(uv_px: np.ndarray, camera: Camera, model: FaceModel, confidence: np.ndarray | None = None,
        fps: float = 25.0, settings: MonoSettings | None = None) -> MonoPose:
    """Monocular head pose of landmarks uv_px (T, M, 2) px (NaN: missing) seen by `camera` (see module doc).
    Frames are fitted in blocks of BLOCK_FRAMES (each with its own noise estimate), then smoothed together."""
    s = settings or MonoSettings()
    if s.shape and model.identity_mm is not None and len(model.identity_mm):
        model = personalise(uv_px, camera, model, confidence, s)
    xn, w, f = _inputs(uv_px, confidence, camera, model, s.min_confidence)
    T = len(xn)
    K = model.n_components if s.shape else 0
    parts = [_fit_block(xn[i:i + BLOCK_FRAMES], w[i:i + BLOCK_FRAMES], f, model, s, K)
             for i in range(0, T, BLOCK_FRAMES)] or [_fit_block(xn, w, f, model, s, K)]
    st = _State(np.concatenate([p[0].R for p in parts]), np.concatenate([p[0].t for p in parts]),
                np.concatenate([p[0].c for p in parts]))
    cov, rms, solved = (np.concatenate([p[k] for p in parts]) for k in (1, 2, 3))
    noise = float(np.median([p[4] for p in parts]))
    n_pts = (w > 0).sum(1)
    finite = np.isfinite(st.R).all((1, 2)) & np.isfinite(st.t).all(1) & np.isfinite(cov).all((1, 2))
    typical = float(np.median(rms[solved])) if solved.any() else 1.0
    ratio = rms / max(typical, 1e-6)  # a frame's misfit against the sequence's typical one
    failed = (~solved) | (n_pts < s.min_points) | (~finite) | (st.t[:, 2] <= 0) | (ratio > 3 * s.uncertain_reproj)
    ang = matrix_to_euler(np.where(failed[:, None, None], np.eye(3), st.R))
    G = _euler_jacobian(np.where(failed[:, None, None], np.eye(3), st.R), ang)
    cov_e = G @ cov[:, :3, :3] @ np.swapaxes(G, -1, -2)
    var6 = np.concatenate([np.diagonal(cov_e, axis1=1, axis2=2), np.diagonal(cov[:, 3:, 3:], axis1=1, axis2=2)], 1)
    z6 = np.concatenate([ang, st.t], 1)
    z6[failed], var6[failed] = np.nan, np.nan
    raw = z6[:, :3].copy()
    if s.smoothing_hz and s.smoothing_hz > 0 and T > 3:
        z6, var6 = rts_smooth(z6, var6, fps, min(float(s.smoothing_hz), 0.45 * fps))
        z6[failed], var6[failed] = np.nan, np.nan
    sig = np.sqrt(var6)
    status = np.where(failed, FAILED, np.where((sig[:, :3].max(1) > s.uncertain_sigma_deg)
                                               | (ratio > s.uncertain_reproj), UNCERTAIN, OK))
    Rm = euler_to_matrix(np.nan_to_num(z6[:, :3]))
    Rm[failed] = np.nan
    coeffs = st.c.copy() if K else np.zeros((T, 0))
    coeffs[failed] = np.nan
    rms[failed] = np.nan
    return MonoPose(Rm, z6[:, :3], z6[:, 3:], sig[:, :3], sig[:, 3:], coeffs, rms, status.astype(np.int8), raw,
                    float(noise), n_pts, {"model": model.source, "shape_components": int(K)})


IDENTITY_FRAMES = 300  # frames (spread over the sequence) a generic model's identity is estimated from


def personalise(uv_px: np.ndarray, camera: Camera, model: FaceModel, confidence: np.ndarray | None,
                s: MonoSettings) -> FaceModel:
    """A generic model made one person's: fit identity and expression per frame on up to IDENTITY_FRAMES
    frames, take the identity coefficients' median over the confident ones, and fix them."""
    from dataclasses import replace

    uv = np.asarray(uv_px, float)
    uv = uv[None] if uv.ndim == 2 else uv
    pick = np.unique(np.linspace(0, len(uv) - 1, min(len(uv), IDENTITY_FRAMES)).round().astype(int))
    conf = None if confidence is None else np.asarray(confidence, float)
    if conf is not None and conf.shape[:1] == uv.shape[:1]:
        conf = conf[pick]
    first = fit(uv[pick], camera, model.with_identity_free(), conf, settings=replace(s, smoothing_hz=0.0))
    ok = first.status == OK
    if not ok.any():
        return model.personalised(np.zeros(len(model.identity_mm)))
    J = len(model.identity_mm)
    return model.personalised(np.median(first.coefficients[ok, :J], axis=0))


def guessed_camera(width_px: float, height_px: float, focal_px: float | None = None, name: str = "guessed") -> Camera:
    """A distortion-free camera for footage without a calibration: focal `focal_px` or, when not given, the
    image's larger side (about a 53 degree field of view), principal point at the image centre."""
    fpx = float(focal_px) if focal_px else float(max(width_px, height_px))
    K = np.array([[fpx, 0, (width_px - 1) / 2], [0, fpx, (height_px - 1) / 2], [0, 0, 1.0]])
    return Camera(name, K, width=int(width_px), height=int(height_px))
