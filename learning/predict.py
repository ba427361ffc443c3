"""Load a trained run (best.pt, read without executing code) and predict whole utterances in real units.

The networks run on any sequence length, so evaluation feeds each full utterance at once. Predictions are
de-standardised with the run's own train scalers; the CVAE draws N samples per utterance (z ~ N(0, I)).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, replace
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from geometry.errors import InputError
from learning import metrics
from learning.corpus_reader import Corpus
from learning.features.audio import SAMPLE_RATE_HZ, FeatureConfig, at_rate, preset
from learning.models import registry
from learning.train import data_filter, load_checkpoint, scalers_from, selections, target_widths
from learning.windows import Scaler, read_streams


@dataclass
class Run:
    """A trained model ready for inference."""

    run_dir: Path
    config: dict[str, Any]
    model: nn.Module
    x_scaler: Scaler
    y_scaler: Scaler

    @property
    def arch(self) -> str:
        """blstm | cvae | joint."""
        return registry.kind(self.config["model"]).arch

    def predict(self, x: np.ndarray, samples: int = 1, seed: int = 0) -> np.ndarray:
        """Real-unit features (T × Dx) -> predictions (T × Dy), or (samples × T × Dy) for a CVAE."""
        x = np.asarray(x, np.float32)
        if x.ndim != 2 or x.shape[1] != len(self.x_scaler.mean):
            raise InputError(f"model expects {len(self.x_scaler.mean)} '{self.config['features']}' values per "
                             f"frame, got {x.shape[-1] if x.ndim else 0}",
                             hint="use a corpus or features of the kind the model was trained on")
        xt = torch.from_numpy(self.x_scaler.apply(x).astype(np.float32))
        with torch.no_grad():
            if self.arch == "cvae":
                g = torch.Generator().manual_seed(seed)
                z = self.model.sample(xt, max(samples, 1), generator=g).numpy()
                return self.y_scaler.undo(z)
            return self.y_scaler.undo(self.model(xt[None]).numpy()[0])


def load_run(run_dir: str | Path, checkpoint: str = "best.pt") -> Run:
    """Rebuild the network of a run folder from its best checkpoint (config + scalers inside it)."""
    run_dir = Path(run_dir)
    ck = load_checkpoint(run_dir / checkpoint)
    cfg = json.loads(ck["config_json"])
    xs, ys = scalers_from(ck)
    widths = [int(w) for w in cfg["target_widths"]]
    model = registry.build(cfg, len(xs.mean), widths)
    try:
        model.load_state_dict(ck["model"])
    except RuntimeError as e:
        raise InputError(f"weights do not fit the model in config ({str(e).splitlines()[0][:120]})",
                         path=run_dir / checkpoint, hint="the run folder is damaged; retrain") from None
    model.eval()
    return Run(run_dir, cfg, model, xs, ys)


def check_compatible(run: Run, corpus: Corpus) -> None:
    """Refuse a corpus whose streams do not match what the model was trained on."""
    inputs, targets = selections(run.config)
    for sel in inputs:
        w = corpus.width(sel.stream)
        if w != len(run.x_scaler.mean):
            raise InputError(f"model '{run.config['model']}' was trained on {len(run.x_scaler.mean)} "
                             f"'{sel.stream}' values per frame, this corpus has {w}", path=corpus.path,
                             hint="predict on a corpus built with the same features")
    if sum(target_widths(run.config, corpus)) != len(run.y_scaler.mean):
        raise InputError("model targets do not match this corpus' pose/PCA streams", path=corpus.path,
                         hint="use the corpus (or subject's PCA model) the run was trained on")


def predict_corpus(run: Run, corpus_path: str | Path, split: str = "test", samples: int = 1,
                   seed: int = 0, uids: list[str] | None = None) -> dict[str, dict[str, np.ndarray]]:
    """{uid: {"pred": ..., "truth": ...}} for the run's utterances (role, subject) of a split, real units."""
    out = {}
    with Corpus(corpus_path) as c:
        check_compatible(run, c)
        role, subject = data_filter(dict(run.config), c)
        inputs, targets = selections(run.config)
        for i, uid in enumerate(uids or c.select(split, role=role, subject=subject)):
            x = read_streams(c, uid, inputs)
            out[uid] = {"pred": run.predict(x, samples=samples, seed=seed + i),
                        "truth": read_streams(c, uid, targets), "subject": c.utterances[uid].subject}
    return out


