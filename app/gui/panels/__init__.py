"""The panels of the main window, one module each; a module not written yet shows a placeholder.

Contract: module `app.gui.panels.<name>` defines `class Panel(PanelBase)` (see base.py).
"""

from __future__ import annotations

import importlib

from app.gui.panels.base import PanelBase, PlaceholderPanel

PANELS: list[tuple[str, str]] = [
    ("capture", "Capture"),
    ("calibration", "Calibration"),
    ("tracking", "Tracking"),
    ("reconstruction", "Reconstruction"),
    ("corpus", "Corpus"),
    ("training", "Training"),
    ("review", "Review"),
]


def make_panel(module: str, title: str, window) -> PanelBase:
    """Instantiate panel `module` (or a placeholder when it does not exist yet)."""
    try:
        mod = importlib.import_module(f"app.gui.panels.{module}")
    except ModuleNotFoundError as e:
        if e.name != f"app.gui.panels.{module}":
            raise
        return PlaceholderPanel(window, title)
    panel = mod.Panel(window)
    panel.title = title
    return panel
