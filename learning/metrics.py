"""Scores of predicted against true motion sequences, each in stated units and computed one stated way.

Sequences are arrays (frames, dims): rotation in degrees (nod, yaw, roll), translation in mm, PCA values in
standard-deviation units, shapes (frames, points, 3) in mm. Every function is pure numpy/scipy so an
independent implementation (scikit-learn's CCA, scipy's sqrtm) can check it in the tests.

CCA follows the thesis' "project to one base" recipe: find the first pair of canonical directions, project
both sequences onto them, and report Pearson's r of the two projections. It is offered three ways, because
a projection fitted on the very utterance it scores is flattering (see `cca_per_utterance`, `cca_pooled`,
`cca_fixed_projection`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal, stats

# iBUG 68-point markup: outer lip 48-59, inner lip 60-67.
LIP_POINTS_68 = np.arange(48, 68)


def _as2d(x: np.ndarray) -> np.ndarray:
    """A (frames, dims) float array from (frames,) or (frames, dims)."""
    x = np.asarray(x, dtype=float)
    return x[:, None] if x.ndim == 1 else x


def common_length(*seqs: np.ndarray) -> int:
    """The number of frames all sequences share (they are cut to it from the start)."""
    return min(len(s) for s in seqs)


# ----------------------------------------------------------------------------------------------- errors

def rmse(truth: np.ndarray, pred: np.ndarray, centred: bool = False) -> tuple[np.ndarray, float]:
    """Root-mean-square error per dim and over all dims (same units as the input).

    centred=True first removes each sequence's own per-dim mean, so a constant offset costs nothing
    (the shape of the motion is scored, not where it sits).
    """
    t, p = _as2d(truth), _as2d(pred)
    if centred:
        t = t - t.mean(axis=0)
        p = p - p.mean(axis=0)
    sq = (t - p) ** 2
    return np.sqrt(sq.mean(axis=0)), float(np.sqrt(sq.mean()))


def pearson_per_dim(truth: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Pearson's r per dim (NaN where either side is constant)."""
    t, p = _as2d(truth), _as2d(pred)
    t = t - t.mean(axis=0)
    p = p - p.mean(axis=0)
    den = np.sqrt((t ** 2).sum(axis=0) * (p ** 2).sum(axis=0))
    with np.errstate(invalid="ignore", divide="ignore"):
        r = (t * p).sum(axis=0) / den
    return np.where(den > 1e-12, r, np.nan)


def pearson_p_value(r: float, n: int) -> float:
    """Two-sided p-value of Pearson's r over n independent samples (t test; frames are NOT independent)."""
    if not np.isfinite(r) or n < 3:
        return float("nan")
    r = min(max(r, -1.0), 1.0)
    if abs(r) >= 1.0:
        return 0.0
    tstat = r * np.sqrt((n - 2) / (1 - r * r))
    return float(2 * stats.t.sf(abs(tstat), n - 2))


# ----------------------------------------------------------------------------------------------- CCA

