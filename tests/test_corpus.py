"""Corpus: reproducible held-out splits, export schema, scalers on train only, info statistics, job."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from app.jobs.base import JobContext
from geometry.errors import InputError
from learning.corpus import assign_splits, info
from learning.correlation import cca_table, pearson_table


def test_held_out_test_is_reproducible_and_disjoint():
    ids = [f"T{t:02d}-u{u:02d}" for t in range(12) for u in range(5)]
    a, b = assign_splits(ids, seed=3), assign_splits(list(reversed(ids)), seed=3)
    assert a == b
    test = {k for k, v in a.items() if v == "test"}
    assert len(test) == 6
    assert test.isdisjoint({k for k, v in a.items() if v != "test"})
    assert {k for k, v in a.items() if v == "val"} and len([v for v in a.values() if v == "val"]) == 5
    # the test draw does not depend on the validation fraction, and another seed draws another set
    c = assign_splits(ids, seed=3, val_fraction=0.3)
    assert {k for k, v in c.items() if v == "test"} == test
    assert {k for k, v in assign_splits(ids, seed=4).items() if v == "test"} != test
    # drawn across the corpus: the test ids are not one block of takes
    assert len({k[:3] for k in test}) >= 3


def test_pearson_and_cca_tables_recover_a_planted_relation():
    rng = np.random.default_rng(0)
    feats, rots, fb = [], [], []
    for _ in range(6):
        e = rng.normal(size=200)
        rot = np.stack([0.8 * e + 0.2 * rng.normal(size=200), -0.8 * e + 0.2 * rng.normal(size=200),
                        rng.normal(size=200)], 1)
        feats.append(e)
        rots.append(rot)
        fb.append(np.stack([e, rng.normal(size=200)], 1))
    t = pearson_table(feats, rots)
    assert t["nod"]["mean"] > 0.9 and t["yaw"]["mean"] < -0.9 and abs(t["roll"]["mean"]) < 0.3
    assert t["yaw"]["best"] > 0.9
    c = cca_table(fb, rots)
    assert c["mean"] > 0.9 and c["conc"] > 0.9


def _project(tmp_path, *, with_pose: bool = True, rig=None, frames: int = 600):
    """A two-subject project (the thesis rig unless `rig`): 2 takes of tones at the rig's rate, random pose,
    utterance table, TextGrids."""
    from capture.project import Project, Take
    from capture.rig import dyadic_rig
    from capture.store import write_array
    from capture.textgrid import write_textgrid
    from capture.utterances import write_table

    rig = rig or dyadic_rig()
    p = Project.create(tmp_path / "proj", rig, name="t")
    fps = float(rig.frame_rate)
    rows = []
    rng = np.random.default_rng(1)
    with p.store.transaction() as f:
        for ti in range(2):
            take = f"T{ti + 1:02d}"
            p.add_take(Take(take, frames=frames))
            n = int(np.ceil(frames / fps * 16000))
            t = np.arange(n) / 16000
            for si, s in enumerate(("A", "B")):
                env = (np.sin(2 * np.pi * (0.5 + si) * t) > 0).astype(float)
                x = 0.2 * env * np.sin(2 * np.pi * (120 + 40 * si) * t) + 0.003 * rng.normal(size=n)
                write_array(f, f"takes/{take}/audio/{s}", x.astype(np.float32), units="1", stage="ingest")
                if with_pose:
                    pose = rng.normal(size=(frames, 6)).astype(np.float32)
                    write_array(f, f"takes/{take}/{s}/pose", pose, units="deg,mm", stage="reconstruct")
                    write_array(f, f"takes/{take}/{s}/pca", rng.normal(size=(frames, 8)).astype(np.float32),
                                units="std", stage="reconstruct")
                    write_array(f, f"takes/{take}/{s}/shape3d", rng.normal(size=(frames, 5, 3)).astype(
                        np.float32), units="mm", stage="reconstruct")
                dur = frames / fps
                write_textgrid(p.root / "media" / "textgrids" / f"{take}_{s}.TextGrid",
                               {"words": [(0.5, 1.0, "hello")], "phones": [(0.5, 0.7, "HH"), (0.7, 1.0, "AH")]},
                               dur)
            for u in range(4):
                spk = "AB"[u % 2]
                rows.append({"id": f"{take}-u{u + 1:02d}", "take": take, "subject": spk, "role": "speaker",
                             "voice": spk, "start_frame": 20 + 140 * u, "end_frame": 150 + 140 * u,
                             "transcript": "hello", "excluded": u == 3 and ti == 1})
        write_table(f, rows)
    p.save_config()
    return p


def test_corpus_job_exports_the_common_schema(tmp_path):
    from app.jobs import corpus as job
    from learning.corpus_reader import Corpus

    p = _project(tmp_path)
    res = job.run(JobContext(), p, job.Settings.for_project(p, seed=5)).to_json()
    assert res["feature_frames_match"] == 1.0 and res["phones_mapped_fraction"] == 1.0
    assert res["utterances"] == 2 * 7  # 7 non-excluded speaker rows, each with one listener row
    with h5py.File(res["corpus"], "r") as f:
        assert f.attrs["schema_version"] == 1 and f.attrs["fps"] == "59.94" and f.attrs["audio_rate_hz"] == 16000
        assert len(f["phone_labels"]) == 71
        g = f["utterances"]["T01-u01-A-speaker"]
        n = g.attrs["end_frame"] - g.attrs["start_frame"]
        assert {k: g[k].shape for k in ("logfbank", "mfcc", "energy", "f0", "phones", "pose", "pca")} == {
            "logfbank": (n, 40), "mfcc": (n, 40), "energy": (n, 1), "f0": (n, 2), "phones": (n, 71),
            "pose": (n, 6), "pca": (n, 8)}
        assert g["phones"].dtype == np.uint8 and (g["phones"][()].sum(1) == 1).all()
        lst = f["utterances"]["T01-u01-B-listener"]
        assert lst.attrs["voice"] == "A" and lst.attrs["split"] == g.attrs["split"]
        np.testing.assert_array_equal(lst["logfbank"][()], g["logfbank"][()])  # the speaker's voice
        train = [u.decode() for u in f["splits"]["train"][()]]
        pose = np.concatenate([f["utterances"][u]["pose"][()] for u in train])
        np.testing.assert_allclose(f["scalers"]["pose"]["mean"][()], pose.mean(0), atol=1e-5)
        splits = {s: {u.decode() for u in f["splits"][s][()]} for s in ("train", "val", "test")}
        assert splits["test"] and splits["test"].isdisjoint(splits["train"] | splits["val"])
    with Corpus(res["corpus"]) as c:  # the training side's reader accepts it
        assert c.width("phones") == 71 and len(c.split("train")) == len(train)
    st = info(res["corpus"])
    assert st["utterances"] == 14 and set(st["groups"]["train/A/speaker"]["pose"]) == {
        "nod", "yaw", "roll", "tx", "ty", "tz"}
    again = job.run(JobContext(), p, job.Settings.for_project(p, seed=5, out=str(tmp_path / "again.h5"))).to_json()
    with h5py.File(res["corpus"], "r") as f1, h5py.File(again["corpus"], "r") as f2:
        assert list(f1["splits"]["test"][()]) == list(f2["splits"]["test"][()])


def test_corpus_without_reconstruction_exports_speech_and_says_what_to_run(tmp_path):
    from app.jobs import corpus as job
    from capture.store import write_array

    p = _project(tmp_path, with_pose=False)
    res = job.run(JobContext(), p).to_json()
    assert res["pose"] is False and res["notes"] == [job.NOT_RECONSTRUCTED_NOTE] and res["utterances"] == 14
    with h5py.File(res["corpus"], "r") as f:
        g = f["utterances"]["T01-u01-A-speaker"]
        assert "logfbank" in g and "pose" not in g and "pca" not in g
    with p.store.transaction() as f:  # one take/subject reconstructed and not the others: refused, never mixed
        write_array(f, "takes/T01/A/pose", np.zeros((600, 6), np.float32), units="deg,mm", stage="reconstruct")
        write_array(f, "takes/T01/A/pca", np.zeros((600, 8), np.float32), units="std", stage="reconstruct")
    with pytest.raises(InputError, match="run headpose reconstruct first"):
        job.run(JobContext(), p)


def test_corpus_cli_export_info_correlate(tmp_path, capsys):
    import json

    from app.cli import main

    p = _project(tmp_path)
    out = tmp_path / "c.h5"
    assert main(["corpus", "export", str(p.root), "--out", str(out), "--seed", "2", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["utterances"] == 14 and rep["feature_frames_match"] == 1.0
    assert main(["corpus", "info", str(out), "--json"]) == 0
    st = json.loads(capsys.readouterr().out)
    assert st["seed"] == 2 and sum(st["splits"].values()) == 14
    assert main(["corpus", "correlate", str(out), "--json", "--permutations", "5"]) == 0
    cor = json.loads(capsys.readouterr().out)
    energy = [r for r in cor["rows"] if r["feature"] == "energy"]
    assert {r["speakers"] for r in energy} == {"A", "B", "A+B"}
    assert {r["axis"] for r in energy} == {"nod", "yaw", "roll"}


def test_take_audio_is_on_the_take_clock(small_project):
    """A lavalier file that starts before the take (ingest offset_s < 0) is cut, so features align with pose."""
    from app.jobs.corpus import on_take_clock, take_audio

    x = np.arange(10.0)
    assert np.array_equal(on_take_clock(x, -0.25, 4), x[1:])          # 0.25 s lead-in cut
    assert np.array_equal(on_take_clock(x, 0.5, 4), np.r_[0, 0, x])   # starts 0.5 s late: padded
    raw = take_audio(small_project, "T01", "A")
    onset = int(np.flatnonzero(np.abs(raw) > 0.05)[0])                         # the burst starts at 0.5 s
    ref = small_project.config.takes["T01"].audio["A"]
    ref.info["offset_s"] = -0.2                                               # file began 0.2 s before the take
    shifted = take_audio(small_project, "T01", "A")
    assert int(np.flatnonzero(np.abs(shifted) > 0.05)[0]) == onset - 3200     # 0.2 s at 16 kHz earlier
    assert abs(onset - 8000) <= 16
