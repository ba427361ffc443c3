"""Evaluate predicted sequences: per-utterance metrics, every null baseline beside them, and a summary.

Input: one `Pair` per held-out utterance (truth and prediction, frames × 6 pose — nod, yaw, roll deg;
tx, ty, tz mm — or frames × 3 rotation; optional CVAE samples, audio, PCA values, shapes). Output: a plain
dict (JSON-ready) with `utterances` (each with `metrics` and `nulls`), `summary` (pooled scores, each
null's pooled scores, margins over the best null, permutation p-values) and `how` (how each number was
computed). A prediction up to a tolerance shorter or longer than its truth (default: 5 frames or 2 % of the
truth, whichever is larger) is trimmed to the common length on the side `align` names, and each utterance
reports its `trimmed_frames`; beyond the tolerance the pair is refused (InputError naming the utterance).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from capture.rates import THESIS_FPS, parse_rate
from geometry.errors import InputError
from learning import diversity
from learning import metrics as M
from learning.nulls import (
    NULL_HOW,
    NULL_NAMES,
    SINGLE_NULL_NAMES,
    NullFactory,
    circular_shift_p,
    equals_truth,
    margin,
    pairing_permutation_p,
)

SMALL_SAMPLE_UTTERANCES = 10   # fewer held-out utterances than this, or
SMALL_SAMPLE_SECONDS = 60.0    # less motion than this, and the scores are flagged as unreliable
TOLERANCE_FRAMES = 5           # a prediction may be this many frames off its truth's length, or
TOLERANCE_FRACTION = 0.02      # this fraction of the truth's length, whichever is larger (integer-hop front ends)
ALIGNS = ("start", "end", "centre")   # which frames line up when the lengths differ

HOW = {
    "rmse_deg": "root-mean-square error of nod/yaw/roll in degrees over all frames and axes; pooled = over "
                "every frame of every utterance",
    "rmse_deg_centred": "the same after removing each sequence's own per-axis mean (offset-free)",
    "rmse_mm": "root-mean-square error of tx/ty/tz in mm",
    "pearson_r": "Pearson's r per axis (nod, yaw, roll) between truth and prediction",
    "cca_per_utterance": "CCA fitted on each utterance alone, both sides projected to the first base, "
                         "Pearson's r of the projections; the summary gives the mean over utterances (the "
                         "thesis' way; flattering on short clips)",
    "cca_pooled": "one CCA fitted on all utterances concatenated, r of the first-base projections",
    "cca_leave_one_out": "per utterance, the projection fitted on all OTHER utterances (out of sample); "
                         "summary = mean",
    "cca_train_projection": "projection fitted on training-split predictions vs truth, scored pooled on "
                            "these utterances",
    "cca_p_wilks": "Wilks' lambda with Bartlett's chi-square approximation, frames taken as independent "
                   "(optimistic: motion is autocorrelated)",
    "cca_p_circular": "fraction of 99 circular shifts (>= 0.5 s) of the prediction scoring at least as high",
    "permutation_p": "exact/random re-pairing of predictions with other utterances' truths; p = (1 + #at least "
                     "as good) / (1 + #permutations)",
    "frechet_pose": "Fréchet distance between Gaussians fitted to pooled truth and prediction frames (deg²)",
    "frechet_velocity": "the same on frame-to-frame velocities ((deg/s)²)",
    "mean_angular_speed_deg_s": "mean geodesic angle between consecutive head rotations × fps",
    "diversity_across_utterances": "mean pairwise RMSE (deg) between different utterances' sequences",
    "diversity_across_samples": "mean pairwise RMSE (deg) between the samples drawn for one utterance, "
                                "averaged over utterances",
    "beat_alignment": "mean over kinematic beats (angular-speed minima) of exp(-d²/2·0.1²), d = seconds to "
                      "the nearest audio onset (log-energy flux peak)",
    "margin": "model minus the best null (CCA, higher is better) or best null minus model (RMSE, lower is "
              "better): positive = ahead of every null",
    **{f"null:{k}": v for k, v in NULL_HOW.items()},
    **{f"diversity:{k}": v for k, v in diversity.HOW.items()},
    "diversity:rmse_deg_sample_mean": "pooled rotation RMSE (deg) of the mean over each utterance's samples",
    "diversity:rmse_deg_per_sample": "pooled rotation RMSE (deg) over every sample of every utterance (what one "
                                     "sample is expected to score; the summary's rmse_deg scores the first)",
}


@dataclass
class Pair:
    """One utterance's truth and prediction (frames × 3 or 6), with optional extras."""

    uid: str
    truth: np.ndarray
    pred: np.ndarray
    subject: str = ""
    samples: np.ndarray | None = None        # N × frames × dims
    audio: np.ndarray | None = None          # 16 kHz mono
    extras: dict = field(default_factory=dict)
    nulls: dict = field(default_factory=dict)  # name -> frames × dims drawn beside it (best null, mean pose, band)
    face_truth: np.ndarray | None = None    # frames × K face PCA coefficients of the truth (the corpus's pca)
    face_pred: np.ndarray | None = None     # frames × K face PCA coefficients predicted (a joint model)


