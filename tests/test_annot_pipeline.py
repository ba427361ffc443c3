"""One-camera and two-camera rigs through the command line: new, import (audio from the video file), annotate
import, aam build from the project, track, export landmarks; corrected annotations survive re-tracking."""

from __future__ import annotations

import csv
import json
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
from annot_faces import truth, write_clip

from app.cli import main
from capture.project import Project
from tracking.markup import IBUG68, write_pts

N_FRAMES = 50
TRAIN = (0, 9, 18, 27, 36, 45)


def cli(capsys, *args: str) -> tuple[int, dict | None, str]:
    """Run headpose; (rc, parsed --json output or None, stderr)."""
    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    return rc, json.loads(out.out) if rc == 0 and "--json" in args else None, out.err


def write_labels(folder: Path, shapes: np.ndarray, frames=TRAIN) -> str:
    """One iBUG .pts per training frame named frame_NNNN.pts; returns their glob."""
    folder.mkdir(parents=True, exist_ok=True)
    for f in frames:
        write_pts(folder / f"frame_{f:04d}.pts", shapes[f])
    return str(folder / "frame_*.pts")


@pytest.fixture(scope="module")
def one_camera(tmp_path_factory):
    """A 25 fps one-camera project, imported, annotated from files, modelled and tracked (built once)."""
    root = tmp_path_factory.mktemp("onecam")
    shapes = truth(N_FRAMES)
    clip = root / "clip.mkv"
    audio = write_clip(clip, shapes, Fraction(25))
    p = root / "p"
    assert main(["new", str(p), "--fps", "25", "--subject", "S1=cam"]) == 0
    assert main(["import", str(p), "--take", "T01", "--camera", f"cam={clip}", "--audio", f"S1={clip}",
                 "--json"]) == 0
    assert main(["annotate", "import", str(p), "--take", "T01", "--camera", "cam",
                 "--landmarks", write_labels(root / "labels", shapes), "--json"]) == 0
    assert main(["aam", "build", str(p), "--camera", "cam", "--json"]) == 0
    assert main(["track", str(p), "--json"]) == 0
    return {"root": root, "project": p, "shapes": shapes, "clip": clip, "audio": audio}


def test_audio_from_the_video_file_is_on_the_take_clock(one_camera):
    project = Project.open(one_camera["project"])
    ref = project.take("T01").audio["S1"]
    assert ref.info["offset_s"] == 0.0 and ref.info["sync_confidence"] == 1.0 and ref.info["channels"] == 1
    x = project.store.array("/takes/T01/audio/S1")
    assert len(x) == pytest.approx(16000 * N_FRAMES / 25, abs=2)
    rms = lambda a, b: float(np.sqrt(np.mean(x[int(a * 16000):int(b * 16000)] ** 2)))  # noqa: E731
    assert rms(0.0, 0.48) < 1e-3 and rms(0.52, 1.9) == pytest.approx(0.5 / np.sqrt(2), rel=0.02)


def test_annotation_import_uses_the_last_integer_of_the_name(one_camera):
    from tracking.annotations import collect

    aset = collect(Project.open(one_camera["project"]), "cam")
    assert sorted(f for _, f in aset.items) == list(TRAIN) and set(aset.kinds) == {"manual"}
    order = [f for _, f in aset.items]
    assert np.allclose(aset.landmarks, one_camera["shapes"][order], atol=1e-3)


