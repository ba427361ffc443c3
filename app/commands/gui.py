"""`headpose gui [PROJECT]`: the desktop app (Qt is imported only here, lazily, from app.gui)."""

from __future__ import annotations

import argparse

COMMAND = "gui"
HELP = "open the desktop workstation (optionally a project, a panel, or just save a screenshot)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("project", nargs="?", help="project folder to open")
    p.add_argument("--panel", help="panel to show first (Pipeline, Viewer, Calibration, Tracking, Reconstruction, "
                                   "Corpus, Training, Review)")
    p.add_argument("--screenshot", metavar="FILE.png", help="render the window offscreen, save it, exit")


def run(args: argparse.Namespace) -> int:
    try:
        from app.gui.app import launch
    except ImportError as e:
        from geometry.errors import InputError

        raise InputError(f"the GUI needs PySide6 and pyqtgraph ({e})",
                         hint="pip install PySide6 pyqtgraph") from None
    _check(args)
    from capture.project import Project

    before = Project.replay_on_open
    Project.replay_on_open = not args.screenshot  # a screenshot only looks: opening never writes store.h5
    try:
        return launch(args.project, panel=args.panel, screenshot=args.screenshot)
    finally:
        Project.replay_on_open = before


def _check(args: argparse.Namespace) -> None:
    """Refuse an unknown panel, a missing project or an unwritable screenshot before Qt starts."""
    from pathlib import Path

    from app.gui.panels import PANELS
    from geometry.errors import InputError

    names = ["Pipeline", "Viewer", *(title for _, title in PANELS)]
    if args.panel and args.panel.lower() not in {n.lower() for n in names}:
        raise InputError(f"--panel {args.panel!r}: there is no such panel", hint=f"panels are {', '.join(names)}")
    if args.project and not (Path(args.project) / "project.toml").is_file() \
            and Path(args.project).name != "project.toml":
        raise InputError("not a project folder (no project.toml)", path=args.project,
                         hint="create one with `headpose new DIR` or `headpose demo`")
    if args.screenshot and not Path(args.screenshot).expanduser().resolve().parent.is_dir():
        raise InputError(f"--screenshot {args.screenshot}: its folder does not exist", hint="create it first")