def length_tolerance(n_truth: int, tolerance: int | None = None) -> int:
    """Frames a prediction may be off its truth's length: `tolerance`, else max(5, 2 % of the truth)."""
    if tolerance is not None:
        return int(tolerance)
    return max(TOLERANCE_FRAMES, int(np.ceil(TOLERANCE_FRACTION * n_truth)))


def trim_pair(truth: np.ndarray, pred: np.ndarray, align: str = "start") -> tuple[np.ndarray, np.ndarray, int]:
    """Both sequences cut to their common length, the longer one trimmed at the end (align 'start': the first
    frames line up), at the start ('end') or evenly at both ends ('centre'); also the frames trimmed."""
    if align not in ALIGNS:
        raise InputError(f"unknown alignment {align!r}", hint=f"use one of {', '.join(ALIGNS)}")
    n = min(len(truth), len(pred))

    def cut(a: np.ndarray) -> np.ndarray:
        extra = len(a) - n
        lead = 0 if align == "start" else extra if align == "end" else extra // 2
        return a[lead:lead + n]

    return cut(truth), cut(pred), abs(len(truth) - len(pred))


def _cut(p: Pair, tolerance: int | None = None, align: str = "start", strict: bool = True
         ) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Truth and prediction trimmed to their common length and common dims, with the frames trimmed; a length
    difference beyond the tolerance is refused when `strict`."""
    t, q = np.asarray(p.truth, float), np.asarray(p.pred, float)
    t = t[:, None] if t.ndim == 1 else t
    q = q[:, None] if q.ndim == 1 else q
    allowed = length_tolerance(len(t), tolerance)
    if strict and abs(len(t) - len(q)) > allowed:
        raise InputError(f"prediction '{p.uid}' has {len(q)} frames but its truth has {len(t)}: "
                         f"{abs(len(t) - len(q))} frames apart, more than the tolerance of {allowed}",
                         hint="predict the same span at the truth's frame rate, or raise --tolerance")
    t, q, trimmed = trim_pair(t, q, align)
    d = min(t.shape[1], q.shape[1])
    return t[:, :d], q[:, :d], len(t), trimmed


def _pooled_rmse(truths: list[np.ndarray], preds: list[np.ndarray], cols: slice, centred: bool = False) -> float:
    """RMSE over every frame of every utterance (optionally per-utterance mean-centred)."""
    sq, cnt = 0.0, 0
    for t, p in zip(truths, preds, strict=True):
        n = min(len(t), len(p))
        a, b = t[:n, cols], p[:n, cols]
        if centred:
            a, b = a - a.mean(0), b - b.mean(0)
        sq += float(((a - b) ** 2).sum())
        cnt += a.size
    return float(np.sqrt(sq / cnt)) if cnt else float("nan")


def _utterance_metrics(t: np.ndarray, q: np.ndarray, fps: float, audio: np.ndarray | None,
                       audio_rate_hz: float) -> dict:
    """Per-utterance metrics on rotation (and translation when present)."""
    m = M.sequence_metrics(t[:, :3], q[:, :3], fps, audio, audio_rate_hz)
    if t.shape[1] >= 6:
        per, overall = M.rmse(t[:, 3:6], q[:, 3:6])
        m["rmse_mm"], m["rmse_mm_per_axis"] = overall, per.tolist()
    return m


def _set_scores(truths: list[np.ndarray], preds: list[np.ndarray], fps: float) -> dict:
    """Pooled scores of a set of (truth, prediction) pairs."""
    rot_t, rot_p = [t[:, :3] for t in truths], [p[:, :3] for p in preds]
    pooled = M.cca_pooled(rot_t, rot_p)
    out = {
        "cca_pooled": pooled["r"], "cca_pooled_p_wilks": pooled["p_wilks"],
        "cca_per_utterance": float(np.mean([d["r"] for d in M.cca_per_utterance(rot_t, rot_p)])),
        "cca_leave_one_out": float(np.nanmean([d["r"] for d in M.cca_leave_one_out(rot_t, rot_p)]))
        if len(truths) > 1 else float("nan"),
        "rmse_deg": _pooled_rmse(truths, preds, slice(0, 3)),
        "rmse_deg_centred": _pooled_rmse(truths, preds, slice(0, 3), centred=True),
        **M.frechet_pose_and_velocity(rot_t, rot_p, fps),
        "mean_angular_speed_deg_s": float(np.mean([M.mean_angular_speed_deg_s(p, fps) for p in rot_p])),
        "diversity_across_utterances": M.mean_pairwise_rmse(rot_p),
    }
    if all(t.shape[1] >= 6 for t in truths):
        out["rmse_mm"] = _pooled_rmse(truths, preds, slice(3, 6))
    return out


def _null_predictions(pairs: list[Pair], truths: list[np.ndarray], refs: dict[str, list[np.ndarray]] | None,
                      fps: float, seed: int) -> dict[str, list[np.ndarray]]:
    """Every null's prediction for every utterance (same length and dims as the truth).

    refs None = no training reference: each utterance's nulls are built from the OTHER utterances' truths;
    a lone utterance gets `circular_shift` in place of `other_utterance`, which would be itself.
    """
    names = SINGLE_NULL_NAMES if refs is None and len(pairs) == 1 else NULL_NAMES
    out: dict[str, list[np.ndarray]] = {k: [] for k in names}
    factories: dict[str, NullFactory] = {}
    for i, (p, t) in enumerate(zip(pairs, truths, strict=True)):
        others = [truths[j] for j in range(len(pairs)) if j != i and pairs[j].subject == p.subject]
        others = others or [truths[j] for j in range(len(pairs)) if j != i]
        if refs is None:
            fac = NullFactory(others or [t], fps, seed=seed + i)
        else:
            subj = p.subject if p.subject in refs else next(iter(refs))
            if subj not in factories:
                factories[subj] = NullFactory(refs[subj], fps, seed=seed + len(factories))
            fac = factories[subj]
        for name in names:
            out[name].append(fac.make(name, t, others)[:, : t.shape[1]])
    return out


def _drop_nulls_equal_to_truth(nulls: dict[str, list[np.ndarray]], truths: list[np.ndarray], uids: list[str]
                               ) -> list[str]:
    """Remove (in place) every null that reproduces some utterance's truth; notes saying which."""
    notes = []
    for name in list(nulls):
        hit = [u for u, q, t in zip(uids, nulls[name], truths, strict=True) if equals_truth(q, t)]
        if hit:
            del nulls[name]
            notes.append(f"null {name} left out: it equals the truth of {', '.join(hit[:3])}")
    return notes