def subject_mean(corpus_path: str | Path, run: Run, subject: str | None) -> np.ndarray:
    """Mean target over the train split of one subject (the mean-pose baseline), real units."""
    with Corpus(corpus_path) as c:
        role, _ = data_filter(dict(run.config), c)
        _, targets = selections(run.config)
        ys = [read_streams(c, u, targets) for u in c.select("train", role=role, subject=subject)]
    return np.concatenate(ys).mean(0)


def evaluate(run: Run, corpus_path: str | Path, split: str = "test") -> dict[str, float]:
    """Held-out scores over the rotation columns (deg): model vs the subject's mean pose.

    RMSE pools every frame and axis; pooled CCA fits one projection over all utterances concatenated
    (learning.metrics.cca_pooled). A constant baseline has no correlation, so its CCA is 0.
    """
    res = predict_corpus(run, corpus_path, split)
    rot = _rotation_columns(run)
    truths, preds, means = [], [], []
    baselines: dict[str | None, np.ndarray] = {}
    for r in res.values():
        pred = r["pred"] if r["pred"].ndim == 2 else r["pred"].mean(0)
        if r["subject"] not in baselines:
            baselines[r["subject"]] = subject_mean(corpus_path, run, r["subject"])[rot]
        truths.append(r["truth"][:, rot])
        preds.append(pred[:, rot])
        means.append(np.broadcast_to(baselines[r["subject"]], r["truth"][:, rot].shape))
    t, p, m = np.concatenate(truths), np.concatenate(preds), np.concatenate(means)
    return {"rmse_deg": metrics.rmse(t, p)[1], "pooled_cca": metrics.cca_pooled(truths, preds)["r"],
            "mean_pose_rmse_deg": metrics.rmse(t, m)[1],
            "mean_pose_pooled_cca": metrics.cca_pooled(truths, means)["r"], "utterances": len(res)}


def _rotation_columns(run: Run) -> list[int]:
    """Indices of nod, yaw, roll within the run's target vector."""
    k = registry.kind(run.config["model"])
    start = 0
    for sel, width in zip(k.targets, run.config["target_widths"], strict=True):
        if sel.stream == "pose":
            return list(range(start, start + 3))
        start += width
    raise InputError(f"model '{run.config['model']}' predicts no head rotation", hint="evaluate a pose model")


@dataclass(frozen=True)
class FrontEnd:
    """The speech front end a run was trained on: feature kind, preset, clock and audio rate."""

    feature: str
    preset: str
    config: FeatureConfig
    fps: Fraction
    audio_rate_hz: int
    source: str  # where the settings came from (the run's corpus, or the defaults)


def front_end(run: Run) -> FrontEnd:
    """The run's feature settings and frame rate, read from its corpus (attrs fps, audio_rate_hz, provenance)."""
    from capture.rates import THESIS_RATE, parse_rate

    feature = str(run.config["features"])
    corpus = Path(str(run.config.get("corpus", "")))
    preset_name, fps_text, rate_hz, source = "thesis", THESIS_RATE, SAMPLE_RATE_HZ, "defaults (run's corpus not found)"
    if corpus.is_file():
        with Corpus(corpus) as c:
            prov = json.loads(c.provenance) if c.provenance.strip().startswith("{") else {}
            preset_name, fps_text, rate_hz = prov.get("preset") or "thesis", c.fps or THESIS_RATE, c.audio_rate_hz
        source = str(corpus)
    fps = parse_rate(fps_text)
    # the corpus job frames every preset on the exact video clock (one feature frame per video frame)
    cfg = at_rate(replace(preset(preset_name), clock="exact", sample_rate_hz=int(rate_hz)), fps)
    return FrontEnd(feature, preset_name, cfg, fps, int(rate_hz), source)


