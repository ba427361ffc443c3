"""The prompter: a window for the speaker, made to fill a second screen, showing the current line large.

It shows whose turn it is, the line, its style and what comes next. `mirrored` flips it left-right for a
beam-splitter prompter (the glass shows the screen mirrored). The operator's keys (Next / Retake / Skip)
work in this window too, so a presenter remote that sends Right / PageDown drives the session.
"""

from __future__ import annotations

from collections.abc import Callable

from PySide6.QtCore import QRectF, Qt
from PySide6.QtGui import QColor, QFont, QGuiApplication, QKeyEvent, QPainter, QPaintEvent
from PySide6.QtWidgets import QWidget

KEYS = {Qt.Key.Key_Space: "next", Qt.Key.Key_Right: "next", Qt.Key.Key_PageDown: "next", Qt.Key.Key_Return: "next",
        Qt.Key.Key_R: "retake", Qt.Key.Key_Left: "retake", Qt.Key.Key_PageUp: "retake", Qt.Key.Key_S: "skip"}


class PrompterWindow(QWidget):
    """Large text of the current line for the speaker; mirrored on request."""

    def __init__(self, on_key: Callable[[str], None] | None = None) -> None:
        super().__init__(None, Qt.WindowType.Window)
        self.setWindowTitle("Prompter")
        self.setObjectName("prompter")
        self.on_key = on_key
        self.mirrored = False
        self.speaker = ""
        self.text = "The session has not started."
        self.style = ""
        self.upcoming = ""
        self.setMinimumSize(480, 270)

    def show_line(self, speaker: str, text: str, style: str = "", upcoming: str = "") -> None:
        """Put a line up (speaker, text, style, and the next line in small print)."""
        self.speaker, self.text, self.style, self.upcoming = speaker, text, style, upcoming
        self.update()

    def set_mirrored(self, on: bool) -> None:
        """Flip left-right (for a beam splitter)."""
        self.mirrored = bool(on)
        self.update()

    def place_on_second_screen(self) -> None:
        """Fill the second screen when there is one (full screen); otherwise a normal window here."""
        screens = QGuiApplication.screens()
        if len(screens) > 1:
            self.setGeometry(screens[1].geometry())
            self.showFullScreen()
        else:
            self.resize(960, 540)
            self.show()

    def keyPressEvent(self, event: QKeyEvent) -> None:  # noqa: N802 - Qt override
        """Next / Retake / Skip from the speaker's side (or a presenter remote)."""
        action = KEYS.get(event.key())
        if action and self.on_key:
            self.on_key(action)
        elif event.key() == Qt.Key.Key_Escape and self.isFullScreen():
            self.showNormal()
        else:
            super().keyPressEvent(event)

    def paintEvent(self, event: QPaintEvent) -> None:  # noqa: N802 - Qt override
        """Black background, the speaker and style on top, the line as large as fits, the next line below."""
        p = QPainter(self)
        p.fillRect(self.rect(), QColor("black"))
        if self.mirrored:
            p.translate(self.width(), 0)
            p.scale(-1, 1)
        w, h = self.width(), self.height()
        p.setPen(QColor("#f0c040"))
        head = QFont(self.font())
        head.setPixelSize(max(14, h // 16))
        p.setFont(head)
        tag = f"{self.speaker}" + (f"  ·  {self.style}" if self.style else "")
        p.drawText(QRectF(0.05 * w, 0.03 * h, 0.9 * w, 0.12 * h), Qt.AlignmentFlag.AlignLeft, tag)
        p.setPen(QColor("white"))
        body = QFont(self.font())
        size = max(18, h // 7)
        box = QRectF(0.05 * w, 0.17 * h, 0.9 * w, 0.6 * h)
        flags = Qt.AlignmentFlag.AlignCenter | Qt.TextFlag.TextWordWrap
        while size > 18:
            body.setPixelSize(size)
            p.setFont(body)
            if p.boundingRect(box, flags, self.text).height() <= box.height():
                break
            size -= 4
        body.setPixelSize(size)
        p.setFont(body)
        p.drawText(box, flags, self.text)
        if self.upcoming:
            small = QFont(self.font())
            small.setPixelSize(max(12, h // 22))
            p.setFont(small)
            p.setPen(QColor("#909090"))
            p.drawText(QRectF(0.05 * w, 0.82 * h, 0.9 * w, 0.15 * h), flags, f"next: {self.upcoming}")
        p.end()