def small_sample(n_utterances: int, n_frames: int, fps: float) -> dict | None:
    """A warning (counts and message) when too few utterances or seconds are scored to trust the numbers."""
    seconds = n_frames / fps
    if n_utterances >= SMALL_SAMPLE_UTTERANCES and seconds >= SMALL_SAMPLE_SECONDS:
        return None
    return {"n_utterances": int(n_utterances), "n_frames": int(n_frames), "duration_s": float(seconds),
            "message": f"small sample: {n_utterances} utterance(s), {n_frames} frames ({seconds:.1f} s); scores, "
                       f"margins and p-values are unreliable below {SMALL_SAMPLE_UTTERANCES} utterances and "
                       f"{SMALL_SAMPLE_SECONDS:.0f} s"}


def chance_cca_per_utterance(truths: list[np.ndarray], refs: list[np.ndarray], fps: float,
                             draws: int = 20, seed: int = 0) -> dict[str, float]:
    """Per-utterance CCA of smooth random motion over many draws: how high chance reaches (mean, 95th pct)."""
    fac = NullFactory(refs, fps, seed=seed)
    vals = [M.cca_score(fac.make("smooth_random", t[:, :3], []), t[:, :3])["r"]
            for t in truths for _ in range(draws)]
    return {"mean": float(np.mean(vals)), "p95": float(np.percentile(vals, 95)), "draws": len(vals)}


