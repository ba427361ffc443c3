"""Evaluation stage: score trained runs on a corpus split beside every null; each run's full result is kept
as exports/evaluation/<run>.json and its scored sequences as <run>_pairs.npz (plots, animations: truth,
prediction, samples, audio and the nulls drawn beside them). Evaluating a run adds it to the stored
evaluation: the runs evaluated before stay, a run evaluated again is replaced."""

from __future__ import annotations

import json
import time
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
    """Per run name: its full evaluation (learning.evaluate, plain values), where its files were written, when
    it was evaluated and when its run folder was last trained (seconds since the epoch)."""

    results: dict[str, dict[str, Any]] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)
    evaluated_at: dict[str, float] = field(default_factory=dict)
    trained_at: dict[str, float] = field(default_factory=dict)

    def pairs(self, name: str) -> list[Any]:
        """The scored sequences of run `name` (learning.evaluate.Pair), [] when none were written."""
        return read_pairs(self.files.get(name, ""))

    def newest(self) -> str | None:
        """The run to show first: the most recently trained of the evaluated runs (then the last evaluated)."""
        if not self.results:
            return None
        return max(self.results, key=lambda n: (self.trained_at.get(n, 0.0), self.evaluated_at.get(n, 0.0)))

    def verdicts(self) -> dict[str, dict[str, Any]]:
        """Per run: its verdict line and pass (learning.evaluate.verdict) and its training's overfit flag."""
        from learning.evaluate import verdict

        out = {}
        for name, r in self.results.items():
            v = dict(r["summary"].get("verdict") or verdict(r["summary"]))
            flag = overfit_of(r.get("run", ""))
            if flag:
                v["overfit"] = flag
            out[name] = v
        return out


def run(ctx: JobContext, project: Any, settings: Settings | None = None) -> Result:
    """The stage contract: evaluate each run on the corpus split; writes each run's result and sequences and
    adds them to the project's stored evaluation."""
    from learning.evaluate import evaluate_run_pairs

    st = settings if settings is not None else Settings.for_project(project)
    names = run_names(st.runs, project)
    corpus = st.corpus
    if corpus is None and project is not None:
        from app.jobs.corpus import corpus_file

        corpus = str(corpus_file(project))
    out = Path(st.out) if st.out else (Path(project.root) / EVALUATION if project is not None else None)
    res = (load(project) if project is not None else None) or Result()
    for i, (name, rd) in enumerate(names.items()):
        sub = ctx.sub(i / len(names), (i + 1) / len(names))
        result, pairs = evaluate_run_pairs(rd, corpus or run_corpus(rd), st.split, st.samples, st.seed, sub)
        res.results[name] = plain(result)
        res.evaluated_at[name] = time.time()
        res.trained_at[name] = trained_at(rd)
        if out is not None:
            res.files[name] = str(write_pairs(out, name, res.results[name], pairs))
    return save_record(project, "evaluate", res)


def load(project: Any) -> Result | None:
    """The stored evaluation, without any run whose sequences file is gone (None when nothing is left, or the
    project's runs were never evaluated through the stage)."""
    res = read_record(project, "evaluate", Result)
    if res is None:
        return None
    gone = [n for n in res.results if n in res.files and not Path(res.files[n]).is_file()]
    for n in gone:
        for d in (res.results, res.files, res.evaluated_at, res.trained_at):
            d.pop(n, None)
    return res if res.results else None


def trained_at(run_dir: str) -> float:
    """When a run folder was last trained: its summary.json (else config.json) modification time, 0 if none."""
    for name in ("summary.json", "config.json"):
        p = Path(run_dir) / name
        if p.is_file():
            return p.stat().st_mtime
    return 0.0


def overfit_of(run_dir: str) -> dict[str, Any] | None:
    """The `overfit` entry of a run's summary.json (learning.train.overfit_flag), None when absent."""
    try:
        return json.loads((Path(run_dir) / "summary.json").read_text(encoding="utf-8")).get("overfit")
    except (OSError, ValueError, AttributeError):
        return None


def reference_shape(project: Any, subject: str) -> tuple[np.ndarray, str]:
    """The head-frame shape (M × 3 mm) to draw a subject's pose with, and where it comes from: the subject's
    neutral reference from reconstruction, else the average 68-point face (capture.mean_face)."""
    from capture.mean_face import mean_face_68

    key = f"subjects/{subject}/reference"
    if project is not None and project.store.exists(key):
        ref = project.store.array(key)
        if ref is not None:
            return np.asarray(ref, float), f"{subject}'s neutral reference"
    return mean_face_68(), "the average face (no reconstructed reference for this subject)"


