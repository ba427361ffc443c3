"""HTML evaluation report: model vs every null, published numbers, per-utterance tables, plots as PNG.

The report reads the stored evaluation (app.jobs.evaluate.load) and opens with a table of contents and the
overall verdict (one line per run), then one section per run. Its plots are drawn with matplotlib (Agg):
for each utterance nod / yaw / roll (and translation) over the full utterance in real units, ground truth
against prediction, the best null and the mean pose as curves, smooth random motion as a shaded band, the
time-domain audio underneath, and the spread of generative samples when there are any. Every table says
how its numbers were computed. The report is one .html file plus a folder of PNGs beside it.
"""

from __future__ import annotations

import html
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from app.jobs.evaluate import run_names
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
    """The report written and each run's headline scores (pooled CCA, RMSE deg, per-utterance CCA). A Result
    that run() returned also holds `results`: each run's whole evaluation by name (not recorded)."""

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
    res = report_runs(ctx, names, corpus, out, split=split, samples=st.samples, seed=st.seed, project=project)
    heads = {n: {k: r["summary"].get(k) for k in HEADLINE} for n, r in res["results"].items()}
    result = save_record(project, "report", Result(report=res["report"], runs=heads, split=split, note=note))
    result.results = res["results"]  # each run's whole evaluation, for a caller that scores it (not recorded)
    return result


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


# ----------------------------------------------------------------------------------------------- plots

FIG_WIDTH_PX, FIG_DPI, PANEL_HEIGHT_IN = 900, 100, 1.9
TRUTH, PRED, NULL, MEAN, BAND, AUDIO = "#222222", "#e6550d", "#3182bd", "#756bb1", "#9ecae1", "#bdbdbd"