def evaluate_pairs(pairs: list[Pair], *, fps: float = float(THESIS_FPS), audio_rate_hz: float = 16000.0,
                   reference: dict[str, list[np.ndarray]] | None = None,
                   train_pairs: list[Pair] | None = None, seed: int = 0, model: str = "model",
                   tolerance: int | None = None, align: str = "start", keep_nulls: dict | None = None) -> dict:
    """Score predictions and every null on the same utterances; see the module doc for the shape.

    keep_nulls, when a dict, receives per utterance index the sequences a plot draws beside the prediction:
    the best null (pooled CCA), the mean pose and the 5-95 % band of smooth random motion."""
    if not pairs:
        raise ValueError("nothing to evaluate")
    cut = [_cut(p, tolerance, align) for p in pairs]
    notes = [f"{p.uid}: truth {len(p.truth)} and prediction {len(p.pred)} frames, {k} trimmed (align {align})"
             for p, (_, _, _, k) in zip(pairs, cut, strict=True) if k]
    truths, preds = [c[0] for c in cut], [c[1] for c in cut]
    refs = {k: [np.asarray(r, float) for r in v] for k, v in reference.items()} if reference else None
    if refs is None:
        notes.append("no training reference given: nulls use the other utterances' truths (leave-one-out)")
    nulls = _null_predictions(pairs, truths, refs, fps, seed)
    notes += _drop_nulls_equal_to_truth(nulls, truths, [p.uid for p in pairs])
    if "circular_shift" in nulls:
        notes.append("one utterance and no reference: other_utterance replaced by circular_shift, and the other "
                     "nulls use this utterance's own statistics")

    utts = []
    for i, (p, (t, q, n, trimmed)) in enumerate(zip(pairs, cut, strict=True)):
        audio = p.audio
        m = _utterance_metrics(t, q, fps, audio, audio_rate_hz)
        m["cca_p_circular"] = circular_shift_p(t[:, :3], q[:, :3], lambda a, b: M.cca_score(b, a)["r"], fps,
                                               seed=seed + i)
        if p.samples is not None and len(p.samples) > 1:
            s = np.asarray(p.samples, float)[:, :n, :3]
            m["diversity_across_samples"] = M.diversity_across_samples(s)
            m["sample_std_deg"] = float(s.std(axis=0).mean())
        m.update(p.extras.get("metrics", {}))
        nm = {k: _utterance_metrics(t, nulls[k][i], fps, audio, audio_rate_hz) for k in nulls}
        if audio is not None:
            onsets = M.audio_onsets_s(audio, audio_rate_hz, fps)
            m["beat_alignment_truth"] = M.beat_alignment(M.motion_beats_s(t[:, :3], fps), onsets)
        utts.append({"uid": p.uid, "subject": p.subject, "frames": n, "trimmed_frames": trimmed, "metrics": m,
                     "nulls": nm})

    summary = _set_scores(truths, preds, fps)
    summary["diversity"] = _diversity(pairs, cut, fps)
    summary["truth"] = {"mean_angular_speed_deg_s": float(np.mean([M.mean_angular_speed_deg_s(t[:, :3], fps)
                                                                    for t in truths])),
                        "diversity_across_utterances": M.mean_pairwise_rmse([t[:, :3] for t in truths])}
    if any("diversity_across_samples" in u["metrics"] for u in utts):
        summary["diversity_across_samples"] = float(np.mean([u["metrics"]["diversity_across_samples"]
                                                             for u in utts
                                                             if "diversity_across_samples" in u["metrics"]]))
    if any("beat_alignment" in u["metrics"] for u in utts):
        summary["beat_alignment"] = float(np.nanmean([u["metrics"].get("beat_alignment", np.nan) for u in utts]))
        summary["truth"]["beat_alignment"] = float(np.nanmean([u["metrics"].get("beat_alignment_truth", np.nan)
                                                               for u in utts]))
    if train_pairs:
        tc = [_cut(p, strict=False) for p in train_pairs]
        summary["cca_train_projection"] = M.cca_fixed_projection(
            [c[0][:, :3] for c in tc], [c[1][:, :3] for c in tc], [t[:, :3] for t in truths],
            [q[:, :3] for q in preds])["r"]
    summary["nulls"] = {k: _set_scores(truths, nulls[k], fps) for k in nulls}
    ref_all = [r for v in refs.values() for r in v] if refs else truths
    summary["smooth_random_cca_per_utterance"] = chance_cca_per_utterance(truths, ref_all, fps, seed=seed)
    summary["margins"] = _margins(summary)
    summary["permutation"] = {
        "cca_pooled": pairing_permutation_p(truths, preds, lambda a, b: M.cca_pooled(
            [x[:, :3] for x in a], [x[:, :3] for x in b])["r"], True, seed=seed),
        "rmse_deg": pairing_permutation_p(truths, preds, lambda a, b: _pooled_rmse(a, b, slice(0, 3)),
                                          False, seed=seed),
    }
    summary["beats_every_null"] = {k: bool(v["margin"] > 0) for k, v in summary["margins"].items()
                                   if np.isfinite(v["margin"])}
    summary["verdict"] = verdict(summary)
    if keep_nulls is not None:
        keep_nulls.update(_plotted_nulls(summary, nulls, truths, ref_all, fps, seed))
    n_frames = int(sum(c[2] for c in cut))
    small = small_sample(len(pairs), n_frames, fps)
    if small:
        notes.append(small["message"])
    return {"model": model, "fps": fps, "utterances": utts, "summary": summary, "how": HOW, "notes": notes,
            "n_utterances": len(pairs), "n_frames": n_frames, "small_sample": small}


