"""The curated corpus: reproducible splits, export to one self-describing HDF5 file, and its statistics.

Splits: utterances are grouped by their utterance id (the speaker row and the listener rows made from it
share audio, so they always share a split). The held-out test groups are drawn first, uniformly at random
over the whole corpus (seeded), and depend only on the seed and the set of ids; the rest is then split
90 % train / 10 % validation. Scalers (mean/std per stream) are fitted on the train split only.

Export streams: `CorpusWriter` writes each utterance as it is added and keeps only running statistics for
the scalers (count, mean and centred sum of squares per column, merged pairwise as Chan, Golub and LeVeque
do), so a caller that adds utterances take by take holds one take's features at a time; `export` is that
writer over a list.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from capture.rates import THESIS_RATE, parse_rate
from capture.store import new_h5
from geometry.errors import InputError
from learning.features.phones import PHONE_LABELS

SCHEMA_VERSION = 1
STREAMS = ("logfbank", "mfcc", "energy", "f0", "phones", "pose", "pca")
AXES = ("nod", "yaw", "roll", "tx", "ty", "tz")
SPLITS = ("train", "val", "test")


@dataclass
class CorpusItem:
    """One curated utterance: metadata and per-frame streams (all the same number of frames)."""

    uid: str
    group: str  # utterance id shared by the speaker row and its listener rows
    subject: str
    role: str
    voice: str
    take: str
    start_frame: int
    end_frame: int
    transcript: str
    streams: dict[str, np.ndarray] = field(default_factory=dict)
    audio: np.ndarray | None = None
    split: str = ""

    @property
    def frames(self) -> int:
        """Frame count (end exclusive)."""
        return self.end_frame - self.start_frame


def assign_splits(groups: Iterable[str], seed: int, test_fraction: float = 0.1,
                  val_fraction: float = 0.1) -> dict[str, str]:
    """Group id -> "train" | "val" | "test"; the test draw comes first and depends only on seed and ids."""
    ids = sorted(set(groups))
    if not ids:
        return {}
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7E57]))
    n_test = min(len(ids) - 1, max(1, int(round(test_fraction * len(ids))))) if len(ids) > 1 else 0
    order = rng.permutation(len(ids))
    test = {ids[i] for i in order[:n_test]}
    rest = [g for g in ids if g not in test]
    rng_val = np.random.default_rng(np.random.SeedSequence([int(seed), 0x7A1]))
    n_val = min(len(rest) - 1, max(1, int(round(val_fraction * len(rest))))) if len(rest) > 1 else 0
    val = {rest[i] for i in rng_val.permutation(len(rest))[:n_val]}
    return {g: "test" if g in test else "val" if g in val else "train" for g in ids}


def fit_scalers(items: list[CorpusItem]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Mean and std per stream column over the train split's frames."""
    train = [it for it in items if it.split == "train"]
    if not train:
        raise InputError("the train split is empty", hint="add utterances or lower the held-out fractions")
    out = {}
    for name in STREAMS:
        arrs = [it.streams[name] for it in train if name in it.streams]
        if not arrs:
            continue
        x = np.concatenate([a.reshape(len(a), -1).astype(np.float64) for a in arrs])
        out[name] = (x.mean(0).astype(np.float32), x.std(0).astype(np.float32))
    return out


class RunningStats:
    """Per-column count, mean and centred sum of squares of 2-D blocks, merged pairwise (Chan et al. 1979):
    the same mean and (population) std as np.mean / np.std over the concatenated blocks, in float64."""

    def __init__(self) -> None:
        self.n = 0
        self.mean: np.ndarray | None = None
        self.m2: np.ndarray | None = None

    def add(self, block: np.ndarray) -> None:
        """Merge a block (frames x columns) into the statistics."""
        x = np.asarray(block, np.float64).reshape(len(block), -1)
        if len(x) == 0:
            return
        n_b, mean_b = len(x), x.mean(0)
        m2_b = ((x - mean_b) ** 2).sum(0)
        if self.n == 0:
            self.n, self.mean, self.m2 = n_b, mean_b, m2_b
            return
        n = self.n + n_b
        d = mean_b - self.mean
        self.mean = self.mean + d * (n_b / n)
        self.m2 = self.m2 + m2_b + d * d * (self.n * n_b / n)
        self.n = n

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """(mean, std) as float32."""
        return self.mean.astype(np.float32), np.sqrt(self.m2 / self.n).astype(np.float32)