def audio_features(run: Run, path: str | Path) -> tuple[np.ndarray, FrontEnd, list[str]]:
    """The run's input features (frames × dims) for an audio file or a video's sound track, and its notes."""
    from learning.features.extract import EXTRACTORS, extract
    from learning.features.io import load_audio

    fe = front_end(run)
    if fe.feature not in EXTRACTORS:
        raise InputError(f"model '{run.config['model']}' reads '{fe.feature}', which audio alone cannot give",
                         path=path, hint="predict on a corpus that holds those features")
    a = load_audio(path, fe.audio_rate_hz)
    return extract(fe.feature, a.samples, fe.config), fe, a.messages


def predict_audio_file(run: Run, path: str | Path, samples: int = 1, seed: int = 0) -> np.ndarray:
    """Predict from an audio file at the run's own front end and frame rate (T × Dy, or N × T × Dy for a CVAE)."""
    x, _, _ = audio_features(run, path)
    return run.predict(x, samples=samples, seed=seed)


UNITS = {"rotation": "deg (nod, yaw, roll), frames x 3", "translation": "mm (tx, ty, tz), frames x 3",
         "pca": "face deformation PCA weights (the subject's shape model units), frames x K",
         "samples": "CVAE trajectories, samples x frames x 6 (rotation deg, translation mm)"}


def named_outputs(run: Run, pred: np.ndarray) -> dict[str, np.ndarray]:
    """Split a prediction (T × Dy, or N × T × Dy) into rotation / translation / pca (+ CVAE samples).

    A CVAE's `rotation`/`translation` are its first sample (as `evaluate` scores it); `samples` holds all.
    """
    pred = np.asarray(pred, np.float32)
    first = pred[0] if pred.ndim == 3 else pred
    out: dict[str, np.ndarray] = {}
    start = 0
    k = registry.kind(run.config["model"])
    for sel, width in zip(k.targets, run.config["target_widths"], strict=True):
        block = first[:, start:start + int(width)]
        if sel.stream == "pose":
            out["rotation"] = block[:, :3]
            if block.shape[1] >= 6:
                out["translation"] = block[:, 3:6]
        else:
            out[sel.stream] = block
        start += int(width)
    if pred.ndim == 3:
        out["samples"] = pred
    return out


def predict_audio_arrays(run: Run, path: str | Path, samples: int = 1, seed: int = 0
                         ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The npz arrays of `headpose predict RUN AUDIO` (named outputs, units, clock) and a JSON summary."""
    from capture.rates import rate_label

    x, fe, notes = audio_features(run, path)
    if run.arch != "cvae" and samples > 1:
        notes.append(f"model '{run.config['model']}' is deterministic: --samples {samples} ignored")
    pred = run.predict(x, samples=samples, seed=seed)
    arrays = named_outputs(run, pred)
    frames = len(x)
    info = {"source": str(path), "frames": frames, "fps": rate_label(fe.fps),
            "fps_exact": f"{fe.fps.numerator}/{fe.fps.denominator}", "duration_s": frames / float(fe.fps),
            "features": fe.feature, "preset": fe.preset, "settings_from": fe.source,
            "arrays": {k: list(v.shape) for k, v in arrays.items()}}
    units = {k: UNITS[k] for k in arrays if k in UNITS}
    arrays.update(uids=np.array([Path(path).stem]), fps=np.array(info["fps_exact"]), frames=np.array(frames),
                  units=np.array(json.dumps(units)), model=np.array(str(run.config["model"])))
    return arrays, {**info, "notes": notes}