def _diversity(pairs: list[Pair], cut: list[tuple[np.ndarray, np.ndarray, int, int]], fps: float) -> dict:
    """Across-sample spread vs the truth's variation and Fréchet distances (learning.diversity)."""
    truths, preds = [c[0] for c in cut], [c[1] for c in cut]
    samples = [np.asarray(p.samples, float)[:, :n, : t.shape[1]] for p, (t, _, n, _) in zip(pairs, cut, strict=True)
               if p.samples is not None and len(p.samples) > 1]
    if len(samples) != len(pairs):
        return diversity.spread(truths, preds, None, fps)
    out = diversity.spread(truths, preds, samples, fps)
    out["rmse_deg_sample_mean"] = _pooled_rmse(truths, [s.mean(axis=0) for s in samples], slice(0, 3))
    out["rmse_deg_per_sample"] = _pooled_rmse([t for t, s in zip(truths, samples, strict=True) for _ in s],
                                              [x for s in samples for x in s], slice(0, 3))
    return out


BAND_DRAWS = 20   # smooth-random draws per utterance behind the shaded chance band of a plot


def _plotted_nulls(summary: dict, nulls: dict[str, list[np.ndarray]], truths: list[np.ndarray],
                   reference: list[np.ndarray], fps: float, seed: int) -> dict[int, dict[str, np.ndarray]]:
    """Per utterance index: the best null on pooled CCA, the mean pose, and the 5th / 95th percentile per
    frame of BAND_DRAWS smooth random motions (what a plot draws to judge the prediction against chance)."""
    best = summary["margins"].get("cca_pooled", {}).get("best_null", "")
    fac = NullFactory(reference, fps, seed=seed + 7919)
    out: dict[int, dict[str, np.ndarray]] = {}
    for i, t in enumerate(truths):
        seqs: dict[str, np.ndarray] = {}
        if best and best in nulls:
            seqs[f"best:{best}"] = np.asarray(nulls[best][i], float)
        if "mean_pose" in nulls:
            seqs["mean_pose"] = np.asarray(nulls["mean_pose"][i], float)
        draws = np.stack([fac.make("smooth_random", t, [])[:, : t.shape[1]] for _ in range(BAND_DRAWS)])
        seqs["smooth_random_lo"], seqs["smooth_random_hi"] = np.percentile(draws, [5, 95], axis=0)
        out[i] = seqs
    return out


def null_wins(u: dict) -> list[str]:
    """The nulls that score this utterance at least as well as the model (per-utterance CCA or RMSE deg)."""
    m, wins = u["metrics"], []
    for name, n in u["nulls"].items():
        cca, rmse = n.get("cca_per_utterance"), n.get("rmse_deg")
        if (cca is not None and m.get("cca_per_utterance") is not None and cca >= m["cca_per_utterance"]) or \
                (rmse is not None and m.get("rmse_deg") is not None and rmse <= m["rmse_deg"]):
            wins.append(name)
    return wins