class CorpusWriter:
    """Writes a corpus HDF5 utterance by utterance (into a temporary file renamed into place on `close`);
    scalers come from running statistics of the train utterances, so nothing but one utterance is held."""

    def __init__(self, f: h5py.File, *, seed: int, provenance: dict[str, Any], fps: str = THESIS_RATE,
                 audio_rate_hz: int = 16000) -> None:
        self.f = f
        f.attrs["schema_version"] = SCHEMA_VERSION
        f.attrs["fps"] = fps
        f.attrs["audio_rate_hz"] = audio_rate_hz
        f.attrs["seed"] = int(seed)
        f.attrs["provenance"] = json.dumps({**provenance, "created": time.strftime("%Y-%m-%dT%H:%M:%SZ",
                                                                                   time.gmtime())})
        self.ug = f.create_group("utterances")
        self.rows: list[CorpusItem] = []  # metadata only (no streams, no audio): the index and the splits
        self.stats: dict[str, RunningStats] = {}

    def add(self, it: CorpusItem) -> None:
        """Check and write one utterance; its streams count towards the scalers when it is in train."""
        for name, a in it.streams.items():
            if len(a) != it.frames:
                raise InputError(f"utterance {it.uid}: stream {name} has {len(a)} frames, expected {it.frames}")
            if np.asarray(a).dtype.kind == "f" and not np.isfinite(a).all():
                raise InputError(f"utterance {it.uid}: stream {name} has missing (NaN) frames",
                                 hint="leave the utterance out or fill its gaps before export")
        g = self.ug.create_group(it.uid)
        for k in ("subject", "role", "voice", "take", "transcript", "split", "group"):
            g.attrs[k] = getattr(it, k)
        g.attrs["start_frame"] = it.start_frame
        g.attrs["end_frame"] = it.end_frame
        for name, a in it.streams.items():
            dt = np.uint8 if name == "phones" else np.float32
            g.create_dataset(name, data=np.asarray(a, dt), compression="gzip", compression_opts=1)
            if it.split == "train" and name in STREAMS:
                self.stats.setdefault(name, RunningStats()).add(a)
        if it.audio is not None:
            g.create_dataset("audio", data=np.asarray(it.audio, np.float32), compression="gzip",
                             compression_opts=1)
        self.rows.append(CorpusItem(it.uid, it.group, it.subject, it.role, it.voice, it.take, it.start_frame,
                                    it.end_frame, it.transcript, split=it.split))

    def finish(self) -> None:
        """Write the index, the splits, the scalers and the phone labels (refused when nothing was added or
        the train split is empty)."""
        if not self.rows:
            raise InputError("no utterances to export", hint="check the utterance table and exclusions")
        if not any(it.split == "train" for it in self.rows):
            raise InputError("the train split is empty", hint="add utterances or lower the held-out fractions")
        f = self.f
        write_index(f, self.rows)
        sg = f.create_group("splits")
        for s in SPLITS:
            sg.create_dataset(s, data=np.array([it.uid for it in self.rows if it.split == s],
                                               dtype=h5py.string_dtype()))
        sc = f.create_group("scalers")
        for name in STREAMS:
            if name in self.stats:
                m, sd = self.stats[name].result()
                g = sc.create_group(name)
                g.create_dataset("mean", data=m)
                g.create_dataset("std", data=sd)
        f.create_dataset("phone_labels", data=np.array(PHONE_LABELS, dtype=h5py.string_dtype()))


@contextlib.contextmanager
def corpus_writer(path: str | os.PathLike, **kwargs: Any) -> Iterator[CorpusWriter]:
    """A CorpusWriter on a new file at `path`, committed (renamed into place) only when the block succeeds."""
    with new_h5(path) as f:
        w = CorpusWriter(f, **kwargs)
        yield w
        w.finish()


