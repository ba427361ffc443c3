"""Offline forced alignment of audio + transcript with pocketsphinx (its wheel ships the US English
model; nothing is downloaded), stress restored from the CMU dictionary, written as a TextGrid.

Robustness over a plain pocketsphinx run:
- transcript markup (<VOCNOISE>, [laugh]) becomes a noise filler; a word missing from the dictionary is
  tried with an inner apostrophe (yknow -> y'know), as a hyphen split or as two dictionary words, and
  otherwise aligned as a spoken-noise filler; every such word is reported by name;
- wide beams, and a ladder of decoder settings (silence / phone-insertion priors, then wider beams):
  when the search fails under one setting the next is tried, so one failure does not fail the file;
- if every setting fails on the whole file, the audio is cut at long pauses (energy), the words are
  shared out over the chunks by their length, and each chunk is aligned on its own (a chunk that still
  fails gets evenly spread phones, and the result says so).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from geometry.errors import InputError
from learning.features.phones import (
    PAUSE,
    SILENCE,
    Interval,
    is_annotation,
    map_intervals,
    normalise_word,
)

RATE_HZ = 16000
MAX_WORDS_PER_S = 10.0  # faster than any speaker: a transcript denser than this is not of this audio
MIN_WORD_BUDGET = 10    # words allowed however short the clip
TIME_BUDGET_S = 60.0    # seconds of decoding allowed, plus TIME_PER_AUDIO_S per second of audio
TIME_PER_AUDIO_S = 20.0
FRAME_S = 0.01  # pocketsphinx frame shift
FRAMES_PER_S = 100
NOISE = "[NOISE]"
SPOKEN_NOISE = "[SPEECH]"
WIDE = {"beam": 1e-100, "wbeam": 1e-80, "pbeam": 1e-100, "maxhmmpf": -1}
SETTINGS: tuple[dict, ...] = (
    {"silprob": 0.1, "pip": 2.0, **WIDE},
    {"silprob": 0.005, **WIDE},
    {"silprob": 0.05, **WIDE},
    {"silprob": 0.005, "beam": 1e-140, "wbeam": 1e-120, "pbeam": 1e-140, "maxhmmpf": -1},
)


@dataclass
class Alignment:
    """Words and phones (71-label set) as intervals in seconds, plus how they were obtained."""

    words: list[Interval]
    phones: list[Interval]
    duration_s: float
    oov: list[str] = field(default_factory=list)  # transcript words the dictionary lacks
    substitutions: dict[str, str] = field(default_factory=dict)  # oov word -> what was aligned
    method: str = "whole"  # "whole" | "chunked"
    setting: dict = field(default_factory=dict)
    uniform_chunks: int = 0

    def report(self) -> dict:
        """JSON-ready summary."""
        return {"words": sum(1 for w in self.words if w[2]), "phones": sum(1 for p in self.phones
                                                                          if p[2] not in (SILENCE, PAUSE)),
                "duration_s": self.duration_s, "oov": self.oov, "substitutions": self.substitutions,
                "method": self.method, "setting": {k: v for k, v in self.setting.items()},
                "uniform_chunks": self.uniform_chunks}


def _decoder(**kw):
    """A pocketsphinx decoder on the shipped US English model (quiet)."""
    import pocketsphinx

    return pocketsphinx.Decoder(samprate=RATE_HZ, bestpath=False, loglevel="FATAL", **kw)


def prepare_words(tokens: list[str], decoder) -> tuple[list[tuple[str, str]], list[str], dict[str, str]]:
    """(original token, word to align) pairs; OOV words named; pronunciations added to the decoder."""
    out: list[tuple[str, str]] = []
    oov: list[str] = []
    subs: dict[str, str] = {}
    for tok in tokens:
        if is_annotation(tok):
            out.append((tok, NOISE))
            continue
        w = normalise_word(tok)
        if not w:
            continue
        if decoder.lookup_word(w):
            out.append((tok, w))
            continue
        if tok not in oov:
            oov.append(tok)
        alt = _substitute(w, decoder)
        subs[tok] = alt
        out.append((tok, alt))
    return out, oov, subs


def _substitute(w: str, decoder) -> str:
    """A dictionary stand-in for an OOV word: apostrophe variant, compound, or the spoken-noise filler."""
    for i in range(1, len(w)):
        cand = w[:i] + "'" + w[i:]
        if decoder.lookup_word(cand):
            return cand
    parts = [p for p in w.replace("-", " ").split() if p]
    if len(parts) > 1 and all(decoder.lookup_word(p) for p in parts):
        return _add_compound(w, parts, decoder)
    for i in range(2, len(w) - 1):
        a, b = w[:i], w[i:]
        if decoder.lookup_word(a) and decoder.lookup_word(b) and len(b) > 1:
            return _add_compound(w, [a, b], decoder)
    return SPOKEN_NOISE


def _add_compound(w: str, parts: list[str], decoder) -> str:
    """Add `w` to the decoder as the concatenation of its parts' pronunciations."""
    pron = " ".join(decoder.lookup_word(p) for p in parts)
    decoder.add_word(w, pron, True)
    return w


