"""Evaluation stage: score trained runs on a corpus split beside every null; each run's full result is kept
as exports/evaluation/<run>.json and its scored sequences as <run>_pairs.npz (plots, animations)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from app.jobs.base import JobContext
from app.jobs.stage import StageResult, StageSettings, plain, read_record, save_record

EVALUATION = Path("exports") / "evaluation"


@dataclass
class Settings(StageSettings):
    """project.toml [stages.evaluation]: run folders to score (empty: every run of the project), the corpus
    (None: the project's; standalone: each run's own), the split, samples per utterance for generative models
    (None: the kind's default), the seed of the random nulls, and the folder for the results (None: the
    project's exports/evaluation; standalone: none written)."""

    TABLE: ClassVar[str] = "evaluation"
    runs: list[str] = field(default_factory=list)
    corpus: str | None = None
    split: str = "test"
    samples: int | None = None
    seed: int = 0
    out: str | None = None


@dataclass
class Result(StageResult):
    """Per run name: its full evaluation (learning.evaluate, plain values) and where its files were written."""

    results: dict[str, dict[str, Any]] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)

    def pairs(self, name: str) -> list[Any]:
        """The scored sequences of run `name` (learning.evaluate.Pair), [] when none were written."""
        return read_pairs(self.files.get(name, ""))


def run(ctx: JobContext, project: Any, settings: Settings | None = None) -> Result:
    """The stage contract: evaluate each run on the corpus split; writes each run's result and sequences."""
    from app.jobs.report import run_names
    from learning.evaluate import evaluate_run_pairs

    st = settings if settings is not None else Settings.for_project(project)
    names = run_names(st.runs, project)
    corpus = st.corpus
    if corpus is None and project is not None:
        from app.jobs.corpus import corpus_file

        corpus = str(corpus_file(project))
    out = Path(st.out) if st.out else (Path(project.root) / EVALUATION if project is not None else None)
    res = Result()
    for i, (name, rd) in enumerate(names.items()):
        sub = ctx.sub(i / len(names), (i + 1) / len(names))
        result, pairs = evaluate_run_pairs(rd, corpus or run_corpus(rd), st.split, st.samples, st.seed, sub)
        res.results[name] = plain(result)
        if out is not None:
            res.files[name] = str(write_pairs(out, name, res.results[name], pairs))
    return save_record(project, "evaluate", res)


def load(project: Any) -> Result | None:
    """The last evaluation (None when the project's runs were never evaluated through the stage)."""
    return read_record(project, "evaluate", Result)


def run_corpus(run_dir: str) -> str:
    """The corpus a run was trained on (config.json 'corpus'; InputError naming the file otherwise)."""
    from app.jobs.report import _run_corpus

    return _run_corpus(run_dir)


def write_pairs(folder: Path, name: str, result: dict[str, Any], pairs: list[Any]) -> Path:
    """<folder>/<name>.json (the full result) and <name>_pairs.npz (truth, prediction, samples, audio per
    utterance, no pickles); returns the .npz path."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.json").write_text(json.dumps(result), encoding="utf-8")
    arrays: dict[str, np.ndarray] = {"uids": np.array([p.uid for p in pairs], dtype=str),
                                     "subjects": np.array([p.subject for p in pairs], dtype=str)}
    for i, p in enumerate(pairs):
        arrays[f"truth_{i}"], arrays[f"pred_{i}"] = np.asarray(p.truth), np.asarray(p.pred)
        for key in ("samples", "audio"):
            if getattr(p, key) is not None:
                arrays[f"{key}_{i}"] = np.asarray(getattr(p, key))
    path = folder / f"{name}_pairs.npz"
    np.savez_compressed(path, **arrays)
    return path


def read_pairs(path: str | Path) -> list[Any]:
    """The Pairs write_pairs wrote ([] when the file is absent)."""
    from learning.evaluate import Pair

    if not path or not Path(path).is_file():
        return []
    with np.load(path, allow_pickle=False) as z:
        return [Pair(uid=str(u), truth=z[f"truth_{i}"], pred=z[f"pred_{i}"], subject=str(s),
                     samples=z[f"samples_{i}"] if f"samples_{i}" in z else None,
                     audio=z[f"audio_{i}"] if f"audio_{i}" in z else None)
                for i, (u, s) in enumerate(zip(z["uids"], z["subjects"], strict=True))]