@dataclass
class CCAFit:
    """The first canonical pair: directions wx, wy applied to (x - mean_x), (y - mean_y)."""

    wx: np.ndarray
    wy: np.ndarray
    mean_x: np.ndarray
    mean_y: np.ndarray
    rhos: np.ndarray          # all canonical correlations, descending
    n: int                    # frames the fit used

    def project(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The one-base projections of x and y."""
        return (_as2d(x) - self.mean_x) @ self.wx, (_as2d(y) - self.mean_y) @ self.wy


def _inv_sqrt(C: np.ndarray, rel_tol: float = 1e-10) -> np.ndarray:
    """Pseudo-inverse square root of a covariance (rank-deficient directions dropped)."""
    w, V = np.linalg.eigh(C)
    keep = w > rel_tol * max(w.max(), 1e-300)
    inv = np.zeros_like(w)
    inv[keep] = 1.0 / np.sqrt(w[keep])
    return (V * inv) @ V.T


def cca_fit(x: np.ndarray, y: np.ndarray) -> CCAFit | None:
    """Fit CCA (Hotelling) by whitening + SVD; None when either side has no variance."""
    x, y = _as2d(x), _as2d(y)
    n = min(len(x), len(y))
    x, y = x[:n], y[:n]
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    Cxx, Cyy, Cxy = xc.T @ xc / (n - 1), yc.T @ yc / (n - 1), xc.T @ yc / (n - 1)
    if np.trace(Cxx) < 1e-12 or np.trace(Cyy) < 1e-12:
        return None
    Kx, Ky = _inv_sqrt(Cxx), _inv_sqrt(Cyy)
    U, s, Vt = np.linalg.svd(Kx @ Cxy @ Ky)
    wx, wy = Kx @ U[:, 0], Ky @ Vt[0]
    rank = min(np.linalg.matrix_rank(Kx), np.linalg.matrix_rank(Ky))
    return CCAFit(wx, wy, mx, my, np.clip(s[:rank], 0.0, 1.0), n)


def wilks_bartlett_p(rhos: np.ndarray, n: int, p: int, q: int) -> float:
    """p-value that all canonical correlations are zero (Wilks' Λ, Bartlett's χ² approximation).

    Assumes independent frames; motion is strongly autocorrelated, so this is optimistic — use the
    permutation p-values of learning.nulls for an honest test.
    """
    rhos = np.clip(np.asarray(rhos, float), 0.0, 1 - 1e-15)
    if n - 1 - (p + q + 1) / 2 <= 0:
        return float("nan")
    chi2 = -(n - 1 - (p + q + 1) / 2) * np.log(1 - rhos ** 2).sum()
    return float(stats.chi2.sf(chi2, p * q))


def cca_score(x: np.ndarray, y: np.ndarray, fit: CCAFit | None = None) -> dict[str, float]:
    """CCA projected to one base: {r, p_wilks, p_pearson, n}; fitted on (x, y) unless `fit` is given.

    A constant side has no correlation with anything: it scores r = 0 (and p = 1).
    """
    x, y = _as2d(x), _as2d(y)
    n = min(len(x), len(y))
    x, y = x[:n], y[:n]
    own = fit is None
    if own:
        fit = cca_fit(x, y)
    if fit is None:
        return {"r": 0.0, "p_wilks": 1.0, "p_pearson": 1.0, "n": n, "degenerate": True}
    u, v = fit.project(x, y)
    r = float(pearson_per_dim(u, v)[0])
    if not np.isfinite(r):
        return {"r": 0.0, "p_wilks": 1.0, "p_pearson": 1.0, "n": n, "degenerate": True}
    out = {"r": r, "p_pearson": pearson_p_value(r, n), "n": n}
    out["p_wilks"] = wilks_bartlett_p(fit.rhos, n, x.shape[1], y.shape[1]) if own else float("nan")
    return out


def cca_per_utterance(truths: list[np.ndarray], preds: list[np.ndarray]) -> list[dict[str, float]]:
    """The thesis' way: CCA fitted and scored on each utterance alone (flattering on short clips)."""
    out = []
    for t, p in zip(truths, preds, strict=True):
        n = common_length(t, p)
        out.append(cca_score(p[:n], t[:n]))
    return out


def _stack(truths: list[np.ndarray], preds: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate utterance pairs over frames, each pair cut to its common length."""
    ns = [common_length(t, p) for t, p in zip(truths, preds, strict=True)]
    return (np.concatenate([_as2d(p)[:n] for p, n in zip(preds, ns, strict=True)]),
            np.concatenate([_as2d(t)[:n] for t, n in zip(truths, ns, strict=True)]))


def cca_pooled(truths: list[np.ndarray], preds: list[np.ndarray]) -> dict[str, float]:
    """One CCA fitted and scored on all utterances concatenated (one projection for the whole set)."""
    p, t = _stack(truths, preds)
    return cca_score(p, t)


def cca_fixed_projection(fit_truths: list[np.ndarray], fit_preds: list[np.ndarray],
                         truths: list[np.ndarray], preds: list[np.ndarray]) -> dict[str, float]:
    """CCA whose projection is fitted on other data (e.g. the training split), scored pooled on these."""
    fp, ft = _stack(fit_truths, fit_preds)
    fit = cca_fit(fp, ft)
    p, t = _stack(truths, preds)
    return cca_score(p, t, fit=fit)


def cca_leave_one_out(truths: list[np.ndarray], preds: list[np.ndarray]) -> list[dict[str, float]]:
    """Per utterance CCA with the projection fitted on all OTHER utterances (out of sample)."""
    out = []
    for i in range(len(truths)):
        others = [j for j in range(len(truths)) if j != i]
        if not others:
            out.append({"r": float("nan"), "p_pearson": float("nan"), "n": len(truths[i])})
            continue
        fp, ft = _stack([truths[j] for j in others], [preds[j] for j in others])
        n = common_length(truths[i], preds[i])
        out.append(cca_score(preds[i][:n], truths[i][:n], fit=cca_fit(fp, ft)))
    return out


# ----------------------------------------------------------------------------------------------- shapes

def landmark_error_mm(truth_shapes: np.ndarray, pred_shapes: np.ndarray,
                      points: np.ndarray | None = None) -> float:
    """Mean Euclidean distance per point and frame, mm (optionally over a subset of points)."""
    t, p = np.asarray(truth_shapes, float), np.asarray(pred_shapes, float)
    if points is not None:
        t, p = t[:, points], p[:, points]
    return float(np.nanmean(np.linalg.norm(t - p, axis=-1)))


def lip_vertex_error_mm(truth_shapes: np.ndarray, pred_shapes: np.ndarray) -> float:
    """Lip vertex error for the 68-point markup: per frame the worst lip point's distance, averaged, mm."""
    t, p = np.asarray(truth_shapes, float), np.asarray(pred_shapes, float)
    if t.shape[1] != 68:
        return float("nan")
    d = np.linalg.norm(t[:, LIP_POINTS_68] - p[:, LIP_POINTS_68], axis=-1)
    return float(np.nanmean(np.nanmax(d, axis=1)))


def pca_to_shapes(pca: np.ndarray, mean: np.ndarray, components: np.ndarray,
                  std: np.ndarray | None = None) -> np.ndarray:
    """Shapes (frames, M, 3) mm from whitened PCA values (frames, K): mean + (pca·std) @ components."""
    mean = np.asarray(mean, float).reshape(-1)
    comps = np.asarray(components, float).reshape(len(components), -1)
    b = _as2d(pca)[:, : len(comps)]
    if std is not None:
        b = b * np.asarray(std, float)[: b.shape[1]]
    return (mean + b @ comps[: b.shape[1]]).reshape(len(b), -1, 3)


def pca_reconstruction_error_mm(truth_pca: np.ndarray, pred_pca: np.ndarray, mean: np.ndarray,
                                components: np.ndarray, std: np.ndarray | None = None) -> dict[str, float]:
    """Both PCA sequences rebuilt into shapes by the model: RMSE over coordinates and mean point error, mm."""
    n = common_length(truth_pca, pred_pca)
    ts = pca_to_shapes(_as2d(truth_pca)[:n], mean, components, std)
    ps = pca_to_shapes(_as2d(pred_pca)[:n], mean, components, std)
    return {"rmse_mm": float(np.sqrt(((ts - ps) ** 2).mean())),
            "point_error_mm": landmark_error_mm(ts, ps)}


# ------------------------------------------------------------------------------------- motion statistics

def _gaussian(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of frames."""
    x = _as2d(x)
    return x.mean(axis=0), np.atleast_2d(np.cov(x, rowvar=False))


def frechet_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Fréchet distance between Gaussians fitted to two sets of frames: |μa−μb|² + Tr(Σa+Σb−2(ΣaΣb)^½).

    The trace of the matrix square root is taken as Σ √eig(√Σa Σb √Σa) (symmetric, stable).
    """
    ma, Sa = _gaussian(a)
    mb, Sb = _gaussian(b)
    w, V = np.linalg.eigh(Sa)
    rA = (V * np.sqrt(np.clip(w, 0, None))) @ V.T
    ev = np.linalg.eigvalsh(rA @ Sb @ rA)
    tr_sqrt = np.sqrt(np.clip(ev, 0, None)).sum()
    return float(((ma - mb) ** 2).sum() + np.trace(Sa) + np.trace(Sb) - 2 * tr_sqrt)


def velocity(x: np.ndarray, fps: float) -> np.ndarray:
    """Frame-to-frame velocity (units per second)."""
    return np.diff(_as2d(x), axis=0) * fps


def frechet_pose_and_velocity(truths: list[np.ndarray], preds: list[np.ndarray],
                              fps: float) -> dict[str, float]:
    """Fréchet distance on pooled pose frames (deg²) and on pooled velocities ((deg/s)²)."""
    ts, ps = np.concatenate([_as2d(t) for t in truths]), np.concatenate([_as2d(p) for p in preds])
    tv = np.concatenate([velocity(t, fps) for t in truths])
    pv = np.concatenate([velocity(p, fps) for p in preds])
    return {"frechet_pose": frechet_distance(ts, ps), "frechet_velocity": frechet_distance(tv, pv)}


def mean_pairwise_rmse(seqs: list[np.ndarray]) -> float:
    """Mean RMSE over all pairs of sequences (each pair cut to its common length): a diversity measure."""
    vals = []
    for i in range(len(seqs)):
        for j in range(i + 1, len(seqs)):
            n = common_length(seqs[i], seqs[j])
            vals.append(rmse(seqs[i][:n], seqs[j][:n])[1])
    return float(np.mean(vals)) if vals else float("nan")


def diversity_across_samples(samples: np.ndarray) -> float:
    """Mean pairwise RMSE between N samples (N, frames, dims) drawn for ONE utterance."""
    s = np.asarray(samples, float)
    n = len(s)
    if n < 2:
        return float("nan")
    flat = s.reshape(n, -1)
    sq = (flat ** 2).sum(axis=1)
    d2 = np.clip(sq[:, None] + sq[None, :] - 2 * flat @ flat.T, 0, None) / flat.shape[1]
    iu = np.triu_indices(n, 1)
    return float(np.sqrt(d2[iu]).mean())


def angular_speed_deg_s(rotation_deg: np.ndarray, fps: float) -> np.ndarray:
    """Geodesic angle between consecutive head rotations times fps (deg/s), one per frame step."""
    from geometry.rotations import angle_between_deg, euler_to_matrix

    R = euler_to_matrix(_as2d(rotation_deg)[:, :3])
    return np.asarray(angle_between_deg(R[:-1], R[1:])) * fps


def mean_angular_speed_deg_s(rotation_deg: np.ndarray, fps: float) -> float:
    """Mean geodesic angular speed of the head (deg/s)."""
    return float(np.mean(angular_speed_deg_s(rotation_deg, fps)))


# ----------------------------------------------------------------------------------------------- beats

def audio_onsets_s(audio: np.ndarray, rate_hz: float, fps: float, min_gap_s: float = 0.1) -> np.ndarray:
    """Audio onset times (s): peaks of the positive flux of log RMS energy framed at the motion rate."""
    a = np.asarray(audio, float).reshape(-1)
    hop = rate_hz / fps
    n = int(len(a) // hop)
    if n < 3:
        return np.zeros(0)
    idx = (np.arange(n) * hop).astype(int)
    win = max(int(2 * hop), 1)
    csum = np.concatenate([[0.0], np.cumsum(a ** 2)])
    hi = np.minimum(idx + win, len(a))
    energy = (csum[hi] - csum[idx]) / np.maximum(hi - idx, 1)
    flux = np.clip(np.diff(np.log(energy + 1e-10)), 0, None)
    if flux.max() <= 0:
        return np.zeros(0)
    peaks, _ = signal.find_peaks(flux, height=flux.mean() + flux.std(), distance=max(int(min_gap_s * fps), 1))
    return (peaks + 1) / fps


def motion_beats_s(rotation_deg: np.ndarray, fps: float, min_gap_s: float = 0.1) -> np.ndarray:
    """Kinematic beats (s): local minima of angular speed that follow real motion (above its median)."""
    speed = angular_speed_deg_s(rotation_deg, fps)
    if len(speed) < 3:
        return np.zeros(0)
    peaks, _ = signal.find_peaks(-speed, distance=max(int(min_gap_s * fps), 1),
                                 prominence=0.25 * float(np.std(speed)) + 1e-9)
    return (peaks + 0.5) / fps


def beat_alignment(motion_beats: np.ndarray, audio_onsets: np.ndarray, sigma_s: float = 0.1) -> float:
    """Mean over motion beats of exp(−d²/2σ²), d = time to the nearest audio onset (1 = all on onsets)."""
    mb, ao = np.asarray(motion_beats, float), np.asarray(audio_onsets, float)
    if len(mb) == 0 or len(ao) == 0:
        return float("nan")
    d = np.abs(mb[:, None] - ao[None, :]).min(axis=1)
    return float(np.exp(-(d ** 2) / (2 * sigma_s ** 2)).mean())


# ----------------------------------------------------------------------------------------------- bundle

def sequence_metrics(truth: np.ndarray, pred: np.ndarray, fps: float, audio: np.ndarray | None = None,
                     audio_rate_hz: float = 16000.0) -> dict:
    """The per-utterance metric set for rotation sequences (deg): RMSE raw/centred, r per axis, CCA, speed."""
    n = common_length(truth, pred)
    t, p = _as2d(truth)[:n], _as2d(pred)[:n]
    per_axis, overall = rmse(t, p)
    per_axis_c, overall_c = rmse(t, p, centred=True)
    cca = cca_score(p, t)
    out = {
        "frames": n,
        "rmse_deg": overall, "rmse_deg_per_axis": per_axis.tolist(),
        "rmse_deg_centred": overall_c, "rmse_deg_centred_per_axis": per_axis_c.tolist(),
        "pearson_r": [None if not np.isfinite(v) else float(v) for v in pearson_per_dim(t, p)],
        "cca_per_utterance": cca["r"], "cca_p_wilks": cca["p_wilks"], "cca_p_pearson": cca["p_pearson"],
        "mean_angular_speed_deg_s": mean_angular_speed_deg_s(p, fps) if n > 1 else float("nan"),
    }
    if audio is not None and n > 3:
        onsets = audio_onsets_s(audio, audio_rate_hz, fps)
        out["beat_alignment"] = beat_alignment(motion_beats_s(p, fps), onsets)
    return out
