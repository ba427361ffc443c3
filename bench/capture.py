"""Benchmark: how many 640x480 @ 30 fps camera streams this machine records with no dropped frames.

For 1, 2, 4 and 6 virtual cameras (lavfi testsrc2, paced in real time as devices are; H.264 ultrafast CRF 18,
the default codec) one recording of --seconds each, every stream in its own capture process
(capture/record/recorder.py). Per stream count it prints the frames written and dropped, the worst lateness
of a frame (how far behind real time a stream fell; a frame more than 1 s late is dropped), the CPU time per
frame of the capture processes (generating, encoding and writing: the whole cost of a stream), and the disk
rate; then the largest count with no drops. The 1-stream run is the peer the others are compared with (CPU
per frame as a ratio to it: above 1, streams got in each other's way).
Measured (shared 2-core machine, load average ~15, 10 s runs, H.264): 1, 2, 4 and 6 streams all 300 frames a
stream, 0 dropped, worst lateness 0 ms, 2.4 / 2.0 / 1.9 / 2.3 ms CPU per frame (ratio 1.00 / 0.85 / 0.80 /
0.96), 0.6 MB/s of disk a stream: this machine holds 6 streams (with real-time capture priority; with
nice -10 alone, at that load, the RGB testsrc stream of the 3-camera acceptance take fell up to 1 s behind
and dropped 4 of 600 frames).
Run: .venv/bin/python bench/capture.py [--seconds 10] [--counts 1,2,4,6] [--codec h264|ffv1|mjpeg|rawvideo]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

# this file is bench/capture.py: run as a script its folder comes first on sys.path and would hide the
# `capture` package, so the repository root takes its place
HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != HERE]
sys.path.insert(0, str(HERE.parent))


def record(n: int, seconds: float, codec: str, folder: Path) -> dict:
    """One recording of n virtual 640x480@30 cameras; counts, lateness, CPU per frame, disk rate."""
    from capture.record.recorder import Recorder

    cams = {f"cam{i + 1}": "lavfi:testsrc2=size=640x480:rate=30" for i in range(n)}
    rec = Recorder(folder / f"n{n}", cams, {}, fps=30, codec=codec)
    rec.open()
    t0 = rec.start()
    rec.stop_at(t0 + seconds)
    while not rec.ended():
        time.sleep(0.2)
    s = rec.wait()
    written = sum(v["written"] for v in s.values())
    return {"streams": n, "written": written, "expected": int(round(30 * seconds)) * n,
            "dropped": sum(v["dropped"] for v in s.values()),
            "max_late_ms": 1000 * max(v["max_late_s"] for v in s.values()),
            "cpu_ms_per_frame": 1000 * sum(v["cpu_s"] for v in s.values()) / max(1, written),
            "disk_mb_per_s": sum(v["bytes"] for v in s.values()) / seconds / 1e6}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--counts", default="1,2,4,6")
    ap.add_argument("--codec", default="h264", choices=("h264", "ffv1", "mjpeg", "rawvideo"))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for n in (int(c) for c in args.counts.split(",")):
            rows.append(record(n, args.seconds, args.codec, Path(tmp)))
    base = rows[0]["cpu_ms_per_frame"]
    for r in rows:
        r["cpu_ratio_to_first"] = r["cpu_ms_per_frame"] / base if base else 0.0
    holds = max([r["streams"] for r in rows if r["dropped"] == 0 and r["written"] >= r["expected"] - 2 * r["streams"]],
                default=0)
    if args.json:
        print(json.dumps({"codec": args.codec, "seconds": args.seconds, "runs": rows, "holds": holds}))
        return
    print(f"{args.codec}, {args.seconds:g} s per run, 640x480 @ 30 fps virtual cameras")
    print("streams  written/expected  dropped  worst late ms  CPU ms/frame (x 1-stream)  disk MB/s")
    for r in rows:
        print(f"{r['streams']:>7}  {r['written']:>7}/{r['expected']:<8}  {r['dropped']:>7}  {r['max_late_ms']:>13.1f}  "
              f"{r['cpu_ms_per_frame']:>8.2f} ({r['cpu_ratio_to_first']:.2f})           {r['disk_mb_per_s']:>8.2f}")
    print(f"this machine holds {holds} stream(s) of 640x480 @ 30 with no dropped frames")


if __name__ == "__main__":
    main()