def utterance_figure(path: str | Path, truth: np.ndarray, pred: np.ndarray, fps: float,
                     audio: np.ndarray | None = None, samples: np.ndarray | None = None,
                     nulls: dict[str, np.ndarray] | None = None, title: str = "") -> Path:
    """A PNG (matplotlib, Agg), one panel per pose dim: truth vs prediction over the audio, the best null and
    the mean pose as curves, smooth random motion's 5-95 % band shaded, samples' mean ± 2 std; the legend
    sits above the panels, outside the data."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure

    n = min(len(truth), len(pred))
    t = np.arange(n) / fps
    dims = min(truth.shape[1], pred.shape[1])
    nulls = nulls or {}
    fig = Figure(figsize=(FIG_WIDTH_PX / FIG_DPI, 0.6 + PANEL_HEIGHT_IN * dims), dpi=FIG_DPI)
    axes = fig.subplots(dims, 1, sharex=True, squeeze=False)[:, 0]
    for k, ax in enumerate(axes):
        if audio is not None and len(audio):
            a = np.asarray(audio, float)
            a = a / (np.abs(a).max() + 1e-12)
            tw = np.linspace(0, t[-1] if n > 1 else 1.0, len(a))
            lo, hi = (np.nanmin(truth[:n, k]), np.nanmax(truth[:n, k]))
            mid, amp = (lo + hi) / 2, max(hi - lo, 1e-6) / 2
            ax.fill_between(tw[::8], mid + amp * a[::8], mid - amp * a[::8], color=AUDIO, alpha=0.35, lw=0,
                            label="audio (scaled)" if k == 0 else None)
        if "smooth_random_lo" in nulls and "smooth_random_hi" in nulls:
            ax.fill_between(t, nulls["smooth_random_lo"][:n, k], nulls["smooth_random_hi"][:n, k], color=BAND,
                            alpha=0.45, lw=0, label="smooth random motion (5-95 %)" if k == 0 else None)
        if samples is not None and len(samples) > 1:
            sm = np.asarray(samples, float)[:, :n, k]
            ax.fill_between(t, sm.mean(0) - 2 * sm.std(0), sm.mean(0) + 2 * sm.std(0), color=PRED, alpha=0.15,
                            lw=0, label="samples ±2σ" if k == 0 else None)
        for key, seq in nulls.items():
            if key.startswith("best:"):
                ax.plot(t, seq[:n, k], color=NULL, lw=1.2, ls="--", label=f"best null: {key[5:]}" if k == 0 else None)
        if "mean_pose" in nulls:
            ax.plot(t, nulls["mean_pose"][:n, k], color=MEAN, lw=1.2, ls=":", label="mean pose" if k == 0 else None)
        ax.plot(t, truth[:n, k], color=TRUTH, lw=1.8, label="ground truth" if k == 0 else None)
        ax.plot(t, pred[:n, k], color=PRED, lw=1.8, label="prediction" if k == 0 else None)
        ax.set_ylabel(AXES[k] if k < len(AXES) else f"dim {k}")
        ax.grid(color="#eeeeee", lw=0.6)
    axes[-1].set_xlabel("utterance time (s)")
    axes[0].set_xlim(0, t[-1] if n > 1 else 1.0)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="upper center", ncol=4, fontsize=8, frameon=False)
    if title:
        fig.suptitle(title, x=0.01, ha="left", y=0.995, fontsize=10)
    top = 1 - 0.75 / fig.get_figheight()
    fig.subplots_adjust(left=0.08, right=0.99, top=top, bottom=0.5 / fig.get_figheight(), hspace=0.12)
    path = Path(path)
    fig.savefig(path, dpi=FIG_DPI)
    return path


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


def _table(header: list[str], rows: list[list], cls: str = "", row_cls: list[str] | None = None) -> str:
    """An HTML table (optionally a class per row)."""
    h = "".join(f"<th>{html.escape(c)}</th>" for c in header)
    rc = row_cls or [""] * len(rows)
    body = "".join((f"<tr class='{c}'>" if c else "<tr>") + "".join(f"<td>{x}</td>" for x in r) + "</tr>"
                   for r, c in zip(rows, rc, strict=True))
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
    """Per utterance: the model's metrics, the frames trimmed, the smooth-random and time-reversed nulls' CCA
    beside them; a row where some null scores at least as well as the model is highlighted and names it."""
    from learning.evaluate import null_wins

    rows = []
    for u in r["utterances"]:
        m, sr, tr = u["metrics"], u["nulls"].get("smooth_random", {}), u["nulls"].get("time_reversed", {})
        wins = null_wins(u)
        mark = f"<span class='lose'>{html.escape(', '.join(wins))}</span>" if wins else "—"
        rows.append([html.escape(u["uid"]), str(u["frames"]), str(u.get("trimmed_frames", 0)), _f(m["rmse_deg"]),
                     _f(m["rmse_deg_centred"]), ", ".join(_f(v, 2) for v in m["pearson_r"]),
                     _f(m["cca_per_utterance"]), _f(m.get("cca_p_wilks")), _f(m.get("cca_p_circular")),
                     _f(sr.get("cca_per_utterance")), _f(tr.get("cca_per_utterance")), mark])
    return _table(["utterance", "frames", "trimmed frames", "RMSE deg", "RMSE centred", "r nod, yaw, roll", "CCA",
                   "p (Wilks)", "p (circular shift)", "CCA smooth-random null", "CCA time-reversed null",
                   "null as good or better"], rows,
                  row_cls=["lose-row" if null_wins(u) else "" for u in r["utterances"]])


def _repeats_table(groups: list[dict]) -> str:
    """Mean pairwise RMSE and CCA of each repeated-transcript group."""
    rows = [[html.escape(g["subject"]), html.escape(g["transcript"][:60]), str(len(g["uids"])), str(g["frames"]),
             _f(g["mean_rmse"]), _f(g["mean_cca"])] for g in groups]
    return _table(["subject", "transcript", "repeats", "frames", "mean RMSE deg", "mean CCA"], rows)


CSS = """body{font-family:sans-serif;max-width:1100px;margin:1em auto;color:#222}
table{border-collapse:collapse;margin:.5em 0 1.2em}td,th{border:1px solid #ccc;padding:3px 7px;font-size:13px}
th{background:#f2f2f2}img{max-width:100%;border:1px solid #ddd}dt{font-weight:bold}dd{margin:0 0 .4em 1.5em}
tr.lose-row td{background:#fde0dd}.lose{color:#a50f15;font-weight:bold}.pass{color:#006d2c;font-weight:bold}
.fail{color:#a50f15;font-weight:bold}nav{background:#f7f7f7;padding:.4em 1em;border:1px solid #ddd}"""


def _anchor(name: str) -> str:
    """An HTML id for a run's section."""
    return "run-" + _slug(name)


def _overall(results: dict[str, dict], overfit: dict[str, dict | None]) -> str:
    """The overall verdict: one line per run (learning.evaluate.verdict) with its overfit flag."""
    from learning.evaluate import verdict

    items = []
    for name, r in results.items():
        v = r["summary"].get("verdict") or verdict(r["summary"])
        cls, word = ("pass", "PASS") if v["pass"] else ("fail", "FAIL")
        flag = overfit.get(name)
        extra = (f" <span class='fail'>Overfit: {html.escape(flag['reason'])}.</span>" if flag else "")
        items.append(f"<li><a href='#{_anchor(name)}'><b>{html.escape(name)}</b></a>: <span class='{cls}'>{word}"
                     f"</span> — {html.escape(v['line'])}.{extra}</li>")
    return "<h2 id='verdict'>Overall verdict</h2><ul>" + "".join(items) + "</ul>"


def _toc(results: dict[str, dict]) -> str:
    """The table of contents: the verdict, each run's section, the published numbers, the definitions."""
    runs = "".join(f"<li><a href='#{_anchor(n)}'>{html.escape(n)}</a></li>" for n in results)
    return ("<nav><b>Contents</b><ol><li><a href='#verdict'>Overall verdict</a></li>" + runs +
            "<li><a href='#published'>Published numbers</a></li><li><a href='#how'>How each number was "
            "computed</a></li></ol></nav>")


def write_report(out: str | Path, results: dict[str, dict], pairs: dict[str, list] | None = None,
                 max_plots: int = 6, title: str = "Head-pose evaluation",
                 overfit: dict[str, dict | None] | None = None) -> Path:
    """Write report.html (+ <stem>_files/*.png) for one or more evaluated runs; returns the html path.

    results: {run name: learning.evaluate result}; pairs: {run name: its learning.evaluate.Pair list};
    overfit: {run name: its training's overfit flag or None}.
    """
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    figdir = out.parent / f"{out.stem}_files"
    figdir.mkdir(exist_ok=True)
    overfit = overfit or {}
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
             f"<style>{CSS}</style></head><body><h1>{html.escape(title)}</h1>",
             f"<p>Written {time.strftime('%Y-%m-%d %H:%M:%S')}. Every score sits beside null baselines "
             "scored the same way on the same utterances.</p>", _toc(results), _overall(results, overfit)]
    for name, r in results.items():
        s = r["summary"]
        parts.append(f"<h2 id='{_anchor(name)}'>{html.escape(name)}</h2><p>model "
                     f"<code>{html.escape(str(r['model']))}</code>, "
                     f"{r['n_utterances']} utterances, {r['n_frames']} frames"
                     + (f", split <code>{html.escape(r['split'])}</code>" if "split" in r else "")
                     + (f", run <code>{html.escape(r['run'])}</code>" if "run" in r else "") + "</p>")
        if overfit.get(name):
            parts.append(f"<p class='fail'>Overfit: {html.escape(overfit[name]['reason'])}.</p>")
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
        parts.append("<h3>Per utterance</h3><p>Rows in red: a null scores that utterance at least as well as the "
                     "model (per-utterance CCA or RMSE).</p>" + _utterance_table(r))
        if r.get("repeats"):
            parts.append("<h3>What to expect: the same transcript repeated</h3><p>Utterances of one subject "
                         "with the same transcript, resampled to their mean length and compared pairwise "
                         "(RMSE deg / CCA, as thesis Table 6.5).</p>" + _repeats_table(r["repeats"]))
        for note in r.get("notes", []):
            parts.append(f"<p><i>note: {html.escape(note)}</i></p>")
        plotted = (pairs or {}).get(name, [])[:max_plots]
        if plotted:
            parts.append("<h3>Trajectories</h3>")
        for i, p in enumerate(plotted):
            fn = utterance_figure(figdir / f"{_slug(name)}_{i:02d}.png", np.asarray(p.truth, float),
                                  np.asarray(p.pred, float), r["fps"], p.audio, p.samples,
                                  {k: np.asarray(v, float) for k, v in (p.nulls or {}).items()},
                                  title=f"{p.uid} — {name}")
            parts.append(f"<p><img src='{html.escape(figdir.name)}/{html.escape(fn.name)}' "
                         f"alt='{html.escape(p.uid)}'></p>")
    parts.append("<h2 id='published'>Published numbers</h2>" + _published_table(results))
    how = next(iter(results.values()))["how"] if results else {}
    parts.append("<h2 id='how'>How each number was computed</h2><dl>" + "".join(
        f"<dt>{html.escape(k)}</dt><dd>{html.escape(v)}</dd>" for k, v in how.items()) + "</dl>")
    from learning.evaluate import json_safe

    parts.append("<details><summary>raw summary (JSON)</summary><pre>"
                 + html.escape(json.dumps({k: json_safe(v["summary"]) for k, v in results.items()}, indent=1))
                 + "</pre></details></body></html>")
    out.write_text("\n".join(parts), encoding="utf-8")
    return out


def _slug(s: str) -> str:
    """A file-name-safe version of a run name."""
    return "".join(c if c.isalnum() or c in "-_" else "_" for c in s)


def report_runs(ctx, run_dirs: dict[str, str], corpus: str | None, out: str | Path, split: str = "test",
                samples: int | None = None, seed: int = 0, project: Any = None) -> dict:
    """Job: the report of these runs from the stored evaluation (app.jobs.evaluate.load), evaluating through
    the evaluate stage only the runs it lacks on this split (standalone: into a folder beside the report)."""
    from app.jobs import evaluate

    names = {Path(rd).resolve().name: str(rd) for rd in run_dirs.values()}
    stored = evaluate.load(project) if project is not None else None
    missing = [rd for n, rd in names.items()
               if stored is None or n not in stored.results or stored.results[n].get("split") != split
               or not stored.files.get(n)]
    if missing:
        ev_out = None if project is not None else str(Path(out).parent / f"{Path(out).stem}_files" / "evaluation")
        stored = evaluate.run(ctx.sub(0.0, 0.95), project, evaluate.Settings(
            runs=missing, corpus=corpus, split=split, samples=samples, seed=seed, out=ev_out))
    results = {n: stored.results[n] for n in names}
    pairs = {n: stored.pairs(n) for n in names}
    overfit = {n: evaluate.overfit_of(rd) for n, rd in names.items()}
    path = write_report(out, results, pairs, overfit=overfit)
    return {"report": str(path), "results": results, "names": names}
