"""Is a generative model's variety plausible? Across-sample spread beside the truth's own variation, and the
Fréchet distance of generated pose sequences to the truth's distribution.

A CVAE that ignores its latent draws the same trajectory every time (posterior collapse); one that varies
wildly produces motion nobody makes. Both show here: `spread` compares the std across samples (per frame)
with the std of the truth over time within an utterance, and `frechet_pose_velocity` scores how far the
pooled generated frames (rotation + rotational velocity, each standardised by the truth) sit from the truth's.
"""

from __future__ import annotations

import numpy as np

from learning.metrics import frechet_distance, velocity

HOW = {
    "sample_std_deg": "std over the samples drawn for one utterance, per frame and rotation axis, averaged over "
                      "frames, axes and utterances (deg)",
    "truth_std_deg": "std of the truth over the frames of one utterance, per rotation axis, averaged over axes "
                     "and utterances (deg): the motion a sample could vary by",
    "spread_ratio": "sample_std_deg / truth_std_deg (0 = every sample the same trajectory)",
    "frechet_pose_velocity": "Fréchet distance between Gaussians fitted to pooled per-frame features [nod, yaw, "
                             "roll, d/dt nod, yaw, roll] of the truth and of the generated sequences (every "
                             "sample of every utterance), each feature divided by the truth's pooled std "
                             "(unitless; 0 = same mean and covariance)",
    "frechet_sample_mean": "the same for the mean over samples (what a point prediction would look like)",
}


def truth_std_deg(truths: list[np.ndarray]) -> float:
    """Mean over utterances and rotation axes of the truth's std over time (deg)."""
    return float(np.mean([np.asarray(t, float)[:, :3].std(axis=0).mean() for t in truths]))


def sample_std_deg(samples: list[np.ndarray]) -> float:
    """Mean over utterances of the across-sample std (samples × frames × dims), over frames and rotation axes."""
    return float(np.mean([np.asarray(s, float)[..., :3].std(axis=0).mean() for s in samples]))


def pose_velocity_features(seqs: list[np.ndarray], fps: float) -> np.ndarray:
    """Pooled per-frame [rotation (deg), rotational velocity (deg/s)] of sequences (frames × ≥3)."""
    rows = [np.hstack([np.asarray(s, float)[1:, :3], velocity(np.asarray(s, float)[:, :3], fps)])
            for s in seqs if len(s) > 1]
    return np.concatenate(rows)


def frechet_pose_velocity(truths: list[np.ndarray], generated: list[np.ndarray], fps: float) -> float:
    """Fréchet distance of generated sequences to the truths on truth-standardised pose + velocity features."""
    ft = pose_velocity_features(truths, fps)
    fg = pose_velocity_features(generated, fps)
    scale = ft.std(axis=0) + 1e-9
    return frechet_distance(ft / scale, fg / scale)


def spread(truths: list[np.ndarray], preds: list[np.ndarray], samples: list[np.ndarray] | None,
           fps: float) -> dict[str, float]:
    """Diversity and plausibility of one model's test predictions (samples: per utterance N × frames × dims).

    A deterministic model (samples None) has no spread; its Fréchet distance is that of its predictions.
    """
    t_std = truth_std_deg(truths)
    out = {"truth_std_deg": t_std}
    if samples:
        s_std = sample_std_deg(samples)
        generated = [s for batch in samples for s in batch]
        out.update(sample_std_deg=s_std, spread_ratio=s_std / t_std if t_std > 0 else float("nan"),
                   frechet_pose_velocity=frechet_pose_velocity(truths, generated, fps),
                   frechet_sample_mean=frechet_pose_velocity(truths, [s.mean(axis=0) for s in samples], fps))
    else:
        out.update(sample_std_deg=0.0, spread_ratio=0.0,
                   frechet_pose_velocity=frechet_pose_velocity(truths, preds, fps))
    return out
