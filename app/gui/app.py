"""Starting the desktop app (and the offscreen screenshot mode used by docs and checks)."""

from __future__ import annotations

import os
import sys


def launch(project: str | None = None, *, panel: str | None = None, screenshot: str | None = None) -> int:
    """Open the main window; with `screenshot`, render offscreen, save a PNG and exit."""
    if screenshot and "QT_QPA_PLATFORM" not in os.environ and not os.environ.get("DISPLAY"):
        os.environ["QT_QPA_PLATFORM"] = "offscreen"
    from PySide6.QtWidgets import QApplication

    from app.gui.main_window import MainWindow

    app = QApplication.instance() or QApplication(sys.argv[:1])
    app.setApplicationName("Head-pose workstation")
    window = MainWindow()
    window.persist_layout = not screenshot
    if project:
        window.open_project(project)
    if panel and not window.show_panel(panel):
        window.show_error(f"There is no panel called {panel!r}.")
    window.show()
    if screenshot:
        return save_screenshot(window, screenshot)
    return app.exec()


def save_screenshot(window, path: str) -> int:
    """Process pending events, grab the window and write it as PNG; 0 on success."""
    from PySide6.QtWidgets import QApplication

    for _ in range(5):
        QApplication.processEvents()
    for panel in window.panels.values():   # pictures decoded in the background are drawn before the grab
        getattr(panel, "wait_thumbnails", lambda: None)()
        getattr(panel, "wait_preview", lambda: None)()   # the Training panel's run preview (a subprocess)
    ok = window.grab().save(path)
    window.close()
    if not ok:
        print(f"headpose: error: could not write the screenshot to {path}", file=sys.stderr)
        return 1
    return 0