def test_one_camera_track_matches_the_drawn_truth_and_exports(one_camera, capsys, tmp_path):
    p, shapes = one_camera["project"], one_camera["shapes"]
    rc, out, _ = cli(capsys, "export", "landmarks", p, "--take", "T01", "--camera", "cam",
                     "--out", tmp_path / "lm.npz", "--json")
    assert rc == 0 and out["frames"] == N_FRAMES and out["points"] == 68
    d = np.load(tmp_path / "lm.npz")
    lm, status = d["landmarks_px"], d["status"]
    has = np.isfinite(lm).all((1, 2))
    assert has.mean() >= 0.9
    err = np.linalg.norm(lm - shapes, axis=-1).mean(-1) / IBUG68.interocular_px(shapes)
    assert np.nanmean(err[has]) < 0.04
    assert set(status[list(TRAIN)]) == {"annotated"} and np.isin(status, ["tracked", "uncertain",
                                                                           "annotated"])[has].all()
    assert d["time_s"][25] == pytest.approx(1.0)  # 25 fps
    rc, _, err_line = cli(capsys, "export", "landmarks", p, "--take", "T01", "--camera", "cam",
                          "--out", tmp_path / "lm.npz")
    assert rc == 1 and "--force" in err_line
    assert cli(capsys, "export", "landmarks", p, "--take", "T01", "--camera", "cam",
               "--out", tmp_path / "lm.csv")[0] == 0
    with open(tmp_path / "lm.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == N_FRAMES and rows[7]["status"] == status[7]
    assert float(rows[7]["x36"]) == pytest.approx(lm[7, 36, 0], abs=1e-3)
    assert float(rows[7]["y67"]) == pytest.approx(lm[7, 67, 1], abs=1e-3)


def test_one_camera_reconstruction_needs_tracks_and_features_follow_the_take(one_camera, capsys):
    """A one-camera subject takes the monocular path (issue 32): untracked, it has no confident frame to pose
    and says to track first, in one error line; the take's features follow its audio."""
    from app.jobs.corpus import take_audio, take_features

    rc, _, err = cli(capsys, "reconstruct", one_camera["project"])
    errors = [line for line in err.strip().splitlines() if line.startswith("headpose: error")]
    assert rc == 1 and len(errors) == 1 and "monocular pose" in errors[0] and "track the faces first" in errors[0]
    project = Project.open(one_camera["project"])
    feats = take_features(take_audio(project, "T01", "S1"), project.take("T01").frames, "thesis")
    assert all(len(v) == N_FRAMES for v in feats.values())
    energy = feats["energy"][:, 0]
    assert (energy[:10] == 0).all() and (energy[-10:] > 0.3).all()  # silence, then the tone from 0.5 s


def test_corrected_auto_annotation_survives_retracking_and_rebuilding(one_camera, capsys):
    from tracking.annotations import accept, annotate, collect, correct

    p, shapes = one_camera["project"], one_camera["shapes"]
    project = Project.open(p)
    annotate(project, "T01", "cam", 30, shapes[30] + 2.0, N_FRAMES, kind="auto")
    annotate(project, "T01", "cam", 40, shapes[40], N_FRAMES, kind="auto")
    correct(project, "T01", "cam", 30, shapes[30], N_FRAMES)
    accept(project, "T01", "cam", 40)
    project.close()
    assert cli(capsys, "aam", "build", p, "--camera", "cam", "--exclude-auto", "--json")[1]["images"] == 8
    assert cli(capsys, "track", p, "--json")[0] == 0
    project = Project.open(p)
    aset = collect(project, "cam")
    kinds = dict(zip([f for _, f in aset.items], aset.kinds))
    assert kinds[30] == "corrected" and kinds[40] == "accepted" and kinds[0] == "manual"
    g = "takes/T01/cam"
    from capture.store import STATUS
    assert project.store.array(f"{g}/status")[30] == STATUS["corrected"]
    assert np.allclose(project.store.array(f"{g}/landmarks")[30], shapes[30], atol=1e-3)
    annotate(project, "T01", "cam", 41, shapes[41], N_FRAMES, kind="auto")
    project.checkpoint()
    assert len(collect(project, "cam", exclude_auto=True).items) == 8
    assert len(collect(project, "cam").items) == 9


def test_two_camera_rig_runs_its_stages(tmp_path, capsys):
    shapes_a = truth(30)
    shapes_b = truth(30, centre=(80.0, 96.0))
    write_clip(tmp_path / "a.mkv", shapes_a, Fraction(30))
    write_clip(tmp_path / "b.mkv", shapes_b, Fraction(30))
    p = tmp_path / "p"
    assert cli(capsys, "new", p, "--fps", "30", "--subject", "S1=a,b", "--json")[1]["pairs"] == [["a", "b"]]
    rc, rep, _ = cli(capsys, "import", p, "--take", "T01", "--camera", f"a={tmp_path / 'a.mkv'}",
                     "--camera", f"b={tmp_path / 'b.mkv'}", "--audio", f"S1={tmp_path / 'b.mkv'}", "--json")
    assert rc == 0 and rep["audio_offsets_s"] == {"S1": 0.0}
    for cam, shapes in (("a", shapes_a), ("b", shapes_b)):
        glob = write_labels(tmp_path / cam, shapes, frames=(0, 6, 12, 18, 24, 29))
        assert cli(capsys, "annotate", "import", p, "--take", "T01", "--camera", cam, "--landmarks", glob,
                   "--json")[1]["imported"] == 6
        assert cli(capsys, "aam", "build", p, "--camera", cam, "--json")[1]["images"] == 6
    rc, out, _ = cli(capsys, "track", p, "--json")
    assert rc == 0 and sorted(s["camera"] for s in out["streams"]) == ["a", "b"]
    for cam, shapes in (("a", shapes_a), ("b", shapes_b)):
        cli(capsys, "export", "landmarks", p, "--take", "T01", "--camera", cam, "--out", tmp_path / f"{cam}.npz")
        lm = np.load(tmp_path / f"{cam}.npz")["landmarks_px"]
        has = np.isfinite(lm).all((1, 2))
        err = np.linalg.norm(lm - shapes, axis=-1).mean(-1) / IBUG68.interocular_px(shapes)
        assert has.mean() >= 0.9 and np.nanmean(err[has]) < 0.04
    rc, _, err = cli(capsys, "reconstruct", p)  # two views: it gets as far as asking for their calibration
    assert rc == 1 and "calibration" in err and "two calibrated views" not in err


def test_annotation_import_and_build_refuse_bad_input_in_one_line(one_camera, capsys, tmp_path):
    p, shapes = one_camera["project"], one_camera["shapes"]
    late = write_labels(tmp_path / "late", np.concatenate([shapes, shapes]), frames=(3, 60))
    rc, _, err = cli(capsys, "annotate", "import", p, "--take", "T01", "--camera", "cam", "--landmarks", late)
    assert rc == 1 and "frame 60 is outside take T01" in err and len(err.strip().splitlines()) == 1
    write_pts(tmp_path / "late" / "b_0003.pts", shapes[3])
    rc, _, err = cli(capsys, "annotate", "import", p, "--take", "T01", "--camera", "cam",
                     "--landmarks", tmp_path / "late" / "*_0003.pts")
    assert rc == 1 and "two landmark files name frame 3" in err
    rc, _, err = cli(capsys, "aam", "build", p, "--camera", "cam", "--take", "T09")
    assert rc == 1 and "0 annotated frames" in err
    rc, _, err = cli(capsys, "aam", "build", p)
    assert rc == 1 and "--camera" in err


def test_one_camera_corpus_has_speech_and_no_pose_and_training_says_why(one_camera, capsys, tmp_path):
    from app.jobs.corpus import ONE_CAMERA_NOTE

    table = tmp_path / "utts.csv"
    table.write_text("take,subject,start_s,end_s,transcript\nT01,S1,0.2,1.0,one\nT01,S1,1.0,1.9,two\n")
    p = one_camera["project"]
    assert cli(capsys, "utterances", "import", p, table, "--json")[0] == 0
    out = tmp_path / "c.h5"
    rc, rep, _ = cli(capsys, "corpus", "export", p, "--out", out, "--json")
    assert rc == 0 and rep["utterances"] == 2 and rep["pose"] is False and rep["notes"] == [ONE_CAMERA_NOTE]
    assert rep["frames"] == (25 - 5) + (48 - 25) and rep["feature_frames_match"] == 1.0  # in/out at 25 fps
    rc, st, _ = cli(capsys, "corpus", "info", out, "--json")
    assert st["fps"] == "25" and st["frames"] == rep["frames"] and st["provenance"]["no_pose"] == ONE_CAMERA_NOTE
    from learning.corpus_reader import Corpus

    with Corpus(out) as c:
        uid = next(iter(c.utterances))
        n = c.utterances[uid].frames
        assert c.array(uid, "logfbank").shape == (n, 40) and len(c.array(uid, "audio")) == n * 16000 // 25
    rc, _, err = cli(capsys, "train", out, "--model", "blstm", "--out", tmp_path / "run")
    assert rc == 1 and len(err.strip().splitlines()) == 1 and "no 'pose' stream" in err and "one camera" in err