def face_model(project: Any, subject: str, corpus: str | None = None) -> dict[str, np.ndarray] | None:
    """The subject's face shape model (reconstruction's /subjects/<subject>/shape_pca: mean M × 3 mm, components
    K × 3M, std K mm) that a corpus's `pca` coefficients are in, as plain arrays; None without a project or
    model, or when the corpus took its pca from elsewhere (a demo's ground truth, pose_source "groundtruth")."""
    if project is None:
        return None
    key = f"subjects/{subject}/shape_pca"
    if not all(project.store.exists(f"{key}/{k}") for k in ("mean", "components", "std")):
        return None
    if corpus and _corpus_pose_source(corpus) == "groundtruth":
        return None
    out = {k: project.store.array(f"{key}/{k}") for k in ("mean", "components", "std")}
    return None if any(v is None for v in out.values()) else {k: np.asarray(v, float) for k, v in out.items()}


def _corpus_pose_source(corpus: str) -> str:
    """The pose_source a corpus file was exported with ("" when unreadable or not recorded)."""
    try:
        from learning.corpus_reader import Corpus

        with Corpus(corpus) as c:
            prov = json.loads(c.provenance)
    except Exception:  # noqa: BLE001 - an unreadable corpus only means no face model is matched to it
        return ""
    return str(prov.get("pose_source", "")) if isinstance(prov, dict) else ""


def mesh_triangles(project: Any, n_points: int) -> np.ndarray | None:
    """The project markup's own triangles (K × 3) when it has `n_points` points and defines them, else None
    (the animation then triangulates the reference shape itself)."""
    if project is None:
        return None
    from tracking.markup import project_markup

    try:
        m = project_markup(project)
    except Exception:  # noqa: BLE001 - a damaged markup.toml is reported where it is edited, not here
        return None
    return np.asarray(m.triangles, int) if m.n_points == n_points and m.triangles else None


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


def run_corpus(run_dir: str) -> str:
    """The corpus a run was trained on (config.json 'corpus'; InputError naming the file otherwise)."""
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


def write_pairs(folder: Path, name: str, result: dict[str, Any], pairs: list[Any]) -> Path:
    """<folder>/<name>.json (the full result) and <name>_pairs.npz (truth, prediction, samples, audio and face
    PCA coefficients per utterance, no pickles); returns the .npz path."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"{name}.json").write_text(json.dumps(result), encoding="utf-8")
    arrays: dict[str, np.ndarray] = {"uids": np.array([p.uid for p in pairs], dtype=str),
                                     "subjects": np.array([p.subject for p in pairs], dtype=str)}
    null_keys = sorted({k for p in pairs for k in p.nulls})
    arrays["null_keys"] = np.array(null_keys, dtype=str)
    for i, p in enumerate(pairs):
        arrays[f"truth_{i}"], arrays[f"pred_{i}"] = np.asarray(p.truth), np.asarray(p.pred)
        for key in ("samples", "audio", "face_truth", "face_pred"):
            if getattr(p, key) is not None:
                arrays[f"{key}_{i}"] = np.asarray(getattr(p, key))
        for j, key in enumerate(null_keys):
            if key in p.nulls:
                arrays[f"null{j}_{i}"] = np.asarray(p.nulls[key], np.float32)
    path = folder / f"{name}_pairs.npz"
    np.savez_compressed(path, **arrays)
    return path


def read_pairs(path: str | Path) -> list[Any]:
    """The Pairs write_pairs wrote ([] when the file is absent)."""
    from learning.evaluate import Pair

    if not path or not Path(path).is_file():
        return []
    with np.load(path, allow_pickle=False) as z:
        keys = [str(k) for k in z["null_keys"]] if "null_keys" in z else []
        return [Pair(uid=str(u), truth=z[f"truth_{i}"], pred=z[f"pred_{i}"], subject=str(s),
                     samples=z[f"samples_{i}"] if f"samples_{i}" in z else None,
                     audio=z[f"audio_{i}"] if f"audio_{i}" in z else None,
                     face_truth=z[f"face_truth_{i}"] if f"face_truth_{i}" in z else None,
                     face_pred=z[f"face_pred_{i}"] if f"face_pred_{i}" in z else None,
                     nulls={k: z[f"null{j}_{i}"] for j, k in enumerate(keys) if f"null{j}_{i}" in z})
                for i, (u, s) in enumerate(zip(z["uids"], z["subjects"], strict=True))]
