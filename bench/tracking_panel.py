"""Benchmark: stepping through 1,000 frames in the Tracking panel (3 views, landmarks + mesh drawn).

Prints ms per frame step (target < 16 ms) beside the peer: the plain Viewer stepping one stream with no
overlays, on the same project in the same run, and their ratio. Besides wall time it prints the CPU time per
step of the whole process (decoder threads included) and of the GUI thread alone: on a shared machine the wall
time depends on what else runs, the CPU times much less. --repeat N steps through the take N times (median).
Run: QT_QPA_PLATFORM=offscreen .venv/bin/python bench/tracking_panel.py [--frames 1000] [--size 360x640]
     [--repeat 3] [--project /tmp/bench_tracking]   (--project: build the footage once, reuse it next time)
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--size", default="360x640", help="WxH of each camera frame")
    ap.add_argument("--repeat", type=int, default=1, help="passes through the take per widget (median reported)")
    ap.add_argument("--project", type=Path, default=None, help="folder to build the project in once and reuse")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    from PySide6.QtCore import Qt
    from PySide6.QtTest import QTest
    from PySide6.QtWidgets import QApplication
    from tracking_fixture import make_tracked_project

    app = QApplication.instance() or QApplication([])
    from app.gui.main_window import MainWindow
    from capture.project import Project

    root = args.project or Path(tempfile.mkdtemp()) / "bench"
    built = root / f"f{args.frames}_{w}x{h}"
    if (built / "project.toml").exists():
        project = Project.open(built)
    else:
        print(f"building a {args.frames}-frame, 3-camera {w}x{h} project ...", file=sys.stderr)
        project = make_tracked_project(built, frames=args.frames, w=w, h=h)
    win = MainWindow()
    win.resize(1600, 1000)
    win.show()
    win.open_project(project.root)
    app.processEvents()

    def one_pass(widget, reset) -> tuple[float, float, float]:
        """(wall, process CPU, GUI-thread CPU) ms per step over one pass through the take."""
        reset()
        widget.setFocus()
        app.processEvents()
        t0, c0, m0 = time.perf_counter(), time.process_time(), time.thread_time()
        for _ in range(args.frames - 1):
            QTest.keyClick(widget, Qt.Key.Key_Right)
            app.processEvents()
        n = args.frames - 1
        return (1000 * (time.perf_counter() - t0) / n, 1000 * (time.process_time() - c0) / n,
                1000 * (time.thread_time() - m0) / n)

    def step_all(widget, reset, label: str) -> float:
        passes = [one_pass(widget, reset) for _ in range(args.repeat)]
        wall, cpu, gui = (statistics.median(p[k] for p in passes) for k in range(3))
        each = " ".join(f"{p[0]:.1f}" for p in passes)
        print(f"{label:<42} {wall:7.2f} ms per frame step (cpu {cpu:.2f}, GUI thread {gui:.2f})"
              + (f"  passes: {each}" if args.repeat > 1 else ""))
        return wall

    win.show_panel("Viewer")
    viewer = win.viewer
    peer = step_all(viewer, lambda: viewer.show_frame(0), "Viewer (1 stream, no overlays)")
    win.show_panel("Tracking")
    panel = win.panels["Tracking"]
    ours = step_all(panel, lambda: panel.go(0), "Tracking panel (3 streams, 68 pts + mesh)")
    assert panel.frame == args.frames - 1, panel.frame
    floor = decode_only(project, list(panel.views), args.frames)
    print(f"{'Decoding alone (3 streams, read-ahead)':<42} {floor[0]:7.2f} ms per frame step "
          f"(cpu {floor[1]:.2f})")
    print(f"ratio tracking/viewer: {ours / peer:.2f} (3x the streams); tracking/decoding: {ours / floor[0]:.2f}; "
          f"target < 16 ms per step: {'met' if ours < 16 else 'NOT met'}")


def decode_only(project, cameras: list[str], frames: int) -> tuple[float, float]:
    """(wall, CPU) ms per step of just decoding the panel's streams the way the panel does: the floor."""
    from app.gui.widgets.frame_prefetch import FramePrefetch
    from capture.media import VideoReader

    take = next(iter(project.config.takes.values()))
    src = FramePrefetch({c: VideoReader(project.resolve(take.cameras[c].path), pixel_format="bgra") for c in cameras})
    src.get({c: 0 for c in cameras})
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(1, frames):
        src.get({c: i for c in cameras})
        src.prefetch({c: i + 1 for c in cameras})
    wall, cpu = 1000 * (time.perf_counter() - t0) / (frames - 1), 1000 * (time.process_time() - c0) / (frames - 1)
    src.close()
    return wall, cpu


if __name__ == "__main__":
    main()
