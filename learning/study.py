"""Real-vs-fake user study: randomised stimulus sets, response scoring, d′ (signal detection theory).

The signal is a predicted ("fake") clip, the noise a ground-truth ("real") clip. A participant sees one
clip at a time and answers "real" or "fake". Hit = "fake" to a fake, miss = "real" to a fake, false alarm =
"fake" to a real, correct reject = "real" to a real. Equal-variance model: d′ = Z(hit rate) − Z(false-alarm
rate), Z the inverse normal CDF. Rates of exactly 0 or 1 would give infinite Z, so then the log-linear
correction is applied to both rates: (count + 0.5) / (trials + 1) (Hautus 1995).
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.stats import norm

from geometry.errors import InputError

# Published normalised preferences (truth, prediction), thesis Table 8.13.
PUBLISHED_PREFERENCE = [
    ("Taylor et al. 2017 (published)", 0.46, 0.54),
    ("Karras et al. 2017 (published)", 0.77, 0.23),
    ("Greenwood 2018 thesis, joint model (published)", 0.53, 0.46),
]
DEFAULT_ASSUMED_TRIALS = 100


@dataclass
class StudyCounts:
    """Response counts of a real-vs-fake study."""

    hits: int
    misses: int
    false_alarms: int
    correct_rejects: int

    @property
    def n_signal(self) -> int:
        """Fake trials."""
        return self.hits + self.misses

    @property
    def n_noise(self) -> int:
        """Real trials."""
        return self.false_alarms + self.correct_rejects


def z(p: float) -> float:
    """Inverse standard-normal CDF."""
    return float(norm.ppf(p))


def _needs_correction(h: float, f: float) -> bool:
    """Whether a rate is at 0 or 1 (infinite Z)."""
    return h <= 0.0 or h >= 1.0 or f <= 0.0 or f >= 1.0


def d_prime_from_rates(hit_rate: float, false_alarm_rate: float, n_signal: int | None = None,
                       n_noise: int | None = None) -> dict:
    """d′, Z(hit), Z(FA) from rates; log-linear correction when a rate is 0 or 1.

    Without trial counts the correction assumes DEFAULT_ASSUMED_TRIALS per class and says so.
    """
    for name, v in (("hit rate", hit_rate), ("false-alarm rate", false_alarm_rate)):
        if not 0.0 <= v <= 1.0 or not np.isfinite(v):
            raise InputError(f"{name} {v} is not a probability", hint="give a value between 0 and 1")
    h, f = float(hit_rate), float(false_alarm_rate)
    correction = "none"
    if _needs_correction(h, f):
        ns = n_signal or DEFAULT_ASSUMED_TRIALS
        nn = n_noise or DEFAULT_ASSUMED_TRIALS
        h = (h * ns + 0.5) / (ns + 1)
        f = (f * nn + 0.5) / (nn + 1)
        assumed = "" if (n_signal and n_noise) else f", {DEFAULT_ASSUMED_TRIALS} trials per class assumed"
        correction = f"log-linear (count+0.5)/(trials+1){assumed}"
    zh, zf = z(h), z(f)
    return {"d_prime": zh - zf, "z_hit": zh, "z_false_alarm": zf, "hit_rate": h, "false_alarm_rate": f,
            "correction": correction, "model": "equal-variance Gaussian, d' = Z(H) - Z(FA)"}


def score_counts(c: StudyCounts) -> dict:
    """Rates, Z scores, d′ and the normalised preference of a study's counts."""
    if c.n_signal == 0 or c.n_noise == 0:
        raise InputError("the responses need both real and fake trials to score d'",
                         hint="add responses to real (ground truth) and fake (predicted) clips")
    rates = {"hit": c.hits / c.n_signal, "miss": c.misses / c.n_signal,
             "false_alarm": c.false_alarms / c.n_noise, "correct_reject": c.correct_rejects / c.n_noise}
    out = d_prime_from_rates(rates["hit"], rates["false_alarm"], c.n_signal, c.n_noise)
    out.update({"counts": {"hits": c.hits, "misses": c.misses, "false_alarms": c.false_alarms,
                           "correct_rejects": c.correct_rejects},
                "rates": rates, "preference": preference(rates)})
    return out


def preference(rates: dict[str, float]) -> dict[str, float]:
    """Normalised preference (Table 8.13): truth = (CR + hit)/2 (told apart), prediction = (FA + miss)/2."""
    return {"truth": (rates["correct_reject"] + rates["hit"]) / 2,
            "prediction": (rates["false_alarm"] + rates["miss"]) / 2}


