"""A 25 fps project end to end says 25: corpus, training run, evaluation, predictions, animation, BVH/CSV/C3D;
sequence files are scored at the rate they state."""

from __future__ import annotations

import csv
import json
from fractions import Fraction

import h5py
import numpy as np
import pytest

torch = pytest.importorskip("torch")
from test_corpus import _project  # noqa: E402  (the corpus tests' hand-built project, at any rig's rate)

from app.cli import main  # noqa: E402
from app.jobs.base import JobContext  # noqa: E402
from capture.rig import custom_rig  # noqa: E402


@pytest.fixture(scope="module")
def project25(tmp_path_factory):
    """A two-subject, two-cameras-each project on a 25 fps clock, its corpus and a tiny trained run."""
    from app.jobs import corpus as job
    from learning.train import make_config, train

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("rate25")
    p = _project(root, rig=custom_rig({"A": ["a1", "a2"], "B": ["b1", "b2"]}, fps="25"))
    res = job.run(JobContext(), p, job.Settings.for_project(p, seed=1)).to_json()
    cfg = make_config(res["corpus"], "blstm", epochs=1, hidden=[8], window=29, max_windows=64, threads=1,
                      batch_size=32, subject="all")
    train(cfg, root / "run")
    return {"project": p, "corpus": res["corpus"], "report": res, "run": root / "run", "root": root}


def test_corpus_is_framed_at_25(project25):
    rep = project25["report"]
    assert rep["feature_frames_match"] == 1.0 and rep["pose"] is True
    with h5py.File(project25["corpus"], "r") as f:
        assert f.attrs["fps"] == "25"
        for g in f["utterances"].values():
            n = int(g.attrs["end_frame"] - g.attrs["start_frame"])
            assert g["logfbank"].shape[0] == g["pose"].shape[0] == n
            assert len(g["audio"]) == n * 16000 // 25          # 640 samples a frame, not 267


def test_training_and_evaluation_say_25(project25, capsys):
    run = project25["run"]
    assert json.loads((run / "config.json").read_text())["fps"] == "25"
    assert json.loads((run / "summary.json").read_text())["fps"] == "25"
    assert main(["evaluate", str(run), "--corpus", str(project25["corpus"]), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["fps"] == 25.0 and out["utterances"]


def test_predictions_and_their_animation_run_at_25(project25, capsys):
    from capture.media import VideoReader

    pred = project25["root"] / "pred.npz"
    assert main(["predict", str(project25["run"]), str(project25["corpus"]), "--out", str(pred), "--json"]) == 0
    capsys.readouterr()
    z = np.load(pred)
    assert str(z["fps"]) == "25/1"
    uid = str(z["uids"][0])
    mp4 = project25["root"] / "a.mp4"
    assert main(["animate", str(pred), "--utterance", uid, "--out", str(mp4)]) == 0
    with VideoReader(mp4) as v:
        assert v.fps == Fraction(25) and len(v) == len(z[f"pred:{uid}"])


def test_bvh_csv_c3d_carry_25(project25):
    import c3d

    from capture.motion_export import export_project, read_bvh_motion

    files = {p.name: p for p in export_project(project25["project"], ["bvh", "csv", "c3d"], takes=["T01"])}
    text = files["T01_A_pose.bvh"].read_text()
    assert "Frame Time: 0.04000000" in text
    pose, fps = read_bvh_motion(files["T01_A_pose.bvh"])
    assert fps == pytest.approx(25.0) and len(pose) == 600
    with open(files["T01_A_pose.csv"], newline="") as fh:
        rows = list(csv.reader(fh))
    assert float(rows[2][1]) - float(rows[1][1]) == pytest.approx(0.04)
    with open(files["T01_A_points.c3d"], "rb") as fh:
        assert c3d.Reader(fh).header.frame_rate == pytest.approx(25.0)


def _seq(path, rot, fps=None):
    """One utterance's rotation as an .npz, optionally stating its frame rate."""
    np.savez(path, rotation=rot, **({} if fps is None else {"fps": np.array(fps)}))
    return str(path)


def test_sequence_files_are_scored_at_their_own_rate(tmp_path, capsys):
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.normal(size=(200, 3)), axis=0)
    q = t + rng.normal(scale=2.0, size=t.shape)
    args = ["evaluate", "--truth", _seq(tmp_path / "t.npz", t, "25"), "--pred", _seq(tmp_path / "p.npz", q, "25"),
            "--json"]
    assert main(args) == 0
    assert json.loads(capsys.readouterr().out)["fps"] == 25.0
    assert main(["evaluate", "--truth", _seq(tmp_path / "t2.npz", t), "--pred", _seq(tmp_path / "p2.npz", q),
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["fps"] == pytest.approx(60000 / 1001)  # stated nowhere: thesis rate
    for bad, words in ((["--fps", "30"], "disagree"), (["--fps", "26"], "not supported")):
        assert main([*args, *bad]) == 1
        err = capsys.readouterr().err
        assert words in err and len(err.strip().splitlines()) == 1