def export(path: str | os.PathLike, items: Iterable[CorpusItem], *, seed: int, provenance: dict[str, Any],
           fps: str = THESIS_RATE, audio_rate_hz: int = 16000) -> Path:
    """Write the corpus HDF5 (atomically: a temporary file renamed into place), utterance by utterance:
    `items` may be a generator that makes each utterance only when it is written."""
    path = Path(path)
    with corpus_writer(path, seed=seed, provenance=provenance, fps=fps, audio_rate_hz=audio_rate_hz) as w:
        for it in items:
            w.add(it)
    return path


INDEX_TEXT = ("uid", "subject", "role", "voice", "take", "split", "transcript")
INDEX_FRAMES = ("start_frame", "end_frame")


def write_index(f: h5py.File, items: list[CorpusItem]) -> None:
    """/index: one dataset per column and a row per utterance (uid order, as /utterances lists them), so a
    reader lists the whole corpus in a few reads instead of one per utterance (learning/corpus_reader.py)."""
    rows = sorted(items, key=lambda it: it.uid)
    g = f.create_group("index")
    for k in INDEX_TEXT:
        g.create_dataset(k, data=np.array([getattr(it, k) for it in rows], dtype=h5py.string_dtype()))
    for k in INDEX_FRAMES:
        g.create_dataset(k, data=np.array([getattr(it, k) for it in rows], np.int64))


def _text(v: Any) -> str:
    """HDF5 string attribute -> str."""
    return v.decode() if isinstance(v, bytes) else str(v)


def axis_stats(pose: np.ndarray) -> dict[str, dict[str, float]]:
    """Per axis (nod, yaw, roll deg; tx, ty, tz mm): min, max, mean, std over frames (geometry.pose's statistics)."""
    from geometry.pose import axis_statistics

    return axis_statistics(pose, AXES[:pose.shape[1]]) if len(pose) else {}


def info(path: str | os.PathLike) -> dict[str, Any]:
    """Counts, frames, durations and per-axis pose statistics per split, subject and role."""
    path = Path(path)
    if not path.is_file():
        raise InputError("corpus file not found", path=path, hint="export one with `headpose corpus export`")
    try:
        f = h5py.File(path, "r")
    except OSError:
        raise InputError("not a readable HDF5 corpus", path=path, hint="export it again") from None
    with f:
        if "utterances" not in f or "splits" not in f or int(f.attrs.get("schema_version", -1)) < 0:
            hint = ("this is a project's store; export its corpus with `headpose corpus export`"
                    if "journal_seq" in f.attrs else "export one with `headpose corpus export`")
            raise InputError("not a corpus file (no /utterances and /splits)", path=path, hint=hint)
        fps = float(parse_rate(_text(f.attrs.get("fps", THESIS_RATE))))
        groups: dict[str, list[np.ndarray]] = {}
        counts: dict[str, int] = {}
        lengths: dict[str, int] = {}
        for g in f["utterances"].values():
            key = f"{_text(g.attrs['split'])}/{_text(g.attrs['subject'])}/{_text(g.attrs['role'])}"
            pose = g["pose"][()] if "pose" in g else np.zeros((0, 6), np.float32)  # none: a one-camera corpus
            groups.setdefault(key, []).append(pose)
            counts[key] = counts.get(key, 0) + 1
            n = len(pose) if "pose" in g else int(g.attrs["end_frame"]) - int(g.attrs["start_frame"])
            lengths[key] = lengths.get(key, 0) + n
        out = {"path": str(path), "fps": _text(f.attrs.get("fps")), "seed": int(f.attrs.get("seed", 0)),
               "utterances": sum(counts.values()),
               "splits": {s: int(len(f["splits"][s])) for s in SPLITS if "splits" in f and s in f["splits"]},
               "provenance": json.loads(_text(f.attrs.get("provenance", "{}"))), "groups": {}}
        for key in sorted(groups):
            poses = groups[key]
            frames = lengths[key]
            cat = np.concatenate(poses)
            out["groups"][key] = {"utterances": counts[key], "frames": frames,
                                  "duration_s": frames / fps, "pose": axis_stats(cat)}
        out["frames"] = int(sum(g["frames"] for g in out["groups"].values()))
    return out
