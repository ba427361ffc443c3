"""HTML evaluation report: model vs every null, published numbers, per-utterance tables, plots as PNG.

The plots are drawn with numpy + OpenCV (no plotting library needed): for each utterance nod / yaw / roll
(and translation) over the full utterance in real units, ground truth against prediction, the time-domain
audio underneath, and the spread of generative samples when there are any. Every table says how its
numbers were computed. The report is one .html file plus a folder of PNGs beside it.
"""

from __future__ import annotations

import html
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import cv2
import numpy as np

from app.jobs.stage import StageResult, StageSettings, read_record, save_record

REPORT = Path("exports") / "report" / "report.html"
HEADLINE = ("cca_pooled", "rmse_deg", "cca_per_utterance")


@dataclass
class Settings(StageSettings):
    """project.toml [stages.report]: run folders (empty: every run of the project), the corpus (None: the
    project's; standalone: each run's own), the .html to write (None: exports/report/report.html), the split,
    samples per utterance for generative models, the seed of the random nulls."""

    TABLE: ClassVar[str] = "report"
    runs: list[str] = field(default_factory=list)
    corpus: str | None = None
    out: str | None = None
    split: str = "test"
    samples: int | None = None
    seed: int = 0


@dataclass
class Result(StageResult):
    """The report written and each run's headline scores (pooled CCA, RMSE deg, per-utterance CCA)."""

    report: str = ""
    runs: dict[str, dict[str, Any]] = field(default_factory=dict)
    split: str = "test"
    note: str = ""


def run(ctx, project: Any, settings: Settings | None = None) -> Result:
    """The stage contract: evaluate every run beside the nulls and write the HTML report."""
    from geometry.errors import InputError

    st = settings if settings is not None else Settings.for_project(project)
    names = run_names(st.runs, project)
    corpus = st.corpus
    if corpus is None and project is not None:
        from app.jobs.corpus import corpus_file

        corpus = str(corpus_file(project))
    if st.out is None and project is None:
        raise InputError("a report needs an output file", hint="give --out REPORT.html")
    out = Path(st.out) if st.out else Path(project.root) / REPORT
    split = review_split(corpus) if st.split == "test" and corpus is not None else st.split
    note = "" if split == st.split else (
        f"the test split holds no speaker utterance (too few in this corpus to hold speech out of every split): "
        f"scored on the {split} split, which also chose the epochs")
    res = report_runs(ctx, names, corpus, out, split=split, samples=st.samples, seed=st.seed)
    heads = {n: {k: r["summary"].get(k) for k in HEADLINE} for n, r in res["results"].items()}
    return save_record(project, "report", Result(report=res["report"], runs=heads, split=split, note=note))


def review_split(corpus: str | Path) -> str:
    """The split a review scores: the held-out test split, or validation when test holds no speaker utterance
    (a corpus too small to hold speech out of every split)."""
    from geometry.errors import InputError
    from learning.corpus_reader import Corpus

    with Corpus(corpus) as c:
        for split in ("test", "val"):
            try:
                if any(c.utterances[u].role == "speaker" for u in c.split(split)):
                    return split
            except InputError:      # an empty or missing split: try the next
                continue
    return "test"      # nothing to score anywhere: the evaluation says so


def load(project: Any) -> Result | None:
    """The last report written through the stage (None when none, or its file is gone)."""
    res = read_record(project, "report", Result)
    return res if res is not None and Path(res.report).is_file() else None


def run_names(run_dirs: list[str], project: Any) -> dict[str, str]:
    """{name: folder} of the runs to score: the folders given (named by their folder, primed when two share
    a name), else every run of the project (InputError when there is none)."""
    from geometry.errors import InputError

    if not run_dirs and project is not None:
        from app.jobs.train import RUNS, runs

        found = runs(project)
        if not found:
            raise InputError("no trained run yet", path=str(Path(project.root) / RUNS),
                             hint="run the Training stage first")
        return found
    if not run_dirs:
        raise InputError("no run to score", hint="give one or more RUN_DIR folders")
    names: dict[str, str] = {}
    for rd in run_dirs:
        name = Path(rd).resolve().name
        while name in names:
            name += "'"
        names[name] = str(rd)
    return names

