"""The correlation study printed in the thesis' table layout (Tables 4.1-4.4) and as an HTML page with plots.

Every value carries its chance level; a value that cannot mean anything (too few frames for its dimensions,
or no null) is marked "†" and a value that beats its permutation null at 5 % is marked "*". A bare number is
never printed.
"""

from __future__ import annotations

import math

from learning.correlate import ROT_AXES
from learning.report_plots import short


def _v(x: float) -> str:
    """A value to 3 decimals, or '—' when undefined."""
    return "  —  " if x is None or not math.isfinite(x) else f"{x:+.3f}"


def _mark(p: float, meaningful: bool) -> str:
    """'†' (cannot mean anything), '*' (p < 0.05) or ' '."""
    if not meaningful:
        return "†"
    return "*" if math.isfinite(p) and p < 0.05 else " "


def _tested(c: dict) -> str:
    """'0.123* (0.150, 0.020)': mean |r| with its mark, chance level and p-value."""
    p = f"{c['p']:.3f}" if math.isfinite(c["p"]) else "—"
    return f"{_v(c['mean_abs'])}{_mark(c['p'], c['meaningful'])} ({_v(c['chance']).strip()}, {p})"


def pearson_table(rows: list[dict]) -> list[str]:
    """Table 4.1: mean and best r per feature and speaker set, with the chance level of mean |r|."""
    pr = [r for r in rows if r["statistic"] == "pearson"]
    if not pr:
        return []
    out = ["Table 4.1  Pearson r of 1-D features with each rotation axis (mean over utterances, signed; best =",
           "           largest |r| of one utterance). Tested: mean |r| against utterances shuffled against pose.",
           f"{'Feature':<22}" + "".join(f"{a:>26}" for a in ROT_AXES)]
    groups: dict[tuple[str, str], dict[str, dict]] = {}
    for r in pr:
        groups.setdefault((r["feature"], r["speakers"]), {})[r["axis"]] = r
    for (feat, spk), ax in groups.items():
        cells = [ax.get(a) for a in ROT_AXES]
        out.append(f"{feat + ' mean ' + spk:<22}" + "".join(f"{_v(c['mean']):>26}" for c in cells))
        out.append(f"{feat + ' best ' + spk:<22}" + "".join(f"{_v(c['best']):>26}" for c in cells))
        out.append(f"{'  mean|r| (chance, p)':<22}" + "".join(f"{_tested(c):>26}" for c in cells))
    return out


def cca_table(rows: list[dict]) -> list[str]:
    """Tables 4.2-4.4: first canonical r, mean of utterances and conc, each with chance level and p."""
    cc = [r for r in rows if r["statistic"] == "cca"]
    if not cc:
        return []
    out = ["Tables 4.2-4.4  first canonical correlation of a feature set with (nod, yaw, roll): mean of per-utterance",
           "           fits and one fit over the concatenation; chance = 95 % of the null (utterances shuffled).",
           f"{'Feature':<26}{'spk':>6}{'dims':>5}{'mean':>9}{'chance':>8}{'p':>7}{'conc':>9}{'chance':>8}{'p':>7}"
           f"{'utts':>6}{'min frames':>11}"]
    for r in cc:
        p = f"{r['p']:.3f}" if math.isfinite(r["p"]) else "—"
        pc = f"{r['p_conc']:.3f}" if math.isfinite(r["p_conc"]) else "—"
        out.append(f"{short(r['feature'])[:25]:<26}{r['speakers']:>6}{r['dims']:>5}"
                   f"{_v(r['mean']):>8}{_mark(r['p'], r['meaningful'])}{_v(r['chance']):>8}{p:>7}"
                   f"{_v(r['conc']):>8}{_mark(r['p_conc'], r['meaningful_conc'])}{_v(r['chance_conc']):>8}{pc:>7}"
                   f"{r['utterances']:>6}{r['min_frames']:>11}")
    return out


LEGEND = ("† cannot mean anything: a fit had fewer than 10 frames per dimension (feature dims + 3 rotations), "
          "or no null could be drawn.  * beats its null (p < 0.05).")


def tables_text(rep: dict) -> str:
    """The study's tables as text."""
    lines = [f"corpus {rep.get('corpus', '')}  split {rep.get('split', 'all')}  role {rep.get('role', '')}  "
             f"{rep['permutations']} permutations, seed {rep['seed']}"]
    lines += pearson_table(rep["rows"]) + [""] + cca_table(rep["rows"]) + ["", LEGEND]
    return "\n".join(lines)


def html_report(rep: dict, transcripts: list[str] | None = None) -> str:
    """The HTML page: the text tables, CCA and Pearson plots, and the vocabulary map when a parser is there."""
    from learning.report_plots import cca_png, page, pearson_png, vocabulary_png

    figs = []
    if any(r["statistic"] == "cca" for r in rep["rows"]):
        figs.append(("First canonical correlation per feature set (bars) and its chance level (ticks)",
                     cca_png(rep["rows"])))
    if any(r["statistic"] == "pearson" for r in rep["rows"]):
        figs.append(("Pearson r per utterance and the chance level of mean |r|", pearson_png(rep["rows"])))
    text = tables_text(rep)
    if transcripts:
        from learning.features.text import parser_note, vocabulary, vocabulary_map

        note = parser_note()
        words = vocabulary(transcripts)
        if note:
            text += f"\nnote: {note}"
        elif len(words) >= 3:
            figs.append((f"Corpus vocabulary ({len(words)} words): t-SNE of the parser's token vectors (Figure 4.11)",
                         vocabulary_png(words, vocabulary_map(words))))
    return page("Correlation of speech features with head rotation", text, figs)
