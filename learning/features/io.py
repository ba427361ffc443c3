"""Audio in for feature extraction: WAV/FLAC/MP3 or a container's audio track (PyAV), any rate resampled
to 16 kHz (polyphase), several channels down-mixed with a message, empty or silent files refused with the
file named."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import soundfile as sf

from geometry.errors import InputError
from learning.features.audio import SAMPLE_RATE_HZ, check_signal


@dataclass
class LoadedAudio:
    """Mono float32 samples at `rate_hz`, what the file was, and notes for the user."""

    samples: np.ndarray
    rate_hz: int
    source_rate_hz: int
    channels: int
    messages: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        """Length in seconds."""
        return len(self.samples) / self.rate_hz


def _read_any(path: Path) -> tuple[np.ndarray, int]:
    """Samples x channels float32 and rate: soundfile (WAV/FLAC/MP3/OGG), else a container's first audio track."""
    from capture.media import extract_audio

    try:
        data, rate = sf.read(str(path), dtype="float32", always_2d=True)
        return data, int(rate)
    except Exception as e:  # noqa: BLE001 - libsndfile raises several types
        first = str(e)[:100]
    try:
        return extract_audio(path)
    except InputError as e:
        if "no audio stream" in str(e):
            raise
        raise InputError(f"not a readable audio file ({first})", path=path,
                         hint="use a WAV, FLAC or MP3 file, or a video with an audio track") from None


def load_audio(path: str | os.PathLike, rate_hz: int = SAMPLE_RATE_HZ, *, mixdown: bool = True) -> LoadedAudio:
    """Read a WAV/FLAC/MP3 file or a video's audio track (or headerless .raw 16 kHz int16) as mono float32."""
    from capture.media import resample

    path = Path(path)
    if not path.is_file():
        raise InputError("audio file not found", path=path, hint="check the path")
    if path.suffix.lower() in (".raw", ".pcm"):
        data = np.fromfile(path, dtype="<i2").astype(np.float32)[:, None] / 32768.0
        rate = SAMPLE_RATE_HZ
    else:
        data, rate = _read_any(path)
    messages = []
    channels = data.shape[1]
    if channels > 1:
        if not mixdown:
            raise InputError(f"the audio has {channels} channels; one (mono) is expected", path=path,
                             hint="down-mix it or pick the lavalier channel")
        messages.append(f"{path.name}: {channels} channels down-mixed to mono (mean of channels)")
        x = data.mean(axis=1)
    else:
        x = data[:, 0] if len(data) else np.zeros(0, np.float32)
    check_signal(x, str(path))
    if int(rate) != rate_hz:
        messages.append(f"{path.name}: resampled from {int(rate)} Hz to {rate_hz} Hz (polyphase)")
        x = resample(x, int(rate), rate_hz)
    return LoadedAudio(np.asarray(x, np.float32), rate_hz, int(rate), channels, messages)
