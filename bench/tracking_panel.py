"""Benchmark: stepping through 1,000 frames in the Tracking panel (3 views, landmarks + mesh drawn).

Prints ms per frame step (target < 16 ms) beside the peer: the plain Viewer stepping one stream with no
overlays, on the same project in the same run, and their ratio.
Run: QT_QPA_PLATFORM=offscreen .venv/bin/python bench/tracking_panel.py [--frames 1000] [--size 360x640]
"""

from __future__ import annotations

import argparse
import os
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
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    from PySide6.QtCore import Qt
    from PySide6.QtTest import QTest
    from PySide6.QtWidgets import QApplication
    from tracking_fixture import make_tracked_project

    app = QApplication.instance() or QApplication([])
    from app.gui.main_window import MainWindow

    root = Path(tempfile.mkdtemp()) / "bench"
    print(f"building a {args.frames}-frame, 3-camera {w}x{h} project ...", file=sys.stderr)
    project = make_tracked_project(root, frames=args.frames, w=w, h=h)
    win = MainWindow()
    win.resize(1600, 1000)
    win.show()
    win.open_project(project.root)
    app.processEvents()

    def step_all(widget, label: str) -> float:
        widget.setFocus()
        app.processEvents()
        t0 = time.perf_counter()
        for _ in range(args.frames - 1):
            QTest.keyClick(widget, Qt.Key.Key_Right)
            app.processEvents()
        ms = 1000 * (time.perf_counter() - t0) / (args.frames - 1)
        print(f"{label:<40} {ms:7.2f} ms per frame step")
        return ms

    win.show_panel("Viewer")
    viewer = win.viewer
    viewer.show_frame(0)
    peer = step_all(viewer, "Viewer (1 stream, no overlays)")
    win.show_panel("Tracking")
    panel = win.panels["Tracking"]
    panel.go(0)
    ours = step_all(panel, "Tracking panel (3 streams, 68 pts + mesh)")
    assert panel.frame == args.frames - 1, panel.frame
    print(f"ratio tracking/viewer: {ours / peer:.2f} (3x the streams); target < 16 ms per step: "
          f"{'met' if ours < 16 else 'NOT met'}")


if __name__ == "__main__":
    main()