# Published numbers (thesis Tables 6.3, 6.13, 8.12), each with how it was computed there.
PUBLISHED = [
    {"source": "Ding et al. 2014", "cca": 0.561, "rmse_deg": None,
     "how": "published best CCA (thesis Table 6.3/6.13); fitting protocol not comparable"},
    {"source": "Ding et al. 2015", "cca": 0.711, "rmse_deg": 0.775,
     "how": "published best; RMSE possibly on standardised angles (thesis Table 6.3)"},
    {"source": "Haag & Shimodaira 2016", "cca": 0.390, "rmse_deg": None,
     "how": "local CCA over 300-frame windows at 120 fps (thesis Table 6.3)"},
    {"source": "Greenwood 2018 thesis, speaker BLSTM", "cca": 0.96, "rmse_deg": None,
     "how": "CCA fitted per test utterance, best value reported (thesis Table 6.13)"},
]
PUBLISHED_SHAPE = [
    {"source": "Taylor et al. 2017", "pixels": 3.9, "mm": 1.5, "how": "thesis Table 8.12 (12 mm iris = 30 px)"},
    {"source": "Greenwood 2018 thesis, joint model", "pixels": 4.4, "mm": 1.7, "how": "thesis Table 8.12"},
]
AXES = ("nod (deg)", "yaw (deg)", "roll (deg)", "tx (mm)", "ty (mm)", "tz (mm)")
TRUTH_BGR, PRED_BGR, BAND_BGR, AUDIO_BGR = (40, 40, 40), (40, 90, 230), (200, 215, 250), (205, 205, 205)


# ----------------------------------------------------------------------------------------------- plots

def _ticks(lo: float, hi: float, n: int = 4) -> np.ndarray:
    """Round tick values covering [lo, hi]."""
    span = max(hi - lo, 1e-9)
    step = 10 ** np.floor(np.log10(span / n))
    for m in (1, 2, 5, 10):
        if span / (m * step) <= n:
            step *= m
            break
    return np.arange(np.ceil(lo / step) * step, hi + 1e-9, step)