def _run(decoder, pcm: np.ndarray, words: list[str]) -> tuple[list, float] | None:
    """Two-pass pocketsphinx alignment; [(word, start_s, end_s, [(phone, start_s, end_s)])], score."""
    decoder.set_align_text(" ".join(words))
    data = pcm.tobytes()
    decoder.start_utt()
    decoder.process_raw(data, full_utt=True)
    decoder.end_utt()
    if decoder.hyp() is None:
        return None
    decoder.set_alignment()
    decoder.start_utt()
    decoder.process_raw(data, full_utt=True)
    decoder.end_utt()
    al = decoder.get_alignment()
    if al is None:
        return None
    out, score = [], 0.0
    for w in al.words():
        phones = []
        for p in w:
            phones.append((p.name, p.start / FRAMES_PER_S, (p.start + p.duration) / FRAMES_PER_S))
            score += p.score
        out.append((w.name, w.start / FRAMES_PER_S, (w.start + w.duration) / FRAMES_PER_S, phones))
    return out, score


def _best(pcm: np.ndarray, words: list[str], added: list[tuple[str, str]],
          deadline: float | None = None) -> tuple[list, dict] | None:
    """The first alignment that succeeds over the SETTINGS ladder (None when every setting fails)."""
    for setting in SETTINGS:
        _in_budget(deadline)
        d = _decoder(**setting)
        for w, pron in added:
            d.add_word(w, pron, True)
        try:
            r = _run(d, pcm, words)
        except RuntimeError:
            r = None
        if r is not None:
            return r[0], setting
    return None


def align(audio: np.ndarray, transcript: str, *, rate_hz: int = RATE_HZ, path: str | None = None) -> Alignment:
    """Force-align mono float audio (at 16 kHz) to a transcript; words and 71-label phones."""
    if rate_hz != RATE_HZ:
        raise InputError(f"alignment needs {RATE_HZ} Hz audio, got {rate_hz}", path=path, hint="resample first")
    tokens = transcript.split()
    if not tokens:
        raise InputError("the transcript is empty", path=path, hint="write the spoken words, one line")
    duration = len(audio) / rate_hz
    if len(tokens) > word_budget(duration):
        raise InputError(f"the transcript has {len(tokens)} words for {duration:.1f} s of audio (at most "
                         f"{word_budget(duration)}: {MAX_WORDS_PER_S:g} words per second)", path=path,
                         hint="check the transcript belongs to this audio, or align each utterance on its own")
    deadline = time.monotonic() + TIME_BUDGET_S + TIME_PER_AUDIO_S * duration
    probe = _decoder()
    pairs, oov, subs = prepare_words(tokens, probe)
    added = [(w, probe.lookup_word(w)) for _, w in pairs if w not in (NOISE, SPOKEN_NOISE)
             and w in {v for v in subs.values()} and "'" not in w]
    pcm = np.clip(np.round(np.asarray(audio, np.float64) * 32767), -32768, 32767).astype(np.int16)
    words = [w for _, w in pairs]
    res = _best(pcm, words, added, deadline)
    if res is not None:
        raw, setting = res
        method, uniform = "whole", 0
    else:
        raw, uniform = _chunked(pcm, words, added, deadline)
        setting, method = {}, "chunked"
    word_iv, phone_iv = _intervals(raw, [t for t, _ in pairs], duration)
    mapped, _ = map_intervals(phone_iv, word_iv, path=path)
    return Alignment(word_iv, mapped, duration, oov, subs, method, setting, uniform)


def _intervals(raw: list, originals: list[str], duration: float) -> tuple[list[Interval], list[Interval]]:
    """Word intervals labelled with the transcript's own tokens, and raw phone intervals."""
    words: list[Interval] = []
    phones: list[Interval] = []
    k = 0
    for name, s, e, ph in raw:
        if name.startswith("<") or name == "(NULL)":
            words.append((s, e, ""))
            phones.append((s, e, SILENCE))
            continue
        label = ""
        if name.startswith("[") and (k >= len(originals) or not is_annotation(originals[k])) \
                and name != SPOKEN_NOISE:
            phones.extend((ps_, pe, PAUSE) for _, ps_, pe in ph)
            words.append((s, e, ""))
            continue
        if k < len(originals):
            label = originals[k]
            k += 1
        words.append((s, e, label))
        if name.startswith("["):
            phones.append((s, e, PAUSE))
        else:
            phones.extend((ps_, pe, p) for p, ps_, pe in ph)
    end = min(duration, max((e for _, e, _ in phones), default=0.0))
    if phones and end < duration:
        phones.append((end, duration, SILENCE))
    return words, phones


