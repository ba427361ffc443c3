"""`headpose animate`: a pose sequence rendered as the point model, decoded back and measured."""

from __future__ import annotations

import av
import numpy as np
import pytest
from scipy.stats import spearmanr

from app.cli import main
from capture.media import write_wav


def _decode(path):
    """(frames as grey arrays, whether an audio stream exists, its decoded duration in s)."""
    with av.open(str(path)) as c:
        has_audio = bool(c.streams.audio)
        frames = [f.to_ndarray(format="gray") for f in c.decode(video=0)]
    dur = 0.0
    if has_audio:
        with av.open(str(path)) as c:
            a = c.streams.audio[0]
            dur = sum(f.samples for f in c.decode(audio=0)) / a.sample_rate
    return frames, has_audio, dur


def _face_box_fraction(img: np.ndarray) -> float:
    """Height of the drawn face (pixels darker than the background) over the frame height."""
    rows = np.nonzero((img[40:-30] < 235).any(axis=1))[0]   # skip the title and the time caption
    return 0.0 if rows.size == 0 else (rows.max() - rows.min() + 1) / img.shape[0]


def test_animate_a_prediction_shows_a_moving_face_with_audio(tmp_path):
    fps, n = 25.0, 75
    t = np.arange(n) / fps
    yaw = 25 * np.sin(2 * np.pi * 0.5 * t)
    rot = np.column_stack([4 * np.sin(2 * np.pi * t), yaw, np.zeros(n)])
    np.savez(tmp_path / "pred.npz", rotation_deg=rot, fps=fps)
    sr = 16000
    write_wav(tmp_path / "a.wav", 0.3 * np.sin(2 * np.pi * 200 * np.arange(int(n / fps * sr)) / sr), sr)
    out = tmp_path / "clip.mp4"
    assert main(["animate", str(tmp_path / "pred.npz"), "--audio", str(tmp_path / "a.wav"),
                 "--out", str(out)]) == 0
    frames, has_audio, dur = _decode(out)
    assert len(frames) == n and has_audio
    assert dur == pytest.approx(n / fps, abs=0.08)
    fill = np.array([_face_box_fraction(f) for f in frames])
    assert fill.min() >= 0.2                                     # a face, not a dot
    diff = np.array([np.abs(f.astype(int) - frames[0].astype(int)).mean() for f in frames])
    rho = spearmanr(diff, np.abs(yaw - yaw[0])).statistic
    assert rho > 0.8                                             # the picture follows the head's turn
    assert main(["animate", str(tmp_path / "pred.npz"), "--out", str(out)]) == 1   # no silent overwrite


def test_animate_refuses_bad_motion_with_one_line(tmp_path, capsys):
    np.savez(tmp_path / "bad.npz", rotation_deg=np.full((10, 3), np.nan), fps=25.0)
    assert main(["animate", str(tmp_path / "bad.npz"), "--out", str(tmp_path / "x.mp4")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "NaN" in err[0] and not (tmp_path / "x.mp4").exists()
    np.savez(tmp_path / "nofps.npz", rotation_deg=np.zeros((10, 3)))
    assert main(["animate", str(tmp_path / "nofps.npz"), "--out", str(tmp_path / "x.mp4")]) == 1
    assert "--fps" in capsys.readouterr().err
