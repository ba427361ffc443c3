"""Scoring a served real-vs-fake study: per fake condition against real, d′ with bootstrap intervals, per rater.

A trial is one rater's answer ("real" | "fake") to one clip whose condition is "real" (ground truth) or the
name of a model run (a prediction). For each fake condition c the signal trials are the answers to c's clips
and the noise trials the answers to the real clips: hit = "fake" to a c clip, miss = "real" to it, false
alarm = "fake" to a real clip, correct reject = "real" to it. Rates, Z and d′ follow `learning.study`
(equal-variance model; log-linear correction (count + 0.5)/(trials + 1) of both rates when one is 0 or 1),
vectorised here so that thousands of bootstrap resamples stay cheap. Two 95 % percentile intervals:
resampling raters (with all their answers) and resampling utterances (each with its real and fake clips).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from scipy.stats import norm

from learning.study import StudyCounts, score_counts

REAL = "real"
ANSWERS = ("real", "fake")
DEFAULT_BOOTSTRAP = 2000
FAST_FRACTION = 0.9      # an answer given before 90 % of the clip had been watched counts as "faster than the clip"


@dataclass(frozen=True)
class Trial:
    """One answer: who, which clip (its condition and utterance), what, and how long they had watched (ms)."""

    rater: str
    clip: str
    condition: str
    utterance: str
    answer: str
    watched_ms: float = float("nan")
    clip_ms: float = float("nan")


def d_prime_counts(hits: np.ndarray, n_signal: np.ndarray, fas: np.ndarray, n_noise: np.ndarray) -> dict:
    """Vectorised d′ of count arrays, with `learning.study`'s rule: when a rate is 0 or 1 (or a class is empty)
    both rates get (count + 0.5) / (trials + 1). Returns arrays hit_rate, false_alarm_rate, z_hit,
    z_false_alarm, d_prime, corrected (NaN d′ where a class has no trials)."""
    h, ns = np.asarray(hits, float), np.asarray(n_signal, float)
    f, nn = np.asarray(fas, float), np.asarray(n_noise, float)
    with np.errstate(divide="ignore", invalid="ignore"):
        hr, fr = h / ns, f / nn
        corrected = (hr <= 0) | (hr >= 1) | (fr <= 0) | (fr >= 1)
        hr = np.where(corrected, (h + 0.5) / (ns + 1), hr)
        fr = np.where(corrected, (f + 0.5) / (nn + 1), fr)
    zh, zf = norm.ppf(hr), norm.ppf(fr)
    d = np.where((ns > 0) & (nn > 0), zh - zf, np.nan)
    return {"hit_rate": hr, "false_alarm_rate": fr, "z_hit": zh, "z_false_alarm": zf, "d_prime": d,
            "corrected": corrected}


def counts(trials: Iterable[Trial], condition: str) -> StudyCounts:
    """Hit / miss / false alarm / correct reject of one fake condition against the real clips."""
    t = list(trials)
    sig = [x.answer for x in t if x.condition == condition]
    noise = [x.answer for x in t if x.condition == REAL]
    return StudyCounts(hits=sig.count("fake"), misses=sig.count("real"), false_alarms=noise.count("fake"),
                       correct_rejects=noise.count("real"))


def _tallies(trials: list[Trial], condition: str, key: str, names: list[str]) -> np.ndarray:
    """Per group (rater or utterance, in `names` order): [fake answers to c, trials of c, fake to real, real trials]."""
    index = {n: i for i, n in enumerate(names)}
    out = np.zeros((len(names), 4))
    for x in trials:
        g = index[getattr(x, key)]
        if x.condition == condition:
            out[g, 0] += x.answer == "fake"
            out[g, 1] += 1
        elif x.condition == REAL:
            out[g, 2] += x.answer == "fake"
            out[g, 3] += 1
    return out


def bootstrap_ci(tallies: np.ndarray, n_boot: int = DEFAULT_BOOTSTRAP, seed: int = 0,
                 level: float = 0.95) -> list[float] | None:
    """Percentile interval of d′ over resamples (with replacement) of the rows of `tallies` (G x 4)."""
    g = len(tallies)
    if g < 2 or n_boot < 1:
        return None
    idx = np.random.default_rng(seed).integers(0, g, size=(n_boot, g))
    s = tallies[idx].sum(axis=1)                                  # n_boot x 4
    d = d_prime_counts(s[:, 0], s[:, 1], s[:, 2], s[:, 3])["d_prime"]
    d = d[np.isfinite(d)]
    if len(d) == 0:
        return None
    a = (1 - level) / 2
    return [float(np.quantile(d, a)), float(np.quantile(d, 1 - a))]


def score_condition(trials: list[Trial], condition: str, n_boot: int = DEFAULT_BOOTSTRAP, seed: int = 0) -> dict:
    """Counts, rates, Z, d′ (the existing scorer) and the two bootstrap intervals of one fake condition."""
    c = counts(trials, condition)
    if c.n_signal == 0 or c.n_noise == 0:
        return {"condition": condition, "counts": _count_dict(c), "d_prime": None,
                "note": "no answers to this condition's clips or to the real clips yet"}
    out = score_counts(c)
    out["condition"] = condition
    raters = sorted({x.rater for x in trials})
    utts = sorted({x.utterance for x in trials if x.condition in (condition, REAL)})
    out["ci95"] = {"raters": bootstrap_ci(_tallies(trials, condition, "rater", raters), n_boot, seed),
                   "clips": bootstrap_ci(_tallies(trials, condition, "utterance", utts), n_boot, seed + 1)}
    out["n_raters"], out["n_utterances"], out["n_bootstrap"] = len(raters), len(utts), int(n_boot)
    return out


def _count_dict(c: StudyCounts) -> dict[str, int]:
    """StudyCounts as the JSON dict learning.study uses."""
    return {"hits": c.hits, "misses": c.misses, "false_alarms": c.false_alarms, "correct_rejects": c.correct_rejects}


def rater_summary(trials: list[Trial], conditions: list[str], n_clips: int) -> list[dict]:
    """Per rater: answers, completion, d′ per fake condition, and the two flags (too fast, always the same)."""
    rows = []
    for r in sorted({x.rater for x in trials}):
        mine = [x for x in trials if x.rater == r]
        answers = {x.answer for x in mine}
        d = {}
        for c in conditions:
            k = counts(mine, c)
            d[c] = float(d_prime_counts(k.hits, k.n_signal, k.false_alarms, k.n_noise)["d_prime"]) \
                if k.n_signal and k.n_noise else None
        fast = [x for x in mine if np.isfinite(x.watched_ms) and np.isfinite(x.clip_ms)
                and x.watched_ms < FAST_FRACTION * x.clip_ms]
        flags = []
        if len(mine) >= 2 and len(answers) == 1:
            flags.append(f"always '{next(iter(answers))}'")
        if fast and len(fast) * 2 >= len(mine):
            flags.append("faster than the clip")
        rows.append({"rater": r, "answers": len(mine), "complete": len(mine) >= n_clips, "d_prime": d,
                     "fake_answers": sum(x.answer == "fake" for x in mine), "answers_before_clip_end": len(fast),
                     "flags": flags})
    return rows


def score_study(trials: list[Trial], conditions: list[str], n_clips: int, n_boot: int = DEFAULT_BOOTSTRAP,
                seed: int = 0) -> dict:
    """The whole study: per fake condition (counts, rates, Z, d′, intervals), per rater, and the table layout."""
    fake = [c for c in conditions if c != REAL]
    per = {c: score_condition(trials, c, n_boot, seed) for c in fake}
    return {"conditions": per, "raters": rater_summary(trials, fake, n_clips), "n_answers": len(trials),
            "n_raters": len({x.rater for x in trials}), "n_clips": n_clips, "table_6_11": table_6_11(per)}


def table_6_11(per: dict[str, dict]) -> list[dict]:
    """The published layout: one row per outcome (Correct Reject, False Alarm, Hit, Miss) with each condition's
    probability, then d′, zH and zFA (thesis Tables 6.11 and 6.12)."""
    rows = []
    keys = [("Correct Reject", "correct_reject"), ("False Alarm", "false_alarm"), ("Hit", "hit"), ("Miss", "miss")]
    for label, k in keys:
        rows.append({"row": label, **{c: (s["rates"][k] if s.get("rates") else None) for c, s in per.items()}})
    for label, k in (("d'", "d_prime"), ("zH", "z_hit"), ("zFA", "z_false_alarm")):
        rows.append({"row": label, **{c: s.get(k) for c, s in per.items()}})
    return rows
