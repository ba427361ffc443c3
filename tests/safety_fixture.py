"""Helpers of the data-safety tests: file digests of a folder, running the CLI in-process, bad input files."""

from __future__ import annotations

import contextlib
import hashlib
import io
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
INTERNAL = {".lock"}  # the lock file holds the last writer's PID: not user data


def digests(*folders: Path) -> dict[str, str]:
    """sha256 of every file under the folders (the lock file aside), keyed by path."""
    out = {}
    for folder in folders:
        for p in sorted(Path(folder).rglob("*")):
            if p.is_file() and not p.is_symlink() and p.name not in INTERNAL:
                out[str(p)] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """Run `headpose ARGV` in this process: (exit code, stdout, stderr)."""
    from app.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as e:  # argparse usage errors
            rc = e.code if isinstance(e.code, int) else 1
    return rc, out.getvalue(), err.getvalue()


def cli_process(*args: str, env: dict | None = None) -> subprocess.Popen:
    """Start `headpose ARGS` as a real process (stdout/stderr captured as text)."""
    full_env = {**os.environ, "PYTHONPATH": str(REPO), **(env or {})}
    return subprocess.Popen([sys.executable, "-m", "app.cli", *args], cwd=REPO, env=full_env, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def error_lines(stderr: str) -> list[str]:
    """stderr without progress-bar lines (those are not messages)."""
    return [ln for ln in stderr.splitlines() if ln.strip() and not ln.lstrip("\r").startswith("[")]


def make_bad_inputs(d: Path) -> Path:
    """A folder of damaged, empty, wrong-type and out-of-range input files used across the bad-input table."""
    import cv2

    from capture.media import write_wav

    d.mkdir(parents=True, exist_ok=True)
    for name in ("empty.npz", "empty.wav", "empty.csv", "empty.TextGrid", "empty.h5"):
        (d / name).write_bytes(b"")
    (d / "text.txt").write_text("hello, not what you think\n")
    (d / "notyaml.yaml").write_text("just words, then [an unclosed bracket\n")
    (d / "text.h5").write_text("not an HDF5 file\n")
    (d / "folder").mkdir(exist_ok=True)
    sr = 16000
    write_wav(d / "good.wav", 0.3 * np.sin(2 * np.pi * 220 * np.arange(sr) / sr), sr)
    raw = (d / "good.wav").read_bytes()
    (d / "truncated.wav").write_bytes(raw[: len(raw) // 3])
    (d / "transcript.lab").write_text("hello world\n")
    rng = np.random.default_rng(0)
    truth = rng.normal(0, 3, (200, 3))
    np.savez(d / "truth.npz", rotation=truth)
    np.savez(d / "pred50.npz", rotation=truth[:50])
    np.savez(d / "pred1.npz", rotation=truth[:1])
    nan = truth.copy()
    nan[10] = np.nan
    np.savez(d / "prednan.npz", rotation=nan)
    np.savez(d / "shapes2d.npz", shapes=np.zeros((10, 5, 2)))
    cv2.imwrite(str(d / "face.png"), np.full((64, 48, 3), 128, np.uint8))
    far = "\n".join(f"{1e9 if i == 0 else 10.0 + i} {20.0 + i}" for i in range(68))
    (d / "far.pts").write_text(f"version: 1\nn_points: 68\n{{\n{far}\n}}\n")
    huge = "\n".join(f"{1e31 if i == 3 else 10.0 + i % 20} {-1e31 if i == 3 else 20.0}" for i in range(68))
    (d / "huge_0005.pts").write_text(f"version: 1\nn_points: 68\n{{\n{huge}\n}}\n")  # issue 26 round 2:
    (d / "long.lab").write_text(" ".join(["hello"] * 20000) + "\n")  # 20 000 words for 1 s of audio
    np.savez(d / "predstr.npz", rotation=np.array([["a", "b", "c"]] * 200))
    np.savez(d / "predcomplex.npz", rotation=truth + 1j)
    write_wav(d / "slow.wav", np.sin(np.arange(10.0)), 1)  # a 1 Hz WAV
    np.save(d / "old.npy", np.zeros(3))  # `--out old` means old.npy: it exists
    for bad in ("nan", "inf", "1e308"):
        (d / f"{bad}.csv").write_text(f"take,subject,start_s,end_s,transcript\nT01,A,0.1,{bad},hello\n")
    from capture.textgrid import write_textgrid

    write_textgrid(d / "dense.TextGrid", {"A": [(i / 7500, (i + 1) / 7500, "AA1") for i in range(15000)]}, 2.0)
    return d


def lock_holder(root: Path, seconds: float) -> subprocess.Popen:
    """A process that holds ROOT's project lock for `seconds` (returned once it prints that it has it)."""
    import textwrap

    code = textwrap.dedent(f"""
        import time
        from capture.lock import project_lock
        with project_lock({str(root)!r}, "test holder"):
            print("held", flush=True)
            time.sleep({seconds})
    """)
    proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, env={**os.environ, "PYTHONPATH": str(REPO)},
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def alive(pid: int) -> bool:
    """Whether process `pid` exists and is not a zombie."""
    try:
        return (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False
