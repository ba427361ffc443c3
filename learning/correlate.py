"""The correlation study of thesis §4.2 (Tables 4.1-4.4), made checkable: every value comes with a permutation
p-value, the chance level it must beat, and a flag saying whether it can mean anything at all.

- Pearson's r of a 1-D feature (energy, F0) against nod, yaw and roll: per utterance, the mean over
  utterances (signed, as Table 4.1), the best single utterance (largest |r|), and r over the concatenation.
- First canonical correlation of a feature set (Hofer & Shimodaira 2007, Busso et al. 2007, LogfBank,
  MFCC, learned front ends, text) against the three rotations: the mean of per-utterance CCAs and one CCA
  over the concatenation of N random utterances (Tables 4.2-4.4).
- The null: each utterance's features are paired with another utterance's pose (a random derangement of
  utterances, the partner's pose circularly shifted by a random lag and tiled to the utterance's length),
  `permutations` times; a single utterance is paired with its own pose circularly shifted.
  p = (1 + #null >= observed) / (1 + K); the chance level is the null's 95th percentile.
  Pearson rows test the mean |r| (head motion has no preferred sign);
  CCA rows test the mean per-utterance correlation; `p_conc` / `chance_conc` test `conc`.
- Meaningful: a CCA fitted on n frames with d feature dimensions is near 1 whatever the data when d is a
  sizeable fraction of n, so a value is `meaningful` only when every fit behind it has n >= 10 (d + 3)
  frames and a null could be drawn.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

ROT_AXES = ("nod", "yaw", "roll")
ONE_D = ("energy", "f0")
FRAMES_PER_DIM = 10
CHANCE_QUANTILE = 0.95


@dataclass
class Item:
    """One utterance: its rotations (frames × 3, deg) and features by name (frames × d)."""

    uid: str
    subject: str
    rot: np.ndarray
    feats: dict[str, np.ndarray] = field(default_factory=dict)


# -- statistics -------------------------------------------------------------------------------------------

def pearson_r(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Pearson's r of a 1-D x (n) against each column of y (n × k); 0 where either side is constant."""
    x = np.asarray(x, float).reshape(-1)
    y = np.asarray(y, float).reshape(len(x), -1)
    xc, yc = x - x.mean(), y - y.mean(0)
    den = np.sqrt((xc @ xc) * (yc * yc).sum(0))
    with np.errstate(invalid="ignore", divide="ignore"):
        r = (xc @ yc) / den
    return np.where(den > 1e-12, r, 0.0)


def _basis(x: np.ndarray, rel_tol: float = 1e-9) -> np.ndarray:
    """Orthonormal basis of the centred columns of x (rank-deficient directions dropped)."""
    xc = x - x.mean(0)
    u, s, _ = np.linalg.svd(xc, full_matrices=False)
    keep = s > rel_tol * max(float(s[0]) if len(s) else 0.0, 1e-300)
    return u[:, keep]


def canonical_r_basis(qx: np.ndarray, y: np.ndarray) -> float:
    """The first canonical correlation from an orthonormal basis qx of the (centred) features and y."""
    qy = _basis(np.asarray(y, float).reshape(len(y), -1))
    if qx.shape[1] == 0 or qy.shape[1] == 0:
        return 0.0
    return float(min(np.linalg.svd(qx.T @ qy, compute_uv=False)[0], 1.0))


def first_canonical_r(x: np.ndarray, y: np.ndarray) -> float:
    """The first canonical correlation of x (n × p) and y (n × q): the top singular value of Qx' Qy."""
    x = np.asarray(x, float).reshape(len(x), -1)
    y = np.asarray(y, float).reshape(len(y), -1)
    n = min(len(x), len(y))
    if n < 3:
        return float("nan")
    qx, qy = _basis(x[:n]), _basis(y[:n])
    if qx.shape[1] == 0 or qy.shape[1] == 0:
        return 0.0
    return float(min(np.linalg.svd(qx.T @ qy, compute_uv=False)[0], 1.0))


def meaningful_fit(n_frames: int, dims: int, targets: int = 3) -> bool:
    """Whether a CCA of `dims` features against `targets` values over n frames can mean anything."""
    return n_frames >= FRAMES_PER_DIM * (dims + targets)


