"""`headpose study build --corpus --run`: clips of one utterance differ only in motion; the manifest stays private;
counts are bounded."""

from __future__ import annotations

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")
from test_train_fixture import make_corpus  # noqa: E402

from app.cli import main  # noqa: E402
from app.jobs.study import load_manifest, probe_clip  # noqa: E402


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from learning.train import make_config, train

    torch.set_num_threads(1)
    d = tmp_path_factory.mktemp("run")
    corpus = make_corpus(d / "corpus.h5", n_utts=18, seed=1)
    cfg = make_config(corpus, "blstm", epochs=1, hidden=[8], window=29, max_windows=64, threads=1, batch_size=32)
    train(cfg, d / "blstm")
    return d / "blstm", corpus


def test_build_renders_pairs_that_differ_only_in_motion(tiny_run, tmp_path, capsys):
    run_dir, corpus = tiny_run
    out = tmp_path / "study"
    assert main(["study", "build", "--corpus", str(corpus), "--run", str(run_dir), "--run", str(run_dir),
                 "--split", "train", "--clips", "2", "--seconds", "0.5", "--size", "48x56", "--seed", "3",
                 "--out", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["conditions"] == {"real": 2, "blstm": 2, "blstm-2": 2}
    m = load_manifest(out)
    assert m["practice"] and m["practice"]["utterance"] not in info["utterances"]
    by_utt: dict[str, list] = {}
    for c in m["clips"]:
        assert (out / c["file"]).is_file() and c["file"] == f"clips/{c['id']}.mp4"
        assert c["condition"] not in c["id"] and c["utterance"] not in c["id"]
        p = probe_clip(out / c["file"])
        assert p["video_codec"] == "h264" and p["audio_codec"] == "aac" and p["width"] == 48
        assert p["frames"] == c["frames"] == round(0.5 * 60000 / 1001)
        by_utt.setdefault(c["utterance"], []).append((c, p))
    for clips in by_utt.values():
        assert len({(p["frames"], p["width"], p["height"], p["audio_sha256"]) for _, p in clips}) == 1
        sha = {c["condition"]: c["sha256"] for c, _ in clips}
        assert sha["real"] != sha["blstm"]                               # the motion differs ...
        assert sha["blstm"] == sha["blstm-2"]                            # ... and only the motion
    from learning.corpus_reader import Corpus

    with Corpus(corpus) as c:
        assert {x["speaker"] for x in m["clips"]} <= set(c.subjects())
    # the same folder again is refused (a study is never overwritten)
    assert main(["study", "build", "--corpus", str(corpus), "--run", str(run_dir), "--out", str(out)]) == 1
    assert "not empty" in capsys.readouterr().err


@pytest.mark.parametrize("args", [["--clips", "0"], ["--clips", "1000000"], ["--seconds", "0"],
                                  ["--seconds", "1e9"], ["--replays", "999"]])
def test_build_counts_are_bounded(args, tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["study", "build", "--corpus", "c.h5", "--run", "r", "--out", str(tmp_path / "s"), *args])
    assert e.value.code == 2
    assert not (tmp_path / "s").exists()


def test_repeats_of_a_manifest_are_bounded(tmp_path):
    for name in ("r.mp4", "f.mp4"):
        (tmp_path / name).write_bytes(b"x")
    with pytest.raises(SystemExit) as e:
        main(["study", "build", "--real", str(tmp_path / "r.mp4"), "--fake", str(tmp_path / "f.mp4"),
              "--repeats", "1000000000", "--out", str(tmp_path / "s.json")])
    assert e.value.code == 2 and not (tmp_path / "s.json").exists()


def test_few_utterances_give_several_non_overlapping_windows(tiny_run, tmp_path, capsys):
    from app.jobs.study import Settings, collect
    from learning.corpus_reader import Corpus
    from learning.predict import load_run
    from learning.train import data_filter

    run_dir, corpus = tiny_run
    with Corpus(corpus) as c:
        role, subject = data_filter(dict(load_run(run_dir).config), c)
        lengths = {u: c.utterances[u].frames for u in c.select("test", role=role, subject=subject)}
        pose = {u: c.array(u, "pose") for u in lengths}
        audio = {u: c.array(u, "audio").reshape(-1) for u in lengths}
    n = round(0.5 * 60000 / 1001)
    clips = len(lengths) + 2                                       # more clips than utterances: windows needed
    assert sum(f // n for f in lengths.values()) >= clips
    utts, _, _ = collect(Settings(str(corpus), [str(run_dir)], str(tmp_path / "x"), clips=clips, seconds=0.5,
                                  seed=5))
    assert len(utts) == clips and all(w.uid in lengths for w in utts)
    per = {u: sorted(w.start_frame for w in utts if w.uid == u) for u in lengths}
    assert max(len(s) for s in per.values()) >= 2 and max(map(len, per.values())) - min(map(len, per.values())) <= 1
    for u, starts in per.items():
        assert all(b - a >= n for a, b in zip(starts, starts[1:])) and starts[-1] + n <= lengths[u]
    for w in utts:                                                 # truth and audio are the window's own samples
        np.testing.assert_allclose(w.motions["real"][:, :3], pose[w.uid][w.start_frame:w.start_frame + n, :3],
                                   atol=1e-4)
        a0 = round(w.start_frame * 1001 / 60000 * 16000)
        np.testing.assert_array_equal(w.audio, audio[w.uid][a0:a0 + round(n * 1001 / 60000 * 16000)])
        assert len(w.motions["blstm"]) == n and w.start_s == pytest.approx(w.start_frame * 1001 / 60000)
    out = tmp_path / "study"
    assert main(["study", "build", "--corpus", str(corpus), "--run", str(run_dir), "--split", "test", "--clips",
                 str(clips), "--seconds", "0.5", "--size", "32x32", "--seed", "5", "--out", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["conditions"] == {"real": clips, "blstm": clips} and len(set(map(tuple, info["windows"]))) == clips
    keys: dict[tuple, set] = {}
    for c in load_manifest(out)["clips"]:
        p = probe_clip(out / c["file"])
        keys.setdefault((c["utterance"], c["start_s"]), set()).add((p["frames"], p["width"], p["audio_sha256"]))
    assert len(keys) == clips and all(len(k) == 1 for k in keys.values())
    assert len({next(iter(k))[2] for k in keys.values()}) == clips          # every window has its own audio
    too_many = sum(f // n for f in lengths.values()) + 1
    assert main(["study", "build", "--corpus", str(corpus), "--run", str(run_dir), "--split", "test", "--clips",
                 str(too_many), "--seconds", "0.5", "--out", str(tmp_path / "s2")]) == 1
    err = capsys.readouterr().err
    assert "non-overlapping" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "s2").exists() or not any((tmp_path / "s2").iterdir())
