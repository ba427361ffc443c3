"""Correlation of speech features with head rotation, as thesis Tables 4.1-4.3 report them: Pearson r per
rotation axis against 1-D features (mean over utterances and the best single utterance, by |r|), and the
first canonical correlation between a feature set and the three rotations (mean of per-utterance fits
and one fit over the concatenation)."""

from __future__ import annotations

import numpy as np

from learning.metrics import cca_per_utterance, cca_pooled, pearson_per_dim

ROT_AXES = ("nod", "yaw", "roll")


def pearson_table(features: list[np.ndarray], rotations: list[np.ndarray]) -> dict[str, dict[str, float]]:
    """{axis: {mean, best}} for one 1-D feature (frames) vs rotations (frames × 3) over utterances."""
    rs = []
    for f, r in zip(features, rotations, strict=True):
        n = min(len(f), len(r))
        if n < 3:
            continue
        x = np.repeat(np.asarray(f, float).reshape(len(f), -1)[:n, :1], 3, axis=1)
        rs.append(np.nan_to_num(pearson_per_dim(np.asarray(r, float)[:n, :3], x)))
    if not rs:
        return {}
    R = np.array(rs)
    return {a: {"mean": float(R[:, i].mean()), "best": float(np.abs(R[:, i]).max()), "n_utterances": len(R)}
            for i, a in enumerate(ROT_AXES)}


def cca_table(features: list[np.ndarray], rotations: list[np.ndarray]) -> dict[str, float]:
    """{mean, conc}: first canonical r, mean of per-utterance fits and one fit over all frames."""
    pairs = [(np.asarray(f, float).reshape(len(f), -1), np.asarray(r, float)[:, :3])
             for f, r in zip(features, rotations, strict=True) if min(len(f), len(r)) > 3]
    if not pairs:
        return {}
    feats, rots = [p[0] for p in pairs], [p[1] for p in pairs]
    per = cca_per_utterance(rots, feats)
    pooled = cca_pooled(rots, feats)
    return {"mean": float(np.mean([p["r"] for p in per])), "conc": float(pooled["r"]),
            "n_utterances": len(pairs)}


def correlation_report(utterances: list[dict[str, np.ndarray]], feature_sets: tuple[str, ...] = (
        "logfbank", "mfcc")) -> dict[str, dict]:
    """Tables 4.1 (energy, F0 voiced frames) and 4.3 (CCA) from utterances' streams (needs 'pose')."""
    rot = [u["pose"][:, :3] for u in utterances]
    out: dict[str, dict] = {"pearson": {}, "cca": {}}
    if all("energy" in u for u in utterances):
        out["pearson"]["energy"] = pearson_table([u["energy"][:, 0] for u in utterances], rot)
    if all("f0" in u for u in utterances):
        out["pearson"]["f0"] = pearson_table([u["f0"][:, 0] for u in utterances], rot)
    for name in feature_sets:
        if all(name in u for u in utterances):
            out["cca"][name] = cca_table([u[name] for u in utterances], rot)
    return out
