"""`headpose gui [PROJECT]`: the desktop app (Qt is imported only here, lazily, from app.gui)."""

from __future__ import annotations

import argparse

COMMAND = "gui"
HELP = "open the desktop workstation (optionally a project, a panel, or just save a screenshot)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("project", nargs="?", help="project folder to open")
    p.add_argument("--panel", help="panel to show first (Viewer, Calibration, Tracking, Reconstruction, "
                                   "Corpus, Training, Review)")
    p.add_argument("--screenshot", metavar="FILE.png", help="render the window offscreen, save it, exit")


def run(args: argparse.Namespace) -> int:
    try:
        from app.gui.app import launch
    except ImportError as e:
        from geometry.errors import InputError

        raise InputError(f"the GUI needs PySide6 and pyqtgraph ({e})",
                         hint="pip install PySide6 pyqtgraph") from None
    return launch(args.project, panel=args.panel, screenshot=args.screenshot)