# -- the null ---------------------------------------------------------------------------------------------

def derangement(n: int, rng: np.random.Generator) -> np.ndarray:
    """A random permutation of n >= 2 items that moves every item."""
    while True:
        p = rng.permutation(n)
        if not np.any(p == np.arange(n)):
            return p


def null_pairs(items: list[Item], rng: np.random.Generator) -> tuple[str, list[np.ndarray]]:
    """One draw of the null: each utterance's pose replaced by another utterance's ("shuffle+shift", a random
    derangement) circularly shifted by a random lag, so that even two utterances give many distinct draws;
    a single utterance is paired with its own pose shifted by a quarter to three quarters of its length
    ("shift")."""
    def shifted(r: np.ndarray, lo: int) -> np.ndarray:
        n = len(r)
        return np.roll(r, int(rng.integers(lo, max(lo + 1, n - lo)))) if n > 2 else r

    if len(items) >= 2:
        p = derangement(len(items), rng)
        return "shuffle+shift", [fit_length(shifted(items[j].rot, 0), len(it.rot)) for it, j in zip(items, p,
                                                                                                   strict=True)]
    return "shift", [shifted(it.rot, max(1, len(it.rot) // 4)) for it in items]


def fit_length(r: np.ndarray, n: int) -> np.ndarray:
    """A pose sequence tiled circularly (or cut) to n frames, so the features are never cut."""
    return r[np.arange(n) % len(r)]


def _cut(f: np.ndarray, r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both cut to their common length."""
    n = min(len(f), len(r))
    return f[:n], r[:n]


# -- rows -------------------------------------------------------------------------------------------------

def _p_and_chance(observed: float, null: list[float]) -> tuple[float, float]:
    """Permutation p-value (observed against null draws) and the null's 95th percentile."""
    null_a = np.asarray([v for v in null if np.isfinite(v)])
    if not len(null_a) or not np.isfinite(observed):
        return float("nan"), float("nan")
    p = (1 + int(np.sum(null_a >= observed - 1e-12))) / (1 + len(null_a))
    return float(p), float(np.quantile(null_a, CHANCE_QUANTILE))


def pearson_rows(items: list[Item], feature: str, speakers: str, conc_items: list[Item], permutations: int,
                 rng: np.random.Generator) -> list[dict]:
    """Three rows (nod, yaw, roll) of Pearson r for a 1-D feature over `items`."""
    per = {it.uid: pearson_r(*_cut(it.feats[feature][:, 0], it.rot)) for it in items}
    cf, cr = (np.concatenate(a) for a in zip(*[_cut(it.feats[feature][:, 0], it.rot) for it in conc_items],
                                              strict=True))
    conc = pearson_r(cf, cr)
    null_mean_abs, null_conc, kind = [], [], "none"
    uids = [it.uid for it in items]
    conc_idx = [uids.index(it.uid) for it in conc_items]
    for _ in range(permutations):
        kind, rots = null_pairs(items, rng)
        rs = np.array([pearson_r(*_cut(it.feats[feature][:, 0], r)) for it, r in zip(items, rots, strict=True)])
        null_mean_abs.append(np.abs(rs).mean(0))
        pairs = [_cut(items[i].feats[feature][:, 0], rots[i]) for i in conc_idx]
        null_conc.append(np.abs(pearson_r(np.concatenate([a for a, _ in pairs]),
                                          np.concatenate([b for _, b in pairs]))))
    rows = []
    for k, axis in enumerate(ROT_AXES):
        vals = np.array([per[u][k] for u in uids])
        mean_abs = float(np.abs(vals).mean())
        p, chance = _p_and_chance(mean_abs, [float(v[k]) for v in null_mean_abs])
        pc, cc = _p_and_chance(abs(float(conc[k])), [float(v[k]) for v in null_conc])
        rows.append({
            "feature": feature, "speakers": speakers, "axis": axis, "statistic": "pearson",
            "per_utterance": {u: float(per[u][k]) for u in uids}, "mean": float(vals.mean()),
            "mean_abs": mean_abs, "best": float(np.abs(vals).max()), "conc": float(conc[k]),
            "p": p, "chance": chance, "p_conc": pc, "chance_conc": cc, "null": kind,
            "meaningful": bool(np.isfinite(p) and all(len(it.rot) >= FRAMES_PER_DIM for it in items)),
            "utterances": len(items), "conc_utterances": len(conc_items)})
    return rows


def cca_row(items: list[Item], feature: str, speakers: str, conc_items: list[Item], permutations: int,
            rng: np.random.Generator) -> dict:
    """One row of first canonical correlations of a feature set against the three rotations."""
    uids = [it.uid for it in items]
    per = {it.uid: first_canonical_r(*_cut(it.feats[feature], it.rot)) for it in items}
    dims = int(items[0].feats[feature].shape[1])
    pairs = [_cut(it.feats[feature], it.rot) for it in conc_items]
    conc = first_canonical_r(np.concatenate([a for a, _ in pairs]), np.concatenate([b for _, b in pairs]))
    conc_idx = [uids.index(it.uid) for it in conc_items]
    # the features never change under the null (the pose is tiled to their length): their bases are fitted once
    bases = [_basis(np.asarray(it.feats[feature], float)[:len(it.rot)]) for it in items]
    conc_basis = _basis(np.concatenate([np.asarray(items[i].feats[feature], float)[:len(items[i].rot)]
                                        for i in conc_idx]))
    null_mean, null_conc, kind = [], [], "none"
    for _ in range(permutations):
        kind, rots = null_pairs(items, rng)
        rots = [fit_length(r, len(b)) for r, b in zip(rots, bases, strict=True)]
        null_mean.append(float(np.nanmean([canonical_r_basis(b, r) for b, r in zip(bases, rots, strict=True)])))
        null_conc.append(canonical_r_basis(conc_basis, np.concatenate([rots[i] for i in conc_idx])))
    mean = float(np.nanmean(list(per.values())))
    p, chance = _p_and_chance(mean, null_mean)
    pc, cc = _p_and_chance(conc, null_conc)
    frames = {it.uid: min(len(it.feats[feature]), len(it.rot)) for it in items}
    conc_frames = sum(len(a) for a, _ in pairs)
    return {"feature": feature, "speakers": speakers, "axis": "all", "statistic": "cca",
            "per_utterance": {u: float(per[u]) for u in uids}, "mean": mean,
            "best": float(np.nanmax(list(per.values()))), "conc": float(conc), "p": p, "chance": chance,
            "p_conc": pc, "chance_conc": cc, "null": kind, "dims": dims,
            "meaningful": bool(np.isfinite(p) and all(meaningful_fit(n, dims) for n in frames.values())),
            "meaningful_conc": bool(np.isfinite(pc) and meaningful_fit(conc_frames, dims)),
            "utterances": len(items), "conc_utterances": len(conc_items), "conc_frames": conc_frames,
            "min_frames": min(frames.values())}


def speaker_sets(subjects: list[str], wanted: list[str] | None) -> list[tuple[str, list[str]]]:
    """("A", ["A"]), ("B", ["B"]), ("A+B", ["A", "B"]) by default; `wanted` picks (e.g. ["A+B"])."""
    sets = [(s, [s]) for s in subjects]
    if len(subjects) > 1:
        sets.append(("+".join(subjects), list(subjects)))
    if not wanted:
        return sets
    out = []
    for w in wanted:
        members = w.split("+")
        out.append((w, members))
    return out


def study(items: list[Item], features: list[str], *, speakers: list[str] | None = None,
          conc_utterances: int | None = None, permutations: int = 100, seed: int = 0,
          progress: Callable[[str], None] | None = None) -> dict:
    """Every row of the study: Pearson for 1-D features, CCA for sets, per speaker set (one BLAS thread: the
    matrices are small, and threads only contend)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(1):
        return _study(items, features, speakers, conc_utterances, permutations, seed, progress)


def _study(items: list[Item], features: list[str], speakers: list[str] | None, conc_utterances: int | None,
           permutations: int, seed: int, progress: Callable[[str], None] | None) -> dict:
    """study() without the thread limit."""
    rng = np.random.default_rng(seed)
    subjects = sorted({it.subject for it in items})
    rows = []
    for label, members in speaker_sets(subjects, speakers):
        sel = [it for it in items if it.subject in members]
        if not sel:
            continue
        pick = rng.permutation(len(sel))[:conc_utterances] if conc_utterances else np.arange(len(sel))
        conc_items = [sel[i] for i in sorted(pick)]
        for feat in features:
            if progress:
                progress(f"{feat} {label}")
            sub = [it for it in sel if feat in it.feats]
            if not sub:
                continue
            csub = [it for it in conc_items if feat in it.feats] or sub
            if feat in ONE_D:
                rows.extend(pearson_rows(sub, feat, label, csub, permutations, rng))
            else:
                rows.append(cca_row(sub, feat, label, csub, permutations, rng))
    return {"rows": rows, "permutations": permutations, "seed": seed, "chance_quantile": CHANCE_QUANTILE,
            "frames_per_dim": FRAMES_PER_DIM}


# -- feature sets -----------------------------------------------------------------------------------------

def f0_filled(f0: np.ndarray) -> np.ndarray:
    """F0 (Hz) with unvoiced frames filled by linear interpolation between voiced ones (frames × 1)."""
    hz = np.asarray(f0[:, 0], float)
    voiced = np.asarray(f0[:, 1] > 0.5) if f0.shape[1] > 1 else hz > 0
    if not voiced.any():
        return np.zeros((len(hz), 1))
    idx = np.arange(len(hz))
    return np.interp(idx, idx[voiced], hz[voiced])[:, None]


def with_derivatives(x: np.ndarray) -> np.ndarray:
    """x, its first and its second regression derivative (HTK deltas over ±2 frames)."""
    from learning.features.audio import deltas

    d1 = deltas(x).astype(np.float64)
    return np.concatenate([x, d1, deltas(d1).astype(np.float64)], axis=1)


def hofer(mfcc: np.ndarray, f0: np.ndarray, energy: np.ndarray) -> np.ndarray:
    """Hofer & Shimodaira 2007: MFCC 1-12, F0 and energy, with first and second derivatives (42 dims)."""
    base = np.concatenate([np.asarray(mfcc, float)[:, 1:13], f0_filled(f0), np.asarray(energy, float)], 1)
    return with_derivatives(base)


def busso(f0: np.ndarray, energy: np.ndarray) -> np.ndarray:
    """Busso et al. 2007: F0 and RMS energy with first and second derivatives (6 dims)."""
    return with_derivatives(np.concatenate([f0_filled(f0), np.asarray(energy, float)], 1))


def feature_array(corpus, uid: str, name: str) -> np.ndarray:
    """A study feature of one utterance: energy, f0 (unvoiced frames interpolated), hofer, busso, or any
    stored or computed stream (logfbank, mfcc, learned:DIR, text, ...)."""
    if name == "f0":
        return f0_filled(corpus.array(uid, "f0"))
    if name == "hofer":
        return hofer(corpus.array(uid, "mfcc"), corpus.array(uid, "f0"), corpus.array(uid, "energy"))
    if name == "busso":
        return busso(corpus.array(uid, "f0"), corpus.array(uid, "energy"))
    return np.asarray(corpus.array(uid, name), float)


DEFAULT_FEATURES = ("energy", "f0", "hofer", "busso", "logfbank", "mfcc")


def load_items(corpus, features: list[str], *, split: str | None = None, role: str = "speaker") -> list[Item]:
    """The utterances of a role (one split, or all) with pose, and their study features."""
    from geometry.errors import InputError

    if corpus.no_pose:
        raise InputError(f"the corpus has no pose ({corpus.no_pose})", path=corpus.path,
                         hint="correlation needs head rotation: export a reconstructed corpus")
    uids = corpus.select(split, role=role) if split else [u for u, i in sorted(corpus.utterances.items())
                                                         if i.role == role]
    items = []
    for u in uids:
        it = Item(u, corpus.utterances[u].subject, np.asarray(corpus.array(u, "pose")[:, :3], float))
        for f in features:
            if f.startswith("text") and not corpus.utterances[u].transcript.strip():
                continue
            it.feats[f] = feature_array(corpus, u, f)
        items.append(it)
    if not items:
        raise InputError(f"no {role} utterances to correlate", path=corpus.path, hint="try --role listener")
    return items
