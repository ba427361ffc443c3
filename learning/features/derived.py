"""Streams a corpus does not store but can compute from what it holds, one frame per video frame, so
`train --features`, `evaluate`, `predict` and `corpus correlate` read them like any stored stream:

- `learned:DIR`: the 40-d output of a trained front end (learning/features/frontend.py) on the utterance's audio;
- `text` (and its parts `text-words`, `text-syntax`, `text-embedding`): word-level features from the
  transcript, held over each word's frames (learning/features/text.py);
- `A+B`: streams concatenated per frame, e.g. `logfbank+text`.

Values are computed once per open corpus and utterance; the scaler of a derived stream is fitted on the train
split, like the stored streams' scalers.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from geometry.errors import InputError

TEXT_STREAMS = ("text", "text-words", "text-syntax", "text-embedding")


def is_derived(name: str) -> bool:
    """Whether a stream name is one this module computes."""
    return name.startswith("learned:") or name in TEXT_STREAMS or "+" in name


def parts(name: str) -> list[str]:
    """The stored or derived streams a concatenation is made of."""
    return name.split("+") if "+" in name and not name.startswith("learned:") else [name]


def _cache(corpus: Any) -> dict:
    """The corpus object's own cache of derived arrays."""
    c = getattr(corpus, "_derived_cache", None)
    if c is None:
        c = {}
        corpus._derived_cache = c
    return c


def n_frames(corpus: Any, uid: str) -> int:
    """The utterance's frame count (its pose, else its LogfBank, else its index entry)."""
    for s in ("pose", "logfbank"):
        if corpus.has(uid, s):
            return len(corpus.array(uid, s))
    return int(corpus.utterances[uid].frames)


def array(corpus: Any, uid: str, name: str) -> np.ndarray:
    """One utterance's derived stream (frames × width, float32)."""
    cache = _cache(corpus)
    key = (uid, name)
    if key in cache:
        return cache[key]
    if "+" in name and not name.startswith("learned:"):
        a = np.concatenate([corpus.array(uid, p) for p in parts(name)], axis=1)
    elif name.startswith("learned:"):
        from learning.features.frontend import load

        fe = load(name.split(":", 1)[1])
        if not corpus.has(uid, "audio"):
            raise InputError(f"utterance {uid} has no audio for the learned front end", path=corpus.path,
                             hint="export the corpus again (it stores each utterance's audio)")
        a = fe.features(corpus.array(uid, "audio")[:, 0], n_frames(corpus, uid))
    else:
        from learning.features.text import text_stream

        a = text_stream(corpus, uid, name)
    a = np.asarray(a, np.float32).reshape(len(a), -1)
    cache[key] = a
    return a


def scaler(corpus: Any, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) of a derived stream over the train split."""
    cache = _cache(corpus)
    if ("scaler", name) in cache:
        return cache[("scaler", name)]
    if "+" in name and not name.startswith("learned:"):
        ms = [corpus.scaler(p) for p in parts(name)]
        out = (np.concatenate([m for m, _ in ms]), np.concatenate([s for _, s in ms]))
    else:
        uids = [u for u in corpus.split("train")
                if name not in TEXT_STREAMS or corpus.utterances[u].transcript.strip()]  # text: those with words
        if not uids:
            raise InputError(f"no train utterance can give '{name}'", path=corpus.path,
                             hint="text streams need transcripts in the utterance table")
        cat = np.concatenate([array(corpus, u, name) for u in uids]).astype(np.float64)
        std = cat.std(0)
        out = (cat.mean(0).astype(np.float32), np.where(std > 1e-6, std, 1.0).astype(np.float32))
    cache[("scaler", name)] = out
    return out


def width(corpus: Any, name: str) -> int:
    """Per-frame width of a derived stream (from the first train utterance)."""
    uids = [u for u in corpus.split("train") if name not in TEXT_STREAMS or corpus.utterances[u].transcript.strip()]
    return int(array(corpus, (uids or corpus.split("train"))[0], name).shape[1])


def accepted_by(kind_features: tuple[str, ...], name: str) -> bool:
    """Whether a model kind that reads `kind_features` may read the derived stream `name` instead: any kind
    whose input is speech (LogfBank or phones) may."""
    return is_derived(name) and any(f in kind_features for f in ("logfbank", "phones"))
