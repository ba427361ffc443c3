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


def test_features_at_25_fps_give_one_frame_per_video_frame(tmp_path, capsys):
    wav = tmp_path / "long.wav"
    t = np.arange(int(26.7 * 16000)) / 16000
    sf.write(wav, 0.3 * np.sin(2 * np.pi * 150 * t) * (1 + np.sin(2 * np.pi * 2 * t)) / 2, 16000)
    out = tmp_path / "f.npy"
    assert main(["features", str(wav), "--fps", "25", "--out", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["frames"] == 668 == len(np.load(out))  # ceil(26.7 s x 25)
    assert rep["fps"] == "25" and rep["fps_exact"] == "25/1" and rep["window_samples"] == 1280
    assert main(["features", str(wav), "--fps", "29.97", "--out", str(out), "--json", "--force"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["fps_exact"] == "30000/1001" and rep["frames"] == int(np.ceil(26.7 * 30000 / 1001))


@pytest.mark.parametrize("argv, needle", [(["--fps", "26"], "frame rate '26' is not supported"),
                                           (["--frames", "1e11"], "--frames 1e11"),
                                           (["--frames", "ten"], "--frames ten")])
def test_features_refuses_bad_rate_and_frame_count_in_one_line(tmp_path, capsys, argv, needle):
    wav = tmp_path / "a.wav"
    sf.write(wav, 0.3 * np.sin(2 * np.pi * 150 * np.arange(16000) / 16000), 16000)
    assert main(["features", str(wav), "--out", str(tmp_path / "f.npy"), *argv]) == 1
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err and len(err.strip().splitlines()) <= 2
