"""Figures and the HTML page of the correlation study (matplotlib, Agg backend, no display needed): CCA bars with
their chance levels, Pearson r per utterance, and the t-SNE map of the vocabulary (thesis Figure 4.11)."""

from __future__ import annotations

import base64
import html
import io

import numpy as np


def _figure(w: float = 7.0, h: float = 3.5):
    """A new figure on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=(w, h), dpi=100)


def _png(fig) -> bytes:
    """The figure as PNG bytes (and closed)."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def short(feature: str) -> str:
    """A feature's label: learned:/long/path/dft -> learned:dft."""
    if feature.startswith("learned:"):
        return "learned:" + feature.split(":", 1)[1].rstrip("/").split("/")[-1]
    return feature


def cca_png(rows: list[dict]) -> bytes:
    """Bars of mean and conc CCA per feature and speaker set, the chance level of each drawn as a tick."""
    cca = [r for r in rows if r["statistic"] == "cca"]
    fig, ax = _figure(max(6.0, 0.5 * len(cca) + 2), 3.8)
    x = np.arange(len(cca))
    for off, key, ck, mk, label in ((-0.2, "mean", "chance", "meaningful", "mean of utterances"),
                                    (0.2, "conc", "chance_conc", "meaningful_conc", "conc")):
        bars = ax.bar(x + off, [r[key] for r in cca], 0.38, label=label)
        for b, r in zip(bars, cca, strict=True):
            if not r[mk]:
                b.set_hatch("///")          # cannot mean anything (too few frames per dimension)
        ax.scatter(x + off, [r[ck] for r in cca], marker="_", s=300, color="k", zorder=3)
    ax.set_xticks(x, [f"{short(r['feature'])} {r['speakers']}" for r in cca], rotation=60, ha="right", fontsize=7)
    ax.set_ylabel("first canonical r")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7, title="tick: chance (95 % of the null); hatched: cannot mean anything", title_fontsize=7)
    return _png(fig)


def pearson_png(rows: list[dict]) -> bytes:
    """Per-utterance Pearson r of each 1-D feature per axis (dots), the chance level of mean |r| as a line."""
    pr = [r for r in rows if r["statistic"] == "pearson"]
    fig, ax = _figure(max(6.0, 0.35 * len(pr) + 2), 3.5)
    for i, r in enumerate(pr):
        v = list(r["per_utterance"].values())
        ax.scatter(np.full(len(v), i), v, s=6, alpha=0.6)
        ax.hlines([r["chance"], -r["chance"]], i - 0.3, i + 0.3, color="k")
    ax.set_xticks(range(len(pr)), [f"{short(r['feature'])} {r['speakers']} {r['axis']}" for r in pr], rotation=60,
                  ha="right", fontsize=7)
    ax.set_ylabel("Pearson r per utterance")
    ax.axhline(0, color="0.7", lw=0.5)
    return _png(fig)


def vocabulary_png(words: list[str], xy: np.ndarray) -> bytes:
    """The vocabulary's 2-D t-SNE map with every word written at its point."""
    fig, ax = _figure(8.0, 6.0)
    ax.scatter(xy[:, 0], xy[:, 1], s=4, color="0.5")
    for w, (a, b) in zip(words, xy, strict=True):
        ax.annotate(w, (a, b), fontsize=6)
    ax.set_title(f"corpus vocabulary ({len(words)} words), t-SNE of spaCy token vectors", fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])
    return _png(fig)


def _img(png: bytes, alt: str) -> str:
    """An inline <img> of PNG bytes."""
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{base64.b64encode(png).decode()}">'


def page(title: str, tables_text: str, figures: list[tuple[str, bytes]]) -> str:
    """A standalone HTML page: the text tables, then each figure with its caption."""
    figs = "\n".join(f"<figure>{_img(p, cap)}<figcaption>{html.escape(cap)}</figcaption></figure>"
                     for cap, p in figures)
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            "<style>body{font-family:sans-serif;margin:2em}pre{font-size:12px}</style></head><body>"
            f"<h1>{html.escape(title)}</h1><pre>{html.escape(tables_text)}</pre>{figs}</body></html>")