def preference_table(rates: dict[str, float] | None = None) -> list[dict]:
    """This study's normalised preference (if any) beside the published ones."""
    rows = [{"method": m, "truth": t, "prediction": p, "how": "published, thesis Table 8.13"}
            for m, t, p in PUBLISHED_PREFERENCE]
    if rates is not None:
        pr = preference(rates)
        rows.append({"method": "this study", **pr, "how": "(CR+hit)/2 and (FA+miss)/2 of this study's rates"})
    return rows


# ----------------------------------------------------------------------------------------------- responses

def _label(v: str, path: Path, line: int, column: str) -> str:
    """Normalise a real/fake label."""
    s = str(v).strip().lower()
    if s in ("real", "r", "true", "truth", "ground_truth", "gt"):
        return "real"
    if s in ("fake", "f", "false", "pred", "prediction", "predicted"):
        return "fake"
    raise InputError(f"line {line}: {column} {v!r} is neither 'real' nor 'fake'", path=str(path),
                     hint="use real/fake in the kind and response columns")


def read_responses(path: str | Path) -> list[dict]:
    """Rows of a responses CSV with columns kind (real|fake) and response (real|fake) (+ anything else)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("responses file not found", path=str(path), hint="give the CSV a session wrote")
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        cols = [c.strip().lower() for c in (reader.fieldnames or [])]
        if "kind" not in cols or "response" not in cols:
            raise InputError(f"needs columns 'kind' and 'response', found {cols}", path=str(path),
                             hint="one row per trial: kind = real|fake (shown), response = real|fake")
        rows = []
        for i, raw in enumerate(reader, start=2):
            row = {k.strip().lower(): v for k, v in raw.items() if k is not None}
            if not (row.get("response") or "").strip():
                continue
            row["kind"] = _label(row["kind"], path, i, "kind")
            row["response"] = _label(row["response"], path, i, "response")
            rows.append(row)
    if not rows:
        raise InputError("no answered trials", path=str(path), hint="the file has a header but no responses")
    return rows


def count_responses(rows: list[dict]) -> StudyCounts:
    """Hit / miss / false alarm / correct reject counts of response rows."""
    k = np.array([r["kind"] for r in rows])
    a = np.array([r["response"] for r in rows])
    return StudyCounts(hits=int(((k == "fake") & (a == "fake")).sum()),
                       misses=int(((k == "fake") & (a == "real")).sum()),
                       false_alarms=int(((k == "real") & (a == "fake")).sum()),
                       correct_rejects=int(((k == "real") & (a == "real")).sum()))


def write_responses(path: str | Path, rows: list[dict]) -> None:
    """Write response rows (participant, trial, stimulus, kind, response, seconds) to CSV."""
    cols = ["participant", "trial", "stimulus", "kind", "response", "seconds"]
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)


# ----------------------------------------------------------------------------------------------- building

def build_study(real: list[str], fake: list[str], seed: int = 0, repeats: int = 1) -> list[dict]:
    """A randomised trial list of real and fake clips (each shown `repeats` times), seeded."""
    if not real or not fake:
        raise InputError("a study needs at least one real and one fake clip",
                         hint="render ground-truth and predicted animations first (headpose study build)")
    items = [{"stimulus": str(p), "kind": "real"} for p in real] + \
            [{"stimulus": str(p), "kind": "fake"} for p in fake]
    items = items * max(int(repeats), 1)
    order = np.random.default_rng(seed).permutation(len(items))
    return [{"trial": i + 1, **items[j]} for i, j in enumerate(order)]


def save_study(path: str | Path, trials: list[dict], seed: int, note: str = "") -> None:
    """Write the study manifest (JSON): trials in presentation order, seed, and how it was built."""
    Path(path).write_text(json.dumps({"schema": "headpose-study/1", "seed": seed, "note": note,
                                      "trials": trials}, indent=1), encoding="utf-8")


def load_study(path: str | Path) -> dict:
    """Read a study manifest written by save_study."""
    path = Path(path)
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"cannot read the study manifest ({e})", path=str(path),
                         hint="build one with `headpose study build`") from e
    if d.get("schema") != "headpose-study/1" or not isinstance(d.get("trials"), list):
        raise InputError("not a study manifest", path=str(path), hint="build one with `headpose study build`")
    return d
