"""The study's score as text (the thesis' Table 6.11 / 6.12 layout), and as an HTML page with a matplotlib plot."""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path

OUTCOMES = ("Correct Reject", "False Alarm", "Hit", "Miss")
Z_ROWS = ("d'", "zH", "zFA")


def _f(v: object, nd: int = 2) -> str:
    """A number for a table cell ('–' when absent)."""
    return f"{v:.{nd}f}" if isinstance(v, int | float) and v == v else "–"


def _ci(v: list[float] | None) -> str:
    """A [lo, hi] interval for a table cell."""
    return f"[{v[0]:.2f}, {v[1]:.2f}]" if v else "–"


def text_tables(score: dict) -> list[str]:
    """Lines: probabilities per outcome and condition (Table 6.11), then d′, zH, zFA and the intervals (6.12),
    then the raters."""
    conds = list(score["conditions"])
    w = max([12, *map(len, conds)]) + 2
    head = "".ljust(16) + "".join(c.rjust(w) for c in conds)
    lines = ["Probability of each answer (fake condition against real)", head]
    for row in score["table_6_11"]:
        nd = 3 if row["row"] in Z_ROWS else 2
        if row["row"] == "d'":
            lines += ["", head]
        lines.append(row["row"].ljust(16) + "".join(_f(row[c], nd).rjust(w) for c in conds))
    lines.append("95% CI raters".ljust(16) + "".join(_ci(score["conditions"][c].get("ci95", {}).get("raters"))
                                                     .rjust(w) for c in conds))
    lines.append("95% CI clips".ljust(16) + "".join(_ci(score["conditions"][c].get("ci95", {}).get("clips"))
                                                    .rjust(w) for c in conds))
    for c in conds:
        v = score["conditions"][c]
        k = v["counts"]
        lines.append(f"{c}: hits {k['hits']}  misses {k['misses']}  false alarms {k['false_alarms']}  "
                     f"correct rejects {k['correct_rejects']}  (correction: {v.get('correction', '–')})")
    lines += ["", f"{score['n_raters']} raters, {score['n_answers']} answers, {score['n_clips']} clips each"]
    for r in score["raters"]:
        d = "  ".join(f"d'[{c}] {_f(x)}" for c, x in r["d_prime"].items())
        flag = f"  FLAG: {'; '.join(r['flags'])}" if r["flags"] else ""
        lines.append(f"  {r['rater']}: {r['answers']} answers{'' if r['complete'] else ' (incomplete)'}  {d}{flag}")
    return lines


def plot_png(score: dict) -> bytes:
    """PNG: P(answer 'fake') for real and each fake condition (Figure 6.21), and d′ with both intervals."""
    from matplotlib.figure import Figure

    conds = list(score["conditions"])
    fig = Figure(figsize=(8, 3.4), dpi=100)
    a, b = fig.subplots(1, 2)
    fa = next((v["rates"]["false_alarm"] for v in score["conditions"].values() if v.get("rates")), float("nan"))
    labels = ["real", *conds]
    vals = [fa, *[v["rates"]["hit"] if v.get("rates") else float("nan") for v in score["conditions"].values()]]
    a.bar(labels, vals, color=["#2f7d32", *["#b23c17"] * len(conds)])
    a.set_ylim(0, 1)
    a.axhline(0.5, color="#888", lw=0.8, ls="--")
    a.set_ylabel("P(answer 'fake')")
    a.set_title("answers by condition")
    for i, c in enumerate(conds):
        v = score["conditions"][c]
        d = v.get("d_prime")
        if d is None:
            continue
        b.plot([i], [d], "o", color="#b23c17")
        for off, key, col in ((-0.12, "raters", "#444"), (0.12, "clips", "#999")):
            ci = (v.get("ci95") or {}).get(key)
            if ci:
                b.plot([i + off, i + off], ci, "-", color=col, lw=2, label=f"95% CI over {key}" if i == 0 else None)
    b.axhline(0, color="#888", lw=0.8)
    b.set_xticks(range(len(conds)), conds)
    b.set_xlim(-0.6, len(conds) - 0.4)
    b.set_ylabel("d′ (0: cannot tell apart)")
    b.set_title("sensitivity d′")
    if any((v.get("ci95") or {}).get("raters") for v in score["conditions"].values()):
        b.legend(fontsize=8, loc="best")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def write_html(path: str | Path, score: dict, title: str = "Listening study") -> Path:
    """A self-contained HTML report: the tables, the raters and the plot (embedded PNG)."""
    path = Path(path)
    conds = list(score["conditions"])
    head = "<tr><th></th>" + "".join(f"<th>{html.escape(c)}</th>" for c in conds) + "</tr>"
    rows = "".join("<tr><th>" + html.escape(r["row"]) + "</th>" + "".join(
        f"<td>{_f(r[c], 3 if r['row'] in Z_ROWS else 2)}</td>" for c in conds) + "</tr>"
        for r in score["table_6_11"])
    ci = "".join("<tr><th>95% CI over " + k + "</th>" + "".join(
        f"<td>{_ci(score['conditions'][c].get('ci95', {}).get(k))}</td>" for c in conds) + "</tr>"
        for k in ("raters", "clips"))
    raters = "".join(
        f"<tr><td>{html.escape(r['rater'])}</td><td>{r['answers']}</td>"
        + "".join(f"<td>{_f(r['d_prime'][c])}</td>" for c in conds)
        + f"<td>{html.escape('; '.join(r['flags']))}</td></tr>" for r in score["raters"])
    png = base64.b64encode(plot_png(score)).decode()
    body = f"""<!doctype html><html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;margin:2rem}}td,th{{border:1px solid #ccc;padding:.3rem .6rem}}
table{{border-collapse:collapse;margin-bottom:1.5rem}}</style></head><body>
<h1>{html.escape(title)}</h1>
<p>{score['n_raters']} raters, {score['n_answers']} answers. Each fake condition is scored against the real clips:
a hit is 'fake' to a prediction, a false alarm 'fake' to the ground truth. d′ = Z(hit) − Z(false alarm); 0 means
the raters could not tell the model from the truth.</p>
<h2>Probabilities, d′ and Z (thesis Tables 6.11 and 6.12)</h2><table>{head}{rows}{ci}</table>
<img alt="answers and d' by condition" src="data:image/png;base64,{png}">
<h2>Raters</h2><table><tr><th>rater</th><th>answers</th>{''.join(f'<th>d′ {html.escape(c)}</th>' for c in conds)}
<th>flags</th></tr>{raters}</table></body></html>"""
    path.write_text(body, encoding="utf-8")
    return path