def word_budget(duration_s: float) -> int:
    """The most transcript words an alignment of `duration_s` seconds of audio accepts."""
    return max(MIN_WORD_BUDGET, math.ceil(MAX_WORDS_PER_S * duration_s))


def _in_budget(deadline: float | None) -> None:
    """Stop an alignment that ran past its time budget (InputError)."""
    if deadline is not None and time.monotonic() > deadline:
        raise InputError("the alignment ran past its time budget; the transcript does not fit the audio",
                         hint="check the transcript belongs to this recording, or cut the audio into utterances")


def _chunked(pcm: np.ndarray, words: list[str], added: list[tuple[str, str]],
             deadline: float | None = None) -> tuple[list, int]:
    """Align chunks cut at long pauses, words shared out by letter count; returns (raw, uniform chunks)."""
    cuts = pause_cuts(pcm.astype(np.float64) / 32768.0)
    bounds = [0.0, *cuts, len(pcm) / RATE_HZ]
    spans = list(zip(bounds[:-1], bounds[1:], strict=True))
    weights = np.array([len(w) + 1 for w in words], float)
    share = np.cumsum(weights) / weights.sum()
    total = bounds[-1]
    raw: list = []
    uniform = 0
    start_word = 0
    for i, (a, b) in enumerate(spans):
        stop = len(words) if i == len(spans) - 1 else int(np.searchsorted(share, b / total, side="right"))
        chunk_words = words[start_word:stop]
        start_word = stop
        if not chunk_words:
            raw.append(("<sil>", a, b, [(SILENCE, a, b)]))
            continue
        seg = pcm[int(a * RATE_HZ):int(b * RATE_HZ)]
        res = _best(seg, chunk_words, added, deadline)
        if res is None:
            uniform += 1
            raw.extend(_uniform(chunk_words, a, b))
            continue
        for name, s, e, ph in res[0]:
            raw.append((name, s + a, e + a, [(p, ps_ + a, pe + a) for p, ps_, pe in ph]))
    return raw, uniform


def _uniform(words: list[str], a: float, b: float) -> list:
    """Evenly spread words (and their dictionary phones) over [a, b) when nothing else worked."""
    d = _decoder()
    prons = [(d.lookup_word(w) or "SIL").split() for w in words]
    n = sum(len(p) for p in prons)
    step = (b - a) / max(n, 1)
    t, out = a, []
    for w, pron in zip(words, prons, strict=True):
        ph = [(p, t + i * step, t + (i + 1) * step) for i, p in enumerate(pron)]
        out.append((w, t, t + len(pron) * step, ph))
        t += len(pron) * step
    return out


def pause_cuts(x: np.ndarray, min_pause_s: float = 0.25) -> list[float]:
    """Times (s) in the middle of pauses at least `min_pause_s` long, found from 10 ms frame energy."""
    hop = int(FRAME_S * RATE_HZ)
    n = len(x) // hop
    if n < 3:
        return []
    e = 10 * np.log10(np.mean(x[:n * hop].reshape(n, hop) ** 2, axis=1) + 1e-12)
    quiet = e < np.percentile(e, 10) + 0.35 * (np.percentile(e, 90) - np.percentile(e, 10))
    cuts, run = [], 0
    for i, q in enumerate(np.append(quiet, False)):
        if q:
            run += 1
            continue
        if run * FRAME_S >= min_pause_s and i - run > 0 and i < n:
            cuts.append((i - run / 2) * FRAME_S)
        run = 0
    return cuts


def align_file(audio_path: str | os.PathLike, transcript_path: str | os.PathLike) -> Alignment:
    """Align an audio file (any rate; multi-channel down-mixed) to a plain-text transcript file."""
    from learning.features.io import load_audio

    x = load_audio(audio_path)
    tpath = Path(transcript_path)
    if not tpath.is_file():
        raise InputError("transcript file not found", path=tpath, hint="a .lab/.txt file with the spoken words")
    text = tpath.read_text(encoding="utf-8", errors="replace")
    return align(x.samples, text, path=str(audio_path))


def write_alignment(al: Alignment, out: str | os.PathLike, fmt: str = "long") -> Path:
    """Save an alignment as a TextGrid with words and phones tiers."""
    from capture.textgrid import write_textgrid

    return write_textgrid(out, {"words": al.words, "phones": al.phones}, al.duration_s, fmt=fmt)
