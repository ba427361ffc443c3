"""A small synthetic corpus in the corpus-HDF5 layout (schema 1), with a learnable speech -> pose relation.

Energy is a smooth random envelope; LogfBank is the envelope times a spectral tilt plus noise; head rotation
is a lagged, per-subject-scaled copy of the envelope plus noise, so a model that listens beats the mean pose.
Used by the windows/models/train tests (imported as a module) and checked here against the reader.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

N_PHONES = 71


def _smooth(x: np.ndarray, k: int) -> np.ndarray:
    """Moving average of width k along axis 0."""
    kern = np.ones(k) / k
    return np.apply_along_axis(lambda c: np.convolve(c, kern, mode="same"), 0, x)


def make_corpus(path: str | Path, *, n_utts: int = 24, min_len: int = 90, max_len: int = 220, seed: int = 0,
                pca_dim: int = 8, splits: tuple[str, ...] = ("train", "val", "test"),
                logfbank_dim: int = 40) -> Path:
    """Write the corpus file and return its path."""
    rng = np.random.default_rng(seed)
    path = Path(path)
    gains = {"A": np.array([6.0, -4.0, 2.0]), "B": np.array([3.0, 5.0, -2.5])}
    offsets = {"A": np.array([2.0, -1.0, 0.5]), "B": np.array([-3.0, 1.5, 1.0])}
    tilt = np.linspace(1.0, 0.2, logfbank_dim)
    mix = rng.normal(size=(logfbank_dim, pca_dim)) / np.sqrt(logfbank_dim)
    utts: dict[str, dict] = {}
    for i in range(n_utts):
        voice = "AB"[i % 2]
        role = "speaker" if i % 3 else "listener"
        subject = voice if role == "speaker" else "AB"[(i + 1) % 2]
        T = int(rng.integers(min_len, max_len))
        env = _smooth(np.abs(rng.normal(size=(T + 20, 1))), 9)[10:T + 10, 0]
        env = (env - 0.5) * 2
        logfbank = env[:, None] * tilt[None] * 3 + rng.normal(scale=0.3, size=(T, logfbank_dim))
        lagged = np.roll(env, 4)
        rot = lagged[:, None] * gains[subject] + offsets[subject] + rng.normal(scale=0.3, size=(T, 3))
        trans = lagged[:, None] * np.array([1.0, 2.0, -1.0]) + rng.normal(scale=0.2, size=(T, 3))
        phones = np.zeros((T, N_PHONES), np.uint8)
        phones[np.arange(T), np.repeat(rng.integers(0, N_PHONES, T // 6 + 1), 6)[:T]] = 1
        uid = f"T{i // 4:02d}-u{i:02d}-{subject}-{role}"
        utts[uid] = {
            "attrs": {"subject": subject, "role": role, "voice": voice, "take": f"T{i // 4:02d}",
                      "start_frame": 0, "end_frame": T, "transcript": f"utterance {i}"},
            "logfbank": logfbank, "mfcc": logfbank[:, ::-1].copy(), "energy": env[:, None],
            "f0": np.stack([100 + 20 * env, (env > 0).astype(float)], 1), "phones": phones,
            "pose": np.concatenate([rot, trans], 1), "pca": logfbank @ mix,
            "audio": rng.normal(scale=0.1, size=T * 267),
        }
    uids = sorted(utts)
    which = {u: splits[0] for u in uids}
    rank: dict[str, int] = {}
    for u in uids:                                   # stratified: every (subject, role) in every split
        a = utts[u]["attrs"]
        key = a["subject"] + a["role"]
        rank[key] = rank.get(key, -1) + 1
        r = rank[key] % 4
        if r == 1 and "test" in splits:
            which[u] = "test"
        elif r == 3 and "val" in splits:
            which[u] = "val"
        elif "train" in splits:
            which[u] = "train"
    with h5py.File(path, "w") as f:
        f.attrs.update(schema_version=1, fps="59.94", audio_rate_hz=16000, provenance='{"fixture": true}',
                       seed=seed)
        for uid, u in utts.items():
            g = f.create_group(f"utterances/{uid}")
            g.attrs.update(u["attrs"], split=which[uid])
            for k, v in u.items():
                if k != "attrs":
                    g.create_dataset(k, data=v.astype(np.uint8 if k == "phones" else np.float32))
        for s in splits:
            f.create_dataset(f"splits/{s}", data=np.array([u for u in uids if which[u] == s], dtype="S"))
        train = [u for u in uids if which[u] == "train"]
        for name in ("logfbank", "mfcc", "energy", "f0", "phones", "pose", "pca"):
            cat = np.concatenate([utts[u][name] for u in train]).astype(np.float64)
            f.create_dataset(f"scalers/{name}/mean", data=cat.mean(0).astype(np.float32))
            f.create_dataset(f"scalers/{name}/std", data=cat.std(0).astype(np.float32))
        f.create_dataset("phone_labels", data=np.array([f"P{i}" for i in range(N_PHONES - 2)] + ["sil", "sp"],
                                                       dtype="S"))
    return path


def test_fixture_reads_back(tmp_path):
    """The fixture is a valid corpus for the reader: splits, widths and train scalers agree with the data."""
    from learning.corpus_reader import Corpus

    p = make_corpus(tmp_path / "c.h5")
    with Corpus(p) as c:
        train = c.split("train")
        assert len(train) + len(c.split("val")) + len(c.split("test")) == 24
        assert c.width("logfbank") == 40 and c.width("pose") == 6 and c.width("pca") == 8
        cat = np.concatenate([c.array(u, "pose") for u in train])
        mean, std = c.scaler("pose")
        np.testing.assert_allclose(mean, cat.mean(0), rtol=1e-4, atol=1e-4)
        np.testing.assert_allclose(std, cat.std(0), rtol=1e-4)
        assert c.subjects() == ["A", "B"]