def line_plot(t_s: np.ndarray, series: list[tuple[np.ndarray, tuple[int, int, int], str]], ylabel: str,
              size: tuple[int, int] = (900, 170), band: tuple[np.ndarray, np.ndarray] | None = None,
              audio: np.ndarray | None = None) -> np.ndarray:
    """One panel (BGR image): curves over time with axes, ticks, legend; optional sample band and waveform."""
    w, h = size
    left, right, top, bottom = 70, 12, 10, 26
    img = np.full((h, w, 3), 255, np.uint8)
    vals = [s[0] for s in series] + ([band[0], band[1]] if band is not None else [])
    finite = np.concatenate([v[np.isfinite(v)] for v in vals]) if vals else np.zeros(1)
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    pad = 0.08 * max(hi - lo, 1e-6)
    lo, hi = lo - pad, hi + pad
    t0, t1 = float(t_s[0]), float(t_s[-1]) if len(t_s) > 1 else float(t_s[0]) + 1

    def X(t):
        return left + (np.asarray(t) - t0) / max(t1 - t0, 1e-9) * (w - left - right)

    def Y(v):
        return top + (hi - np.asarray(v)) / (hi - lo) * (h - top - bottom)

    if audio is not None and len(audio):
        a = np.asarray(audio, float)
        a = a / (np.abs(a).max() + 1e-12)
        ta = np.linspace(t0, t1, len(a))
        cols = np.clip(X(ta).astype(int), left, w - right - 1)
        mid, amp = (top + h - bottom) / 2, (h - top - bottom) / 2 * 0.9
        mx = np.full(w, -np.inf)
        mn = np.full(w, np.inf)
        np.maximum.at(mx, cols, a)
        np.minimum.at(mn, cols, a)
        for c in np.nonzero(np.isfinite(mx))[0]:
            cv2.line(img, (int(c), int(mid - amp * mx[c])), (int(c), int(mid - amp * mn[c])), AUDIO_BGR, 1)
    for v in _ticks(lo, hi):
        y = int(Y(v))
        cv2.line(img, (left, y), (w - right, y), (235, 235, 235), 1)
        cv2.putText(img, f"{v:g}", (4, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (90, 90, 90), 1, cv2.LINE_AA)
    for v in _ticks(t0, t1, 8):
        x = int(X(v))
        cv2.line(img, (x, h - bottom), (x, h - bottom + 4), (90, 90, 90), 1)
        cv2.putText(img, f"{v:g}s", (x - 10, h - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.36, (90, 90, 90), 1, cv2.LINE_AA)
    if band is not None:
        poly = np.concatenate([np.stack([X(t_s), Y(band[1])], 1), np.stack([X(t_s), Y(band[0])], 1)[::-1]])
        cv2.fillPoly(img, [np.round(poly).astype(np.int32)], BAND_BGR, cv2.LINE_AA)
    for y_vals, col, _ in series:
        ok = np.isfinite(y_vals)
        pts = np.stack([X(t_s[ok]), Y(y_vals[ok])], 1)
        cv2.polylines(img, [np.round(pts * 4).astype(np.int32)], False, col, 2, cv2.LINE_AA, shift=2)
    cv2.rectangle(img, (left, top), (w - right, h - bottom), (150, 150, 150), 1)
    cv2.putText(img, ylabel, (left + 6, top + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (30, 30, 30), 1, cv2.LINE_AA)
    x = w - right - 10
    for _, col, label in reversed(series):
        (tw, _), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, 0.42, 1)
        x -= tw + 26
        cv2.line(img, (x, top + 10), (x + 16, top + 10), col, 2)
        cv2.putText(img, label, (x + 20, top + 14), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (30, 30, 30), 1, cv2.LINE_AA)
    return img


def utterance_figure(truth: np.ndarray, pred: np.ndarray, fps: float, audio: np.ndarray | None = None,
                     samples: np.ndarray | None = None, title: str = "") -> np.ndarray:
    """Stacked panels, one per pose dim: truth vs prediction over the audio, sample spread (mean ± 2 std)."""
    n = min(len(truth), len(pred))
    t = np.arange(n) / fps
    dims = min(truth.shape[1], pred.shape[1])
    rows = []
    if title:
        head = np.full((28, 900, 3), 255, np.uint8)
        cv2.putText(head, title, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
        rows.append(head)
    for k in range(dims):
        band = None
        if samples is not None and len(samples) > 1:
            s = np.asarray(samples, float)[:, :n, k]
            band = (s.mean(0) - 2 * s.std(0), s.mean(0) + 2 * s.std(0))
        rows.append(line_plot(t, [(truth[:n, k], TRUTH_BGR, "ground truth"), (pred[:n, k], PRED_BGR, "prediction")],
                              AXES[k] if k < len(AXES) else f"dim {k}", band=band, audio=audio))
    return np.concatenate(rows, axis=0)


# ----------------------------------------------------------------------------------------------- HTML

def _f(v, digits: int = 3) -> str:
    """A table cell for a number (— when missing)."""
    if v is None:
        return "—"
    if isinstance(v, int | np.integer):
        return str(int(v))
    try:
        v = float(v)
    except (TypeError, ValueError):
        return html.escape(str(v))
    if not np.isfinite(v):
        return "—"
    return f"{v:.2e}" if (v != 0 and abs(v) < 1e-3) else f"{v:.{digits}f}"


def _table(header: list[str], rows: list[list], cls: str = "") -> str:
    """An HTML table."""
    h = "".join(f"<th>{html.escape(c)}</th>" for c in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in r) + "</tr>" for r in rows)
    return f'<table class="{cls}"><tr>{h}</tr>{body}</table>'


def _null_table(s: dict, model: str) -> str:
    """Model vs each null: the headline pooled scores."""
    cols = [("cca_pooled", "CCA pooled ↑"), ("cca_per_utterance", "CCA per utt. (mean) ↑"),
            ("cca_leave_one_out", "CCA leave-one-out ↑"), ("rmse_deg", "RMSE deg ↓"),
            ("rmse_deg_centred", "RMSE deg centred ↓"), ("rmse_mm", "RMSE mm ↓"),
            ("frechet_pose", "Fréchet pose"), ("frechet_velocity", "Fréchet velocity"),
            ("mean_angular_speed_deg_s", "speed deg/s")]
    cols = [c for c in cols if c[0] in s]
    rows = [[f"<b>{html.escape(model)}</b>"] + [f"<b>{_f(s.get(k))}</b>" for k, _ in cols]]
    for name, v in s["nulls"].items():
        rows.append([html.escape(name)] + [_f(v.get(k)) for k, _ in cols])
    if "truth" in s:
        rows.append(["<i>ground truth itself</i>"] + [
            _f(s["truth"].get(k)) if k == "mean_angular_speed_deg_s" else "" for k, _ in cols])
    return _table(["sequence"] + [c for _, c in cols], rows)


def _margin_lines(s: dict, model: str) -> str:
    """Sentences saying by how much the model beats (or fails to beat) the best null."""
    out = []
    for key, m in s["margins"].items():
        if m["best_null"] == "":
            continue
        verdict = "beats every null" if m["margin"] > 0 else "does NOT beat every null"
        out.append(f"<li><b>{html.escape(key)}</b>: {html.escape(model)} {verdict}; margin "
                   f"{m['margin']:+.3f} over the best null <i>{html.escape(m['best_null'])}</i> "
                   f"({_f(m['best_null_value'])}).</li>")
    perm = s.get("permutation", {})
    for key, p in perm.items():
        out.append(f"<li>permutation p-value of {html.escape(key)}: {_f(p['p'])} "
                   f"({p['permutations']} re-pairings of predictions with other utterances).</li>")
    sr = s.get("smooth_random_cca_per_utterance")
    if sr:
        out.append(f"<li>chance: smooth random motion reaches a per-utterance CCA of {sr['mean']:.2f} on "
                   f"average (95th percentile {sr['p95']:.2f}, {sr['draws']} draws) — a per-utterance CCA "
                   f"below that says nothing.</li>")
    return "<ul>" + "".join(out) + "</ul>"


def _published_table(results: dict[str, dict]) -> str:
    """Our runs' scores beside the published numbers, each labelled with how it was computed."""
    rows = []
    for name, r in results.items():
        s = r["summary"]
        rows.append([f"<b>{html.escape(name)}</b> (this workstation)", _f(s.get("cca_per_utterance")),
                     _f(s.get("cca_pooled")), _f(s.get("rmse_deg")),
                     "per utterance: fitted on each test utterance (mean); pooled: one projection over the "
                     "test set; RMSE over all frames, degrees"])
    for p in PUBLISHED:
        rows.append([html.escape(p["source"]) + " (published)", _f(p["cca"]), "—", _f(p["rmse_deg"]),
                     html.escape(p["how"])])
    t1 = _table(["source", "CCA (per utterance / as published)", "CCA pooled", "RMSE deg", "how computed"], rows)
    t2 = _table(["source", "pixels", "mm", "how computed"],
                [[html.escape(p["source"]) + " (published)", _f(p["pixels"], 1), _f(p["mm"], 1),
                  html.escape(p["how"])] for p in PUBLISHED_SHAPE])
    return t1 + "<p>Shape error (thesis Table 8.12):</p>" + t2


def _utterance_table(r: dict) -> str:
    """Per utterance: the model's metrics and the smooth-random null's CCA beside them."""
    rows = []
    for u in r["utterances"]:
        m, sr, tr = u["metrics"], u["nulls"].get("smooth_random", {}), u["nulls"].get("time_reversed", {})
        rows.append([html.escape(u["uid"]), str(u["frames"]), _f(m["rmse_deg"]), _f(m["rmse_deg_centred"]),
                     ", ".join(_f(v, 2) for v in m["pearson_r"]), _f(m["cca_per_utterance"]),
                     _f(m.get("cca_p_wilks")), _f(m.get("cca_p_circular")), _f(sr.get("cca_per_utterance")),
                     _f(tr.get("cca_per_utterance"))])
    return _table(["utterance", "frames", "RMSE deg", "RMSE centred", "r nod, yaw, roll", "CCA",
                   "p (Wilks)", "p (circular shift)", "CCA smooth-random null", "CCA time-reversed null"], rows)


def _repeats_table(groups: list[dict]) -> str:
    """Mean pairwise RMSE and CCA of each repeated-transcript group."""
    rows = [[html.escape(g["subject"]), html.escape(g["transcript"][:60]), str(len(g["uids"])), str(g["frames"]),
             _f(g["mean_rmse"]), _f(g["mean_cca"])] for g in groups]
    return _table(["subject", "transcript", "repeats", "frames", "mean RMSE deg", "mean CCA"], rows)


CSS = """body{font-family:sans-serif;max-width:1100px;margin:1em auto;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.2em}td,th{border:1px solid #ccc;padding:3px 7px;font-size:13px}
th{background:#f2f2f2}img{max-width:100%;border:1px solid #ddd}dt{font-weight:bold}dd{margin:0 0 .4em 1.5em}"""


def write_report(out: str | Path, results: dict[str, dict], pairs: dict[str, list] | None = None,
                 max_plots: int = 6, title: str = "Head-pose evaluation") -> Path:
    """Write report.html (+ <stem>_files/*.png) for one or more evaluated runs; returns the html path.

    results: {run name: learning.evaluate result}; pairs: {run name: its learning.evaluate.Pair list}.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    figdir = out.parent / f"{out.stem}_files"
    figdir.mkdir(exist_ok=True)
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{CSS}</style></head><body><h1>{html.escape(title)}</h1>",
             f"<p>Written {time.strftime('%Y-%m-%d %H:%M:%S')}. Every score sits beside null baselines "
             "scored the same way on the same utterances.</p>"]
    for name, r in results.items():
        s = r["summary"]
        parts.append(f"<h2>{html.escape(name)}</h2><p>model <code>{html.escape(str(r['model']))}</code>, "
                     f"{r['n_utterances']} utterances, {r['n_frames']} frames"
                     + (f", split <code>{html.escape(r['split'])}</code>" if "split" in r else "")
                     + (f", run <code>{html.escape(r['run'])}</code>" if "run" in r else "") + "</p>")
        if r.get("small_sample"):
            parts.append(f"<p class='warning' style='color:#b00000'><b>Warning: "
                         f"{html.escape(r['small_sample']['message'])}</b></p>")
        parts.append("<h3>Against chance</h3>" + _margin_lines(s, name) + _null_table(s, name))
        if "cca_train_projection" in s:
            parts.append(f"<p>CCA with the projection fitted on the training split: "
                         f"<b>{_f(s['cca_train_projection'])}</b>.</p>")
        extra = {k: s[k] for k in ("diversity_across_samples", "diversity_across_utterances", "beat_alignment")
                 if k in s}
        if extra:
            parts.append("<p>Motion statistics: " + ", ".join(f"{k} {_f(v)}" for k, v in extra.items())
                         + " (ground truth: " + ", ".join(f"{k} {_f(v)}" for k, v in s["truth"].items())
                         + ").</p>")
        parts.append("<h3>Per utterance</h3>" + _utterance_table(r))
        if r.get("repeats"):
            parts.append("<h3>What to expect: the same transcript repeated</h3><p>Utterances of one subject "
                         "with the same transcript, resampled to their mean length and compared pairwise "
                         "(RMSE deg / CCA, as thesis Table 6.5).</p>" + _repeats_table(r["repeats"]))
        for note in r.get("notes", []):
            parts.append(f"<p><i>note: {html.escape(note)}</i></p>")
        for i, p in enumerate((pairs or {}).get(name, [])[:max_plots]):
            img = utterance_figure(np.asarray(p.truth, float), np.asarray(p.pred, float), r["fps"], p.audio,
                                   p.samples, title=f"{p.uid} — {name}")
            fn = figdir / f"{_slug(name)}_{i:02d}.png"
            cv2.imwrite(str(fn), img)
            parts.append(f"<p><img src='{html.escape(figdir.name)}/{html.escape(fn.name)}' "
                         f"alt='{html.escape(p.uid)}'></p>")
    parts.append("<h2>Published numbers</h2>" + _published_table(results))
    how = next(iter(results.values()))["how"] if results else {}
    parts.append("<h2>How each number was computed</h2><dl>" + "".join(
        f"<dt>{html.escape(k)}</dt><dd>{html.escape(v)}</dd>" for k, v in how.items()) + "</dl>")
    parts.append("<details><summary>raw summary (JSON)</summary><pre>"
                 + html.escape(json.dumps({k: _plain(v["summary"]) for k, v in results.items()}, indent=1))
                 + "</pre></details></body></html>")
    out.write_text("\n".join(parts), encoding="utf-8")
    return out


def _slug(s: str) -> str:
    """A file-name-safe version of a run name."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in s)


def _plain(o):
    """JSON-safe copy (NaN -> None)."""
    from learning.evaluate import json_safe

    return json_safe(o)


def report_runs(ctx, run_dirs: dict[str, str], corpus: str | None, out: str | Path, split: str = "test",
                samples: int | None = None, seed: int = 0) -> dict:
    """Job: evaluate each run (on its own training corpus unless one is given) and write the report."""
    from learning.evaluate import evaluate_run_pairs

    results, pairs = {}, {}
    for i, (name, rd) in enumerate(run_dirs.items()):
        sub = ctx.sub(i / len(run_dirs), (i + 1) / len(run_dirs))
        c = corpus or _run_corpus(rd)
        results[name], pairs[name] = evaluate_run_pairs(rd, c, split, samples, seed, sub)
    path = write_report(out, results, pairs)
    return {"report": str(path), "results": results}


def _run_corpus(run_dir: str) -> str:
    """The corpus a run was trained on (config.json 'corpus')."""
    from geometry.errors import InputError

    cfg_path = Path(run_dir) / "config.json"
    try:
        cfg = json.loads(cfg_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"cannot read the run's config ({e})", path=str(cfg_path),
                         hint="give --corpus CORPUS.h5 or a run folder written by headpose train") from e
    if "corpus" not in cfg:
        raise InputError("the run's config names no corpus", path=str(cfg_path), hint="give --corpus CORPUS.h5")
    return str(cfg["corpus"])
