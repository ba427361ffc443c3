"""Undoable utterance edits (QUndoCommand): each redo/undo is one journalled set_utterance edit."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from PySide6.QtGui import QUndoCommand

from app.jobs.utterance_edit import UtteranceEditor

Notify = Callable[[str, str, int], None]  # (utterance id, subject, journal seq)


class SetUtteranceCommand(QUndoCommand):
    """Change columns of one utterance row (in/out points, excluded, role); undo restores the old values."""

    def __init__(self, editor: UtteranceEditor, uid: str, subject: str, changes: dict[str, Any],
                 notify: Notify, text: str = "edit utterance") -> None:
        super().__init__(f"{text} ({uid} {subject})")
        row = editor.row(uid, subject)
        self.editor, self.uid, self.subject, self.notify = editor, uid, subject, notify
        self.new = dict(changes)
        self.old = {k: row[k] for k in changes}

    def redo(self) -> None:
        self.notify(self.uid, self.subject, self.editor.set(self.uid, self.subject, **self.new))

    def undo(self) -> None:
        self.notify(self.uid, self.subject, self.editor.set(self.uid, self.subject, **self.old))
