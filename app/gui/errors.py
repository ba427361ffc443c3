"""Error dialogs that say what happened and what to do — never a traceback."""

from __future__ import annotations

import logging

from PySide6.QtWidgets import QMessageBox, QWidget

from geometry.errors import InputError

log = logging.getLogger("headpose.gui")


def describe(error: BaseException | str) -> tuple[str, str]:
    """(message, what to do) for an exception or text."""
    if isinstance(error, str):
        return error, ""
    if isinstance(error, InputError):
        return str(error), error.hint or "Correct the input named above and try again."
    if isinstance(error, OSError):
        where = f"{error.filename}: " if error.filename else ""
        return f"{where}{error.strerror or error}", "Check the file exists, is readable and the disk is not full."
    log.error("unexpected error", exc_info=error)
    return (f"Unexpected error: {type(error).__name__}: {error}",
            "Nothing saved was lost. Please report this with the log.")


def show_error(parent: QWidget | None, error: BaseException | str, title: str = "Head-pose workstation") -> QMessageBox:
    """Show a non-blocking critical message box; returns it (tests read its text)."""
    message, todo = describe(error)
    box = QMessageBox(QMessageBox.Icon.Critical, title, message, QMessageBox.StandardButton.Ok, parent)
    if todo:
        box.setInformativeText(todo)
    box.setObjectName("errorDialog")
    box.open()
    return box