def verdict(summary: dict) -> dict:
    """One line judging a run against chance, and whether it passes (ahead of every null on pooled CCA with
    permutation p < 0.05), from a summary's margins, p-values and the smooth-random chance level."""
    parts, ok = [], False
    m = summary.get("margins", {}).get("cca_pooled")
    p = summary.get("permutation", {}).get("cca_pooled", {}).get("p")
    p_txt = f", p = {p:.3g}" if p is not None and np.isfinite(p) else ""
    if m and np.isfinite(m["margin"]):
        ok = bool(m["margin"] > 0 and (p is None or not np.isfinite(p) or p < 0.05))
        parts.append(f"beats every null on pooled CCA ({m['margin']:+.2f}{p_txt})" if m["margin"] > 0 else
                     f"does not beat {m['best_null']} on pooled CCA ({m['margin']:+.2f}{p_txt})")
    r = summary.get("margins", {}).get("rmse_deg")
    if r and np.isfinite(r["margin"]):
        parts.append(f"beats every null on RMSE ({r['margin']:+.2f} deg)" if r["margin"] > 0 else
                     f"RMSE does not beat {r['best_null']} ({r['margin']:+.2f} deg)")
    sr, cu = summary.get("smooth_random_cca_per_utterance"), summary.get("cca_per_utterance")
    if sr and cu is not None and np.isfinite(cu):
        parts.append(f"per-utterance CCA {'beats' if cu > sr['mean'] else 'does not beat'} smooth random motion "
                     f"({cu:.2f} vs {sr['mean']:.2f})")
    return {"line": "; ".join(parts) or "not enough to judge", "pass": ok}


def _margins(summary: dict) -> dict:
    """Margin of each headline score over the best null."""
    out = {}
    for key, higher in (("cca_pooled", True), ("cca_per_utterance", True), ("cca_leave_one_out", True),
                        ("rmse_deg", False), ("rmse_deg_centred", False), ("rmse_mm", False)):
        # Fréchet distances are left out on purpose: nulls made of real motion (another utterance, time
        # reversal) have the true distribution by construction, so "beating" them there means nothing.
        if key not in summary:
            continue
        out[key] = margin(summary[key], {k: v.get(key) for k, v in summary["nulls"].items()}, higher)
    return out


def compact(result: dict) -> dict:
    """The JSON shape of `headpose evaluate --json`: per utterance metrics + nulls, and the summary."""
    keep = ("rmse_deg", "rmse_deg_centred", "pearson_r", "cca_per_utterance", "rmse_mm", "cca_p_wilks",
            "cca_p_circular", "beat_alignment", "mean_angular_speed_deg_s", "diversity_across_samples")
    utts = []
    for u in result["utterances"]:
        utts.append({"uid": u["uid"], "subject": u["subject"], "frames": u["frames"],
                     "trimmed_frames": u.get("trimmed_frames", 0),
                     "metrics": {k: u["metrics"][k] for k in keep if k in u["metrics"]},
                     "nulls": {n: {k: m[k] for k in keep if k in m} for n, m in u["nulls"].items()}})
    return json_safe({"model": result["model"], "fps": result["fps"], "utterances": utts, "summary": result["summary"],
                      "repeats": result.get("repeats", []), "notes": result["notes"], "how": result["how"],
                      "n_utterances": result["n_utterances"], "n_frames": result["n_frames"],
                      "small_sample": result.get("small_sample")})


