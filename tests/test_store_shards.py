"""The sharded store (schema 2): routing, multi-shard atomic commits under SIGKILL, damaged shards, migration."""

from __future__ import annotations

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from capture import store as store_mod
from capture.project import Project
from capture.rig import dyadic_rig
from capture.store import SCHEMA_VERSION, Store, write_array
from capture.utterances import write_table
from geometry.errors import InputError

REPO = Path(__file__).resolve().parents[1]
SHARDS = [("T01", "A_left"), ("T01", "B_left"), ("T02", "A_left"), ("T03", "A")]

WRITER = r"""
import sys
import numpy as np
from capture.project import Project
p = Project.open(sys.argv[1])
shards = [("T01", "A_left"), ("T01", "B_left"), ("T02", "A_left"), ("T03", "A")]
i = 0
while True:
    i += 1
    with p.store.transaction() as f:          # one transaction over four shards and the project file
        for take, child in shards:
            key = f"takes/{take}/{child}/counter"
            if key in f:
                del f[key]
            f.create_dataset(key, data=np.full(20000, i, np.int64))
        f.attrs["counter"] = i
    print(i, flush=True)                       # acknowledged: the transaction returned
"""


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_take_paths_live_in_their_own_shard_files(tmp_path):
    p = Project.create(tmp_path / "p", dyadic_rig())
    with p.store.transaction() as f:
        write_array(f, "takes/T01/A_left/landmarks", np.ones((4, 68, 2), np.float32), units="px", stage="t")
        f.require_group("takes/T02").create_dataset("exclusions", data=np.zeros((0, 2), np.int64))
        f["calibration"].attrs["current"] = "000"
    shard = tmp_path / "p" / "store" / "takes" / "T01" / "A_left.h5"
    with h5py.File(shard, "r") as raw:
        np.testing.assert_array_equal(raw["takes/T01/A_left/landmarks"][()], np.ones((4, 68, 2)))
    with h5py.File(tmp_path / "p" / "store.h5", "r") as raw:
        assert "takes/T01/A_left" not in raw and raw["calibration"].attrs["current"] == "000"
    assert p.store.keys("/takes") == ["T01", "T02"]
    assert p.store.keys("/takes/T01") == ["A_left"]
    assert p.store.array("takes/T02/exclusions").shape == (0, 2)
    with p.store.transaction() as f:
        del f["takes/T01"]
    assert p.store.keys("/takes") == ["T02"] and not shard.exists()


def test_a_transaction_touches_only_the_files_it_uses(tmp_path):
    p = Project.create(tmp_path / "p", dyadic_rig())
    with p.store.transaction() as f:
        for take, child in SHARDS:
            f[f"takes/{take}/{child}/x"] = np.arange(10)
    others = {n: _digest(p.store.shard_path(f"takes/{t}/{c}")) for n, (t, c) in enumerate(SHARDS[1:])}
    project_before = _digest(p.store.path)
    with p.store.transaction() as f:
        f["takes/T01/A_left/x"][3] = 99
    assert p.store.array("takes/T01/A_left/x")[3] == 99
    assert {n: _digest(p.store.shard_path(f"takes/{t}/{c}")) for n, (t, c) in enumerate(SHARDS[1:])} == others
    assert _digest(p.store.path) == project_before


def test_crash_mid_commit_rolls_forward_on_open(tmp_path, monkeypatch):
    p = Project.create(tmp_path / "p", dyadic_rig())
    real_replace = os.replace
    calls = []

    def dying_replace(a, b):
        if str(a).endswith(".h5.tmp") and len(calls) == 1:
            raise KeyboardInterrupt("power cut after the first rename")
        calls.append(a)
        real_replace(a, b)

    monkeypatch.setattr(store_mod.os, "replace", dying_replace)
    with pytest.raises(KeyboardInterrupt), p.store.transaction() as f:
        for take, child in SHARDS:
            f[f"takes/{take}/{child}/x"] = np.full(3, 7)
        f.attrs["counter"] = 7
    monkeypatch.setattr(store_mod.os, "replace", real_replace)
    assert (p.store.shard_dir / store_mod.MANIFEST).exists()  # committed, renames unfinished
    q = Store(p.store.path)
    assert not (q.shard_dir / store_mod.MANIFEST).exists()
    assert q.attrs("/")["counter"] == 7
    for take, child in SHARDS:
        np.testing.assert_array_equal(q.array(f"takes/{take}/{child}/x"), [7, 7, 7])


