"""CLI: headpose features / align / corpus info, through app.cli.main in-process."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from app.cli import main

PS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "speech" / "pocketsphinx-testdata"


def test_features_command_resamples_stereo_44k_and_counts_video_frames(tmp_path, capsys):
    t = np.arange(44100 * 2) / 44100
    x = 0.3 * np.sin(2 * np.pi * 150 * t)
    wav = tmp_path / "st.wav"
    sf.write(wav, np.stack([x, 0.5 * x], 1), 44100)
    out = tmp_path / "f.npy"
    assert main(["features", str(wav), "--kind", "logfbank", "--out", str(out), "--json"]) == 0
    cap = capsys.readouterr()
    rep = json.loads(cap.out)
    assert rep["frames"] == int(np.ceil(2 * 60000 / 1001)) == np.load(out).shape[0] and rep["dims"] == 40
    assert rep["fps"] == "59.94" and rep["realtime_factor"] > 0
    assert "down-mixed" in cap.err and "resampled" in cap.err


def test_features_command_refuses_silence(tmp_path, capsys):
    wav = tmp_path / "quiet.wav"
    sf.write(wav, np.zeros(16000), 16000)
    assert main(["features", str(wav), "--kind", "f0", "--out", str(tmp_path / "f.npy")]) == 1
    assert "quiet.wav" in capsys.readouterr().err


@pytest.mark.skipif(not PS.is_dir(), reason="../shared/data absent")
def test_align_command_names_oov_word_and_writes_textgrid(tmp_path, capsys):
    from capture.textgrid import read_textgrid

    base = PS / "sense_and_sensibility_01_austen_64kb-0880"
    lab = tmp_path / "t.txt"
    lab.write_text(base.with_suffix(".txt").read_text().strip() + " flurbogastic\n")
    out = tmp_path / "a.TextGrid"
    assert main(["align", str(base.with_suffix(".wav")), str(lab), "--out", str(out), "--json"]) == 0
    cap = capsys.readouterr()
    assert "flurbogastic" in cap.err and json.loads(cap.out)["oov"] == ["flurbogastic"]
    tg = read_textgrid(out)
    assert [w[2] for w in tg.words if w[2]][:3] == ["he", "was", "not"]
