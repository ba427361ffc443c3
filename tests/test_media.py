"""Media: frame-accurate seeking equals sequential decoding; audio reaches 16 kHz correctly."""

from __future__ import annotations

from fractions import Fraction

import numpy as np
import pytest
from conftest import counter_frame

from capture.media import VideoReader, read_audio, resample, write_video, write_wav
from geometry.errors import InputError

RATE = Fraction(60000, 1001)


@pytest.mark.parametrize("codec, ext", [("ffv1", "mkv"), ("h264", "mp4"), ("mjpeg", "avi")])
def test_random_seeks_match_sequential_read(tmp_path, codec, ext):
    path = tmp_path / f"v.{ext}"
    rng = np.random.default_rng(1)
    frames = [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8) for _ in range(40)]
    frames = [counter_frame(i, 48, 64) ^ (f & 15) for i, f in enumerate(frames * 5)]  # 200 frames, GOPs
    write_video(path, frames, RATE, codec=codec, start_timecode="01:00:00;04")
    sequential = [f.copy() for f in VideoReader(path)]
    assert len(sequential) == 200
    if codec == "ffv1":
        assert all(np.array_equal(a, b) for a, b in zip(sequential, frames))  # lossless
    reader = VideoReader(path)
    assert reader.fps == RATE and reader.size == (64, 48) and reader.start_timecode == "01:00:00;04"
    for i in rng.integers(0, 200, 200):
        assert np.array_equal(reader.frame(int(i)), sequential[int(i)]), f"frame {i} differs after a seek"


def test_missing_and_garbage_video(tmp_path):
    with pytest.raises(InputError, match="not found"):
        VideoReader(tmp_path / "nope.mp4")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"\x00" * 5000)
    with pytest.raises(InputError, match="not a readable video"):
        VideoReader(bad)


def test_44k1_audio_is_resampled_to_16k_preserving_a_tone(tmp_path):
    sr = 44100
    t = np.arange(sr) / sr
    write_wav(tmp_path / "a.wav", 0.5 * np.sin(2 * np.pi * 1000 * t), sr)
    y, rate = read_audio(tmp_path / "a.wav")
    assert rate == 16000 and len(y) == 16000
    spectrum = np.abs(np.fft.rfft(y * np.hanning(len(y))))
    assert np.argmax(spectrum) == 1000  # 1 Hz bins: the tone stays at 1 kHz
    np.testing.assert_allclose(np.sqrt(np.mean(y[1000:-1000] ** 2)), 0.5 / np.sqrt(2), rtol=0.01)


def test_stereo_needs_a_channel_or_mixdown(tmp_path):
    write_wav(tmp_path / "s.wav", np.zeros((1600, 2)) + [0.1, -0.3], 16000)
    with pytest.raises(InputError, match="2 channels"):
        read_audio(tmp_path / "s.wav")
    y, _ = read_audio(tmp_path / "s.wav", channel=1)
    assert np.allclose(y, -0.3, atol=1e-4)
    y, _ = read_audio(tmp_path / "s.wav", mixdown=True)
    assert np.allclose(y, -0.1, atol=1e-4)


def test_empty_audio_is_refused(tmp_path):
    write_wav(tmp_path / "e.wav", np.zeros(0), 16000)
    with pytest.raises(InputError, match="empty"):
        read_audio(tmp_path / "e.wav")


def test_resample_identity_and_ratio():
    x = np.random.default_rng(0).normal(size=4410).astype(np.float32)
    assert resample(x, 16000, 16000) is not None and len(resample(x, 44100, 16000)) == 1600