@pytest.mark.parametrize("delay_s", [0.3, 0.75, 1.3])
def test_sigkill_mid_multi_shard_transactions_leaves_all_old_or_all_new(tmp_path, delay_s):
    Project.create(tmp_path / "p", dyadic_rig())
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path / "p")], cwd=REPO,
                            stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    acked = []
    start = None
    while True:
        line = proc.stdout.readline()
        if not line:
            break
        acked.append(int(line))
        start = start or time.monotonic()
        if time.monotonic() - start > delay_s and len(acked) > 3:
            os.kill(proc.pid, signal.SIGKILL)
            break
    proc.wait()
    assert proc.returncode == -signal.SIGKILL and len(acked) > 3
    p = Project.open(tmp_path / "p")
    counter = p.store.attrs("/")["counter"]
    assert counter >= acked[-1]  # no acknowledged transaction lost
    for take, child in SHARDS:  # and every shard from the same transaction as the project file
        np.testing.assert_array_equal(p.store.array(f"takes/{take}/{child}/counter"), np.full(20000, counter))
    assert not list(p.store.shard_dir.glob("takes/*/*.tmp"))


def test_damaged_shard_is_refused_untouched(tmp_path):
    p = Project.create(tmp_path / "p", dyadic_rig())
    with p.store.transaction() as f:
        f["takes/T01/A_left/landmarks"] = np.zeros((5000, 68, 2), np.float32)
        f["takes/T01/A_centre/landmarks"] = np.zeros((5, 68, 2), np.float32)
    shard = p.store.shard_path("takes/T01/A_left")
    shard.write_bytes(shard.read_bytes()[:5000])
    before = _digest(shard)
    q = Project.open(tmp_path / "p")  # the project opens; the damaged stream is refused when read
    assert q.store.array("takes/T01/A_centre/landmarks").shape == (5, 68, 2)
    with pytest.raises(InputError, match="damaged or truncated") as e:
        q.store.array("takes/T01/A_left/landmarks")
    assert str(shard) in str(e.value)
    with pytest.raises(InputError, match="damaged"), q.store.transaction() as f:
        f["takes/T01/A_left/landmarks"][0] = 1
    assert _digest(shard) == before


def test_newer_shard_schema_is_refused(tmp_path):
    p = Project.create(tmp_path / "p", dyadic_rig())
    with p.store.transaction() as f:
        f["takes/T01/A/x"] = np.ones(2)
    with h5py.File(p.store.shard_path("takes/T01/A"), "r+") as raw:
        raw.attrs["schema_version"] = SCHEMA_VERSION + 1
    with pytest.raises(InputError, match="newer version"):
        p.store.array("takes/T01/A/x")


# -- migration from schema 1 -------------------------------------------------------------------------
def _write_v1_store(path: Path) -> None:
    """A schema-1 store as the old single-file writer laid it out: every group in one store.h5."""
    rng = np.random.default_rng(3)
    with h5py.File(path, "w") as f:
        f.attrs.update({"schema_version": 1, "software": "headpose-workstation", "software_version": "0.1",
                        "journal_seq": 4})
        f.create_group("annotations/A_left").create_dataset("keys", data=np.array(["T01:3"], dtype=h5py.string_dtype()))
        for cam in ("A_left", "A_centre"):
            g = f.create_group(f"calibration/{cam}")
            g.create_dataset("K", data=rng.normal(size=(3, 3)))
            g.attrs["rms_px"] = 0.31
        f["calibration"].attrs["current"] = "000"
        for take in ("T01", "T02"):
            tg = f.create_group(f"takes/{take}")
            tg.attrs["note"] = json.dumps({"take": take})
            for cam in ("A_left", "A_centre"):
                lm = rng.normal(300, 40, (120, 68, 2)).astype(np.float32)
                lm[rng.random(120) < 0.2] = np.nan
                ds = tg.create_dataset(f"{cam}/landmarks", data=lm, chunks=(16, 68, 2), compression="gzip")
                ds.attrs["units"] = "px"
                ds.attrs["provenance"] = json.dumps({"stage": "tracking"})
                tg.create_dataset(f"{cam}/status", data=rng.integers(0, 8, 120).astype(np.uint8))
            tg.create_dataset("A/pose", data=rng.normal(size=(120, 6)).astype(np.float32))
            tg.create_dataset("audio/A", data=rng.normal(size=16000).astype(np.float32))
            tg.create_dataset("exclusions", data=np.array([[3, 9]], np.int64)).attrs["reasons"] = '["cough"]'
        write_table(f, [{"id": "T01-u01", "take": "T01", "subject": "A", "role": "speaker", "voice": "A",
                         "start_frame": 10, "end_frame": 40, "start_s": 0.17, "end_s": 0.67, "transcript": "hi",
                         "scene": "", "excluded": False, "excluded_spans": [], "neutral": False}])