def json_safe(o):
    """NaN/inf -> None and numpy -> Python, recursively (strict JSON)."""
    if isinstance(o, dict):
        return {k: json_safe(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [json_safe(v) for v in o]
    if isinstance(o, np.ndarray):
        return json_safe(o.tolist())
    if isinstance(o, np.generic):
        o = o.item()
    if isinstance(o, float) and not np.isfinite(o):
        return None
    return o


# ----------------------------------------------------------------------------------------------- runs

def _pose_columns(run) -> list[int]:
    """Indices of nod, yaw, roll (and tx, ty, tz when predicted) in a run's target vector."""
    from learning.predict import _rotation_columns

    rot = _rotation_columns(run)
    width = int(sum(int(w) for w in run.config["target_widths"]))
    return rot + [c for c in range(rot[-1] + 1, rot[-1] + 4) if c < width] if len(rot) == 3 else rot


def _run_pairs(run, corpus_path: str, split: str, samples: int, seed: int, with_audio: bool) -> list[Pair]:
    """Truth/prediction pairs of a run over one corpus split (CVAE: the first sample is the prediction); with
    the audio, the scored (drawn) pairs also carry the face PCA coefficients: the corpus's as the truth's, the
    run's own as the prediction's when it predicts them (a joint model)."""
    from learning.corpus_reader import Corpus
    from learning.predict import named_outputs, predict_corpus

    res = predict_corpus(run, corpus_path, split, samples=samples, seed=seed)
    cols = _pose_columns(run)
    pairs = []
    with Corpus(corpus_path) as c:
        for uid, r in res.items():
            pred = np.asarray(r["pred"], float)
            samp = pred[..., cols] if pred.ndim == 3 else None
            audio = None
            if with_audio:
                try:
                    audio = c.array(uid, "audio").reshape(-1)
                except Exception:  # noqa: BLE001 - audio is optional for scoring
                    audio = None
            face_pred = named_outputs(run, pred).get("pca") if with_audio else None
            face_truth = c.array(uid, "pca") if with_audio and c.has(uid, "pca") else None
            pairs.append(Pair(uid=uid, truth=np.asarray(r["truth"], float)[:, cols],
                              pred=(samp[0] if samp is not None else pred[:, cols]), subject=r["subject"],
                              samples=samp, audio=audio, face_truth=face_truth, face_pred=face_pred))
    return pairs


def evaluate_run(run_dir: str, corpus_path: str, split: str = "test", samples: int | None = None,
                 seed: int = 0, ctx=None) -> dict:
    """Predict a run's held-out utterances and score them beside every null (training split = reference)."""
    return evaluate_run_pairs(run_dir, corpus_path, split, samples, seed, ctx)[0]


def evaluate_run_pairs(run_dir: str, corpus_path: str, split: str = "test", samples: int | None = None,
                       seed: int = 0, ctx=None) -> tuple[dict, list[Pair]]:
    """evaluate_run, also returning the scored sequences (for plots and animations)."""
    from learning.corpus_reader import Corpus
    from learning.predict import load_run

    report = ctx.report if ctx is not None else (lambda f, m="": None)
    report(0.0, "loading run")
    run = load_run(run_dir)
    is_cvae = run.arch == "cvae"
    n_samples = samples if samples is not None else (100 if is_cvae else 1)
    with Corpus(corpus_path) as c:
        fps = float(parse_rate(c.fps))  # the exact table rate ("59.94" is 60000/1001)
        rate = float(c.audio_rate_hz)
    report(0.1, f"predicting {split}")
    pairs = _run_pairs(run, corpus_path, split, n_samples, seed, with_audio=True)
    if not pairs:
        from geometry.errors import InputError

        raise InputError(f"split '{split}' has no utterances this run can predict", path=corpus_path,
                         hint="check the run's subject/role and the corpus splits")
    report(0.5, "predicting train (reference + CCA projection)")
    train = _run_pairs(run, corpus_path, "train", 1, seed, with_audio=False)
    reference: dict[str, list[np.ndarray]] = {}
    for p in train:
        reference.setdefault(p.subject, []).append(np.asarray(p.truth, float))
    report(0.8, "scoring")
    drawn: dict[int, dict[str, np.ndarray]] = {}
    result = evaluate_pairs(pairs, fps=fps, audio_rate_hz=rate, reference=reference or None,
                            train_pairs=train or None, seed=seed, model=str(run.config.get("model", "model")),
                            keep_nulls=drawn)
    for i, p in enumerate(pairs):
        p.nulls = drawn.get(i, {})
    result["run"] = str(run_dir)
    result["corpus"] = str(corpus_path)
    result["split"] = split
    result["config"] = run.config
    result["repeats"] = corpus_repeats(corpus_path, {p.subject for p in pairs}, _pose_columns(run)[:3])
    if is_cvae:
        result["notes"].append(f"CVAE: {n_samples} samples per utterance; metrics score the first sample")
    report(1.0, "evaluated")
    return result, pairs


def corpus_repeats(corpus_path: str, subjects: set[str], rot_cols: list[int]) -> list[dict]:
    """Repeated-transcript comparison over every split of the corpus for these subjects (Table 6.5)."""
    from learning.corpus_reader import Corpus
    from learning.repeats import repeated_transcripts

    items = []
    with Corpus(corpus_path) as c:
        for uid, u in c.utterances.items():
            if u.subject in subjects and u.role == "speaker" and u.transcript:
                items.append({"uid": uid, "subject": u.subject, "transcript": u.transcript,
                              "pose": c.array(uid, "pose")[:, rot_cols]})
    return repeated_transcripts(items)
