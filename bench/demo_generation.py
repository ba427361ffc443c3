"""Benchmark: rendered frames per second of the synthetic rig, beside encoding the same frames (the peer).

Usage: python bench/demo_generation.py [--size tiny|demo|full] [--frames N]
Prints face and chequerboard render rates and their ratio to H.264 encoding of those frames, measured
side by side in this process on the same machine.
"""

from __future__ import annotations

import argparse
import importlib
import tempfile
import time
from pathlib import Path

import numpy as np

from capture import media
from capture.rates import THESIS_FPS
from capture.rig import Board, dyadic_rig
from capture.synthetic.face import make_face
from capture.synthetic.render import curtain
from capture.synthetic.rig import make_cameras, seats, size_spec

gen = importlib.import_module("capture.synthetic.generate")


def main() -> None:
    """Render one camera's take and calibration frames, then encode them; print rates and ratios."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--size", default="demo", choices=("tiny", "demo", "full"))
    ap.add_argument("--frames", type=int, default=300)
    args = ap.parse_args()
    spec = size_spec(args.size)
    rig = dyadic_rig(spec.width, spec.height)
    rng = np.random.default_rng(0)
    cams = make_cameras(rig, spec, rng)
    seat = seats(rig)
    cam_subject = {c.name: c.subject for c in rig.cameras}
    faces = {s.name: make_face(s.name, rng) for s in rig.subjects}
    t0 = time.perf_counter()
    take = gen._takes(spec, rng, faces, cams, cam_subject, seat, float(rig.frame_rate), list(cams))[0]
    t_truth = time.perf_counter() - t0
    cam = "A_centre"
    bg = curtain(spec.width, spec.height, rng)
    n = min(args.frames, take.frames - take.cameras[cam].offset_frames)
    t0 = time.perf_counter()
    frames = [f for _, f in zip(range(n), gen._take_frames(cams[cam], faces["A"], seat["A"], bg, take, cam, rng))]
    face_fps = n / (time.perf_counter() - t0)
    calib = gen._calibration(spec, rng, rig, cams, seat, Board())
    t0 = time.perf_counter()
    boards = list(gen._calib_frames(cams[cam], Board(), bg, calib["A"], cam, rng))
    board_fps = len(boards) / (time.perf_counter() - t0)
    with tempfile.TemporaryDirectory() as d:
        t0 = time.perf_counter()
        media.write_video(Path(d) / "x.mkv", frames, THESIS_FPS, codec=gen.VIDEO_CODEC)
        enc_fps = n / (time.perf_counter() - t0)
    print(f"size {spec.name} {spec.width}x{spec.height}; truth of one take ({take.frames} frames, 6 cameras) "
          f"in {t_truth:.2f} s")
    print(f"face render   {face_fps:8.1f} frames/s")
    print(f"board render  {board_fps:8.1f} frames/s")
    print(f"h264 encode   {enc_fps:8.1f} frames/s (peer)")
    print(f"ratio face/encode {face_fps / enc_fps:.2f}  board/encode {board_fps / enc_fps:.2f}")


if __name__ == "__main__":
    main()
