"""Repeated transcripts (thesis Table 6.5): how alike are two deliveries of the same sentence by one person?

Utterances of one subject sharing a transcript are resampled (linear interpolation) to their mean length
and compared pairwise with RMSE and CCA projected to one base. The result is the "what can one expect"
reference: a prediction cannot be expected to match the truth better than the person matches themselves.
"""

from __future__ import annotations

import re
from collections import defaultdict

import numpy as np

from learning.metrics import cca_score, rmse


def normalise_transcript(text: str) -> str:
    """Lower case, punctuation dropped, spaces collapsed (so trivial differences still group)."""
    return " ".join(re.sub(r"[^a-z0-9' ]+", " ", str(text).lower()).split())


def resample(x: np.ndarray, n: int) -> np.ndarray:
    """Linear interpolation of a (frames, dims) sequence to n frames over the same time span."""
    x = np.asarray(x, float)
    src = np.linspace(0.0, 1.0, len(x))
    dst = np.linspace(0.0, 1.0, n)
    return np.stack([np.interp(dst, src, x[:, k]) for k in range(x.shape[1])], axis=1)


def compare_group(seqs: list[np.ndarray]) -> dict:
    """Pairwise RMSE and CCA matrices of sequences resampled to their mean length."""
    n = int(round(np.mean([len(s) for s in seqs])))
    rs = [resample(s, n) for s in seqs]
    k = len(rs)
    R, C = np.zeros((k, k)), np.ones((k, k))
    for i in range(k):
        for j in range(i + 1, k):
            R[i, j] = R[j, i] = rmse(rs[i], rs[j])[1]
            C[i, j] = C[j, i] = cca_score(rs[i], rs[j])["r"]
    iu = np.triu_indices(k, 1)
    return {"frames": n, "rmse": R.tolist(), "cca": C.tolist(),
            "mean_rmse": float(R[iu].mean()), "mean_cca": float(C[iu].mean())}


def repeated_transcripts(items: list[dict], min_repeats: int = 2) -> list[dict]:
    """Groups of one subject's utterances with the same transcript, each compared pairwise.

    items: dicts with uid, subject, transcript, pose (frames, ≥3; columns 0-2, rotation in deg, are used).
    """
    groups: dict[tuple[str, str], list[dict]] = defaultdict(list)
    for it in items:
        key = normalise_transcript(it.get("transcript", ""))
        if key:
            groups[(str(it.get("subject", "")), key)].append(it)
    out = []
    for (subject, text), members in sorted(groups.items()):
        if len(members) < min_repeats:
            continue
        res = compare_group([np.asarray(m["pose"], float)[:, :3] for m in members])
        out.append({"subject": subject, "transcript": text, "uids": [m["uid"] for m in members], **res})
    return out
