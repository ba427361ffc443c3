"""Generic 68-point landmarks (dlib, optional extra) against careful manual labels, frame suggestions by
appearance, and the real GRID clip from `headpose new` to `export landmarks` without the GUI."""

from __future__ import annotations

import glob
import json

import numpy as np
import pytest

from app.cli import main
from tracking import generic_landmarks as gl
from tracking.markup import IBUG68, read_pts
from tracking.suggest import appearance_frames

needs_dlib = pytest.mark.skipif(not gl.available(), reason="the [landmarks] extra (dlib-bin) is not installed")


def test_appearance_frames_take_one_frame_per_cluster():
    rng = np.random.default_rng(0)
    centres = rng.normal(0, 10, (3, 40))
    members = np.repeat(np.arange(3), [30, 5, 12])
    x = centres[members] + rng.normal(0, 0.3, (len(members), 40))
    chosen = appearance_frames(x, 3, seed=1)
    assert sorted(members[chosen]) == [0, 1, 2]


def test_without_the_extra_the_command_says_what_to_install(monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(gl.importlib.util, "find_spec", lambda name: None)
    assert not gl.available()
    (tmp_path / "a.png").write_bytes(b"")
    rc = main(["landmarks", "detect", "--images", str(tmp_path / "*.png"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 1 and "headpose-workstation[landmarks]" in err and len(err.strip().splitlines()) == 1


@needs_dlib
def test_detect_on_manually_labelled_afw_faces(shared_data, tmp_path, capsys):
    folder = shared_data / "faces" / "300w-afw"
    names = sorted(glob.glob(str(folder / "*.jpg")))[::17][:20]  # 20 faces spread over the set
    sub = tmp_path / "in"
    sub.mkdir()
    for n in names:
        for ext in (".jpg", ".pts"):
            (sub / (n.rsplit("/", 1)[1][:-4] + ext)).symlink_to(n[:-4] + ext)
    rc = main(["landmarks", "detect", "--images", str(sub / "*.jpg"), "--out", str(tmp_path / "out"),
               "--score", str(sub / "*.pts"), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and out["images"] == 20 and len(out["written"]) + len(out["no_face"]) == 20
    assert out["score"]["detected"] >= 16 and out["score"]["nme_mean"] <= 0.05
    # independent check of one written file against its manual truth
    first = out["written"][0]
    stem = first.rsplit("/", 1)[1][:-4]
    truth, found = read_pts(sub / f"{stem}.pts"), read_pts(first)
    err = np.linalg.norm(found - truth, axis=1).mean() / IBUG68.interocular_px(truth)
    assert err < 0.15


@needs_dlib
def test_grid_clip_end_to_end_from_the_command_line(shared_data, tmp_path, capsys, monkeypatch):
    import tracking.suggest
    from capture.media import VideoReader

    pick = tracking.suggest.appearance_frames

    def with_the_last(looks, n, seed=0):
        """The proposals, the clip's last sampled frame forced among them (its seek once failed)."""
        out = list(pick(looks, n, seed))
        return out if len(looks) - 1 in out else out[:-1] + [len(looks) - 1]
    monkeypatch.setattr(tracking.suggest, "appearance_frames", with_the_last)

    clip = shared_data / "video" / "grid" / "sbwe5n.mpg"
    p = str(tmp_path / "p")
    steps = [["new", p, "--fps", "25", "--subject", "S1=cam"],
             ["import", p, "--take", "T01", "--camera", f"cam={clip}", "--audio", f"S1={clip}"],
             ["annotate", "auto", p, "--take", "T01", "--camera", "cam", "--frames", "8", "--samples", "25"],
             ["aam", "build", p, "--camera", "cam"], ["track", p],
             ["export", "landmarks", p, "--take", "T01", "--camera", "cam", "--out", str(tmp_path / "lm.npz")]]
    outs = []
    for s in steps:
        assert main([*s, "--json"]) == 0, s
        outs.append(json.loads(capsys.readouterr().out))
    assert outs[1]["audio_offsets_s"] == {"S1": 0.0} and len(outs[2]["frames"]) == 8
    assert max(outs[2]["frames"]) == 74  # the last frame of the 75 was proposed, built from and tracked
    d = np.load(tmp_path / "lm.npz")
    lm = d["landmarks_px"]
    marker = gl.GenericLandmarker()
    with VideoReader(clip) as r:
        ref = [marker.landmarks(img) for img in r]
    face = np.array([x is not None for x in ref])
    ref_arr = np.stack([x if x is not None else np.full((68, 2), np.nan) for x in ref])
    shape = np.isfinite(lm).all((1, 2))
    assert face.sum() >= 70 and (shape & face).sum() >= 0.9 * face.sum()
    both = shape & face
    err = np.linalg.norm(lm[both] - ref_arr[both], axis=-1).mean(-1) / IBUG68.interocular_px(ref_arr[both])
    assert err.mean() <= 0.04