def _all_objects(f: h5py.File) -> dict[str, tuple]:
    """Every object of a v1 file: (dtype, shape, bytes, attributes) for datasets, attributes for groups."""
    out = {}

    def visit(name, obj):
        attrs = {k: np.asarray(v).tobytes() if np.asarray(v).dtype.kind != "O" else str(v)
                 for k, v in obj.attrs.items()}
        if isinstance(obj, h5py.Dataset):
            v = obj[()]
            raw = v.tobytes() if np.asarray(v).dtype.kind != "O" else repr(np.asarray(v).tolist())
            out[name] = (obj.dtype.str, obj.shape, raw, attrs)
        else:
            out[name] = attrs

    f.visititems(visit)
    return out


def test_v1_store_migrates_bit_for_bit_and_keeps_the_old_file(tmp_path):
    p = Project.create(tmp_path / "p", dyadic_rig())
    p.close()
    store_path = tmp_path / "p" / "store.h5"
    _write_v1_store(store_path)
    digest_v1 = _digest(store_path)
    with h5py.File(store_path, "r") as f:
        want = _all_objects(f)
    (tmp_path / "p" / "store.migrating").mkdir()  # leftovers of an interrupted earlier attempt
    with pytest.raises(InputError, match="headpose migrate"):  # only `headpose migrate` migrates
        Project.open(tmp_path / "p")
    q = Project.open(tmp_path / "p", migrate=True)
    assert _digest(tmp_path / "p" / "store.v1.h5") == digest_v1
    assert q.store.attrs("/")["schema_version"] == SCHEMA_VERSION and q.store.attrs("/")["journal_seq"] == 4
    assert (tmp_path / "p" / "store" / "takes" / "T02" / "A_centre.h5").exists()
    got = {}
    with q.store.read() as f:
        for name in want:
            obj = f[name]
            attrs = {k: np.asarray(v).tobytes() if np.asarray(v).dtype.kind != "O" else str(v)
                     for k, v in obj.attrs.items()}
            if isinstance(obj, h5py.Dataset):
                v = obj[()]
                raw = v.tobytes() if np.asarray(v).dtype.kind != "O" else repr(np.asarray(v).tolist())
                got[name] = (obj.dtype.str, obj.shape, raw, attrs)
                assert obj.compression == "gzip" or "landmarks" not in name
            else:
                got[name] = attrs
    assert got == want
    assert Project.open(tmp_path / "p").store.keys("/takes") == ["T01", "T02"]  # a second open does nothing
    assert _digest(tmp_path / "p" / "store.v1.h5") == digest_v1


def test_batched_replay_matches_applying_each_edit_in_turn(tmp_path):
    from capture.journal import replay_into

    p = Project.create(tmp_path / "p", dyadic_rig())
    ref = Store.create(tmp_path / "ref.h5")
    rng = np.random.default_rng(5)
    for i in range(120):
        args = {"take": "T01", "camera": ["A_left", "B_left"][i % 2], "frame": int(rng.integers(0, 6)),
                "points": sorted(set(rng.integers(0, 68, 3).tolist())), "n_points": 68, "frames": 8,
                "source": ["corrected", "annotated"][i % 3 == 0]}
        args["xy"] = rng.normal(300, 50, (len(args["points"]), 2)).tolist()
        op = "set_status" if i == 60 else "set_points"
        if op == "set_status":
            args = {"take": "T01", "camera": "A_left", "start": 1, "stop": 4, "status": "occluded"}
        p.journal.append(op, **args)
        with ref.transaction() as f:
            p.journal.appliers.single[op](f, args)
    assert replay_into(p.journal, p.store) == 120
    for cam in ("A_left", "B_left"):
        for key in ("landmarks", "point_source", "status"):
            np.testing.assert_array_equal(p.store.array(f"takes/T01/{cam}/{key}"),
                                          ref.array(f"takes/T01/{cam}/{key}"))


def test_concurrent_writers_are_serialised(tmp_path):
    import threading

    p = Project.create(tmp_path / "p", dyadic_rig())
    with p.store.transaction() as f:
        f["takes/T01/A/n"] = np.zeros(1, np.int64)

    def bump():
        for _ in range(15):
            with Store(p.store.path).transaction() as f:  # read-modify-write of a shard and the root
                f["takes/T01/A/n"][0] += 1
                f.attrs["n"] = int(f.attrs.get("n", 0)) + 1

    threads = [threading.Thread(target=bump) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert p.store.array("takes/T01/A/n")[0] == 30 and p.store.attrs("/")["n"] == 30
