"""`headpose gui [PROJECT]`: the desktop app (Qt is imported only here, lazily, from app.gui)."""

from __future__ import annotations

import argparse

from geometry.errors import InputError

COMMAND = "gui"
HELP = "open the desktop workstation (optionally a project, a panel, or just save a screenshot)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("project", nargs="?", help="project folder to open")
    p.add_argument("--panel", help="panel to show first (Pipeline, Viewer, Calibration, Tracking, Reconstruction, "
                                   "Corpus, Training, Review)")
    p.add_argument("--screenshot", metavar="FILE.png", help="render the window offscreen, save it, exit")
    p.add_argument("--force", action="store_true", help="overwrite an existing --screenshot file")


def run(args: argparse.Namespace) -> int:
    try:
        from app.gui.app import launch
    except ImportError as e:
        raise InputError(f"the GUI needs PySide6 and pyqtgraph ({e})",
                         hint="pip install PySide6 pyqtgraph") from None
    shot = _check(args)
    from capture.outputs import atomic_output
    from capture.project import Project

    before = Project.replay_on_open
    Project.replay_on_open = not args.screenshot  # a screenshot only looks: opening never writes the project
    try:
        if shot is None:
            return launch(args.project, panel=args.panel)
        with atomic_output(shot) as tmp:  # the PNG appears whole, or not at all
            rc = launch(args.project, panel=args.panel, screenshot=str(tmp))
            if rc != 0:
                raise InputError(f"could not write the screenshot {shot}", hint="check the folder is writable")
        return rc
    finally:
        Project.replay_on_open = before


def _check(args: argparse.Namespace):
    """Refuse an unknown panel, a missing project or an unsafe screenshot before Qt starts; the screenshot's
    final path (the one output rule: a .png, never a project file or an existing file without --force)."""
    from pathlib import Path

    from app.gui.panels import PANELS

    names = ["Pipeline", "Viewer", *(title for _, title in PANELS)]
    if args.panel and args.panel.lower() not in {n.lower() for n in names}:
        raise InputError(f"--panel {args.panel!r}: there is no such panel", hint=f"panels are {', '.join(names)}")
    if args.project and not (Path(args.project) / "project.toml").is_file() \
            and Path(args.project).name != "project.toml":
        raise InputError("not a project folder (no project.toml)", path=args.project,
                         hint="create one with `headpose new DIR` or `headpose demo`")
    if not args.screenshot:
        return None
    from capture.outputs import resolve_output

    shot = resolve_output(args.screenshot, [], force=args.force, what="--screenshot")
    if shot.suffix.lower() != ".png":
        raise InputError(f"--screenshot {args.screenshot}: the screenshot is a PNG file", hint="name it FILE.png")
    return shot
