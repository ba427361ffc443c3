"""Read-only access to a corpus HDF5 file (schema 1), with clear errors for anything a model cannot use.

The layout is the one learning/corpus.py writes: root attrs (schema_version, fps, audio_rate_hz, seed,
provenance), /utterances/<uid>/ (attrs subject, role, voice, take, start_frame, end_frame, transcript,
split; per-frame datasets), /splits/<split> (uid strings), /scalers/<stream>/{mean,std} (train split only),
/phone_labels. This module never writes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from capture.rates import THESIS_RATE
from geometry.errors import InputError
from geometry.shape_pca import RunningMoments

SCHEMA_VERSION = 1
SPLITS = ("train", "val", "test")
# Expected per-frame width of each stream; None = any width (checked against the model instead).
STREAM_WIDTHS: dict[str, int | None] = {
    "logfbank": 40, "mfcc": 40, "energy": 1, "f0": 2, "phones": 71, "pose": 6, "pca": None,
}
MIN_STD = 1e-6
POSE_STREAMS = ("pose", "pca")  # from reconstruction: absent from a one-camera corpus
REOPEN_EVERY = 256  # utterances visited between reopenings of the file (see Corpus._utterance)


@dataclass(frozen=True)
class UtteranceInfo:
    """Metadata of one corpus utterance."""

    uid: str
    subject: str
    role: str
    voice: str
    take: str
    split: str
    frames: int
    transcript: str
    start_frame: int = 0


@dataclass(frozen=True)
class StreamSummary:
    """One stream over a set of utterances, read one utterance at a time: per column the frame count, min,
    max, mean and (population) std, and a thinned sample (every step-th frame of their concatenation)."""

    frames: int
    minimum: np.ndarray
    maximum: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    sample: np.ndarray


def _text(v: Any) -> str:
    """HDF5 attribute or array element -> str."""
    if isinstance(v, bytes):
        return v.decode("utf-8")
    if isinstance(v, np.ndarray) and v.shape == ():
        return _text(v[()])
    return str(v)


class Corpus:
    """An open corpus file: metadata is read once; arrays are read on demand."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError("corpus file not found", path=self.path,
                             hint="build one with `headpose corpus` or pass the path of an existing corpus.h5")
        try:
            self._f = h5py.File(self.path, "r")
        except OSError as e:
            raise InputError(f"not a readable HDF5 corpus ({e})", path=self.path,
                             hint="rebuild the corpus; the file is damaged or not HDF5") from None
        self._visits = 0
        self._check_schema()
        self.fps = _text(self._f.attrs.get("fps", THESIS_RATE))
        self.audio_rate_hz = int(self._f.attrs.get("audio_rate_hz", 16000))
        self.seed = int(self._f.attrs.get("seed", 0))
        self.provenance = _text(self._f.attrs.get("provenance", "{}"))
        self.utterances = self._read_utterances()

    def close(self) -> None:
        """Close the file."""
        self._f.close()

    def _utterance(self, uid: str) -> h5py.Group:
        """One utterance's group. HDF5 keeps state for every object visited while a file stays open (~24 kB
        per utterance: +260 MB over a 6 h corpus), so the file is reopened every REOPEN_EVERY visits and
        streaming over the corpus stays flat in memory."""
        self._visits += 1
        if self._visits % REOPEN_EVERY == 0:
            self._f.close()
            self._f = h5py.File(self.path, "r")
        return self._f["utterances"][uid]

    def __enter__(self) -> Corpus:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _check_schema(self) -> None:
        """Refuse files written by a newer schema or without the corpus groups."""
        version = int(self._f.attrs.get("schema_version", -1))
        if version < 0 or "utterances" not in self._f:
            raise InputError("not a head-pose corpus (no schema_version or /utterances)", path=self.path,
                             hint="pass a corpus.h5 written by `headpose corpus`")
        if version > SCHEMA_VERSION:
            raise InputError(f"corpus schema {version} is newer than this software reads ({SCHEMA_VERSION})",
                             path=self.path, hint="update the workstation software")

    def _read_utterances(self) -> dict[str, UtteranceInfo]:
        """Metadata of every utterance, keyed by uid: from /index in a few reads when the file has one (written
        since the index was added), else from each utterance's attributes."""
        if "index" in self._f:
            return self._read_index()
        out = {}
        for uid in list(self._f["utterances"]):
            g = self._utterance(uid)
            a = g.attrs
            frames = int(g["pose"].shape[0]) if "pose" in g else int(a.get("end_frame", 0)) - int(
                a.get("start_frame", 0))
            out[uid] = UtteranceInfo(uid, _text(a.get("subject", "")), _text(a.get("role", "speaker")),
                                     _text(a.get("voice", a.get("subject", ""))), _text(a.get("take", "")),
                                     _text(a.get("split", "")), frames, _text(a.get("transcript", "")),
                                     int(a.get("start_frame", 0)))
        return out

    def _read_index(self) -> dict[str, UtteranceInfo]:
        """Metadata of every utterance from the /index columns."""
        g = self._f["index"]
        text = {k: [_text(v) for v in g[k][()]] for k in ("uid", "subject", "role", "voice", "take", "split",
                                                        "transcript")}
        start, end = (np.asarray(g[k][()], np.int64) for k in ("start_frame", "end_frame"))
        return {uid: UtteranceInfo(uid, text["subject"][i], text["role"][i], text["voice"][i], text["take"][i],
                                   text["split"][i], int(end[i] - start[i]), text["transcript"][i], int(start[i]))
                for i, uid in enumerate(text["uid"])}

    # -- splits and selection -------------------------------------------------------------------

    def split(self, name: str) -> list[str]:
        """The uids of one split (error if the split is missing or empty)."""
        if "splits" not in self._f or name not in self._f["splits"]:
            raise InputError(f"corpus has no '{name}' split", path=self.path,
                             hint="rebuild the corpus with train/val/test splits")
        uids = [_text(u) for u in self._f["splits"][name][()]]
        missing = [u for u in uids if u not in self.utterances]
        if missing:
            raise InputError(f"split '{name}' names utterances that are not in the file: {missing[:3]}",
                             path=self.path, hint="rebuild the corpus; it is inconsistent")
        return uids

    def select(self, split: str, *, role: str | None = None, subject: str | None = None) -> list[str]:
        """The uids of a split filtered by role and subject (error if nothing is left)."""
        uids = [u for u in self.split(split)
                if (role is None or self.utterances[u].role == role)
                and (subject is None or self.utterances[u].subject == subject)]
        if not uids:
            what = ", ".join(f"{k}={v}" for k, v in (("role", role), ("subject", subject)) if v)
            raise InputError(f"the '{split}' split has no utterances with {what or 'any attributes'}",
                             path=self.path, hint=f"subjects in this corpus: {', '.join(self.subjects())}")
        return uids

    def subjects(self) -> list[str]:
        """Subjects with at least one utterance, sorted."""
        return sorted({u.subject for u in self.utterances.values()})

    # -- arrays -----------------------------------------------------------------------------------

    def width(self, stream: str) -> int:
        """Per-frame width of a stream, checked against the schema's expected width."""
        if stream not in STREAM_WIDTHS and _derived(stream):
            from learning.features import derived

            return derived.width(self, stream)
        for g in self._f["utterances"].values():
            if stream in g:
                w = int(g[stream].shape[1]) if g[stream].ndim == 2 else 1
                expected = STREAM_WIDTHS.get(stream)
                if expected is not None and w != expected:
                    raise InputError(f"stream '{stream}' has {w} values per frame, expected {expected}",
                                     path=self.path, hint="rebuild the corpus with this software's features")
                return w
            break
        self._missing(stream)

    def array(self, uid: str, stream: str) -> np.ndarray:
        """One utterance's stream as float32 (frames × width)."""
        g = self._utterance(uid)
        if stream not in g and _derived(stream):
            from learning.features import derived

            return derived.array(self, uid, stream)
        if stream not in g:
            if self.no_pose and stream in POSE_STREAMS:
                self._missing(stream)
            raise InputError(f"utterance {uid} has no '{stream}' stream", path=self.path,
                             hint="rebuild the corpus")
        a = np.asarray(g[stream][()], dtype=np.float32)
        return a.reshape(len(a), -1)

    def has(self, uid: str, stream: str) -> bool:
        """Whether an utterance carries a stream."""
        return stream in self._utterance(uid)

    def summarise(self, stream: str, uids: list[str], max_sample: int) -> StreamSummary:
        """Statistics and a sample of at most ~2 x max_sample frames of a stream over `uids` (those carrying
        it), holding one utterance's array at a time: memory stays flat in the size of the corpus."""
        uids = [u for u in uids if self.has(u, stream)]
        total = sum(int(self._utterance(u)[stream].shape[0]) for u in uids)
        step, seen = max(1, total // max(max_sample, 1)), 0
        moments, lo, hi, picks = RunningMoments(), None, None, []
        for u in uids:
            a = self.array(u, stream).astype(np.float64)
            picks.append(a[(-seen) % step:: step].copy())  # a copy: a view would keep all of `a` alive
            seen += len(a)
            if len(a):
                moments.update(a)
                lo = a.min(0) if lo is None else np.minimum(lo, a.min(0))
                hi = a.max(0) if hi is None else np.maximum(hi, a.max(0))
        if not moments.count:
            empty = np.full(self.width(stream), np.nan)
            return StreamSummary(0, empty, empty, empty, empty, np.zeros((0, len(empty))))
        std = np.sqrt(np.diag(moments.scatter) / moments.count)
        return StreamSummary(moments.count, lo, hi, moments.mean, std, np.concatenate(picks))

    def scaler(self, stream: str) -> tuple[np.ndarray, np.ndarray]:
        """(mean, std) fitted on the train split; std floored so constant columns stay finite."""
        key = f"scalers/{stream}"
        if key not in self._f and _derived(stream):
            from learning.features import derived

            return derived.scaler(self, stream)
        if key not in self._f and self.no_pose and stream in POSE_STREAMS:
            self._missing(stream)
        if key not in self._f:
            raise InputError(f"corpus has no scaler for '{stream}'", path=self.path,
                             hint="rebuild the corpus (scalers are fitted on the train split)")
        mean = np.asarray(self._f[key]["mean"][()], dtype=np.float32).reshape(-1)
        std = np.asarray(self._f[key]["std"][()], dtype=np.float32).reshape(-1)
        return mean, np.where(std > MIN_STD, std, 1.0).astype(np.float32)

    @property
    def no_pose(self) -> str:
        """Why the corpus has no 3D pose streams (a one-camera rig, not reconstructed), or "" when it has them."""
        prov = _json(self.provenance)
        return str(prov.get("no_pose", "")) if isinstance(prov, dict) else ""

    def _missing(self, stream: str) -> None:
        """Refuse, in one line, a stream the corpus does not hold (saying why when it is the 3D pose)."""
        if self.no_pose and stream in POSE_STREAMS:
            raise InputError(f"the corpus has no '{stream}' stream ({self.no_pose})", path=self.path,
                             hint="models need 3D head pose: reconstruct a rig with two calibrated views per "
                             "subject, then export the corpus again")
        raise InputError(f"corpus has no '{stream}' stream", path=self.path,
                         hint="rebuild the corpus with that feature, or train on another one")

    def phone_labels(self) -> list[str]:
        """The one-hot column labels of the phones stream."""
        return [_text(s) for s in self._f["phone_labels"][()]] if "phone_labels" in self._f else []

    def summary(self) -> dict[str, Any]:
        """Counts per split, role and subject (for the CLI and GUI)."""
        counts: dict[str, int] = {}
        for u in self.utterances.values():
            k = f"{u.split}/{u.role}/{u.subject}"
            counts[k] = counts.get(k, 0) + 1
        return {"path": str(self.path), "fps": self.fps, "utterances": len(self.utterances),
                "subjects": self.subjects(), "counts": counts, "provenance": _json(self.provenance)}


def _derived(stream: str) -> bool:
    """Whether a stream is computed from stored ones (learned front ends, text, concatenations)."""
    from learning.features.derived import is_derived

    return is_derived(stream)


def _json(text: str) -> Any:
    """Parse JSON provenance, keeping the raw text if it is not JSON."""
    try:
        return json.loads(text)
    except ValueError:
        return text
