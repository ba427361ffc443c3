"""Training panel offscreen: trains in a subprocess, streams curves, lists the run, survives a failed trainer."""

from __future__ import annotations

import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pytestqt")

from PySide6.QtWidgets import QWidget  # noqa: E402
from test_train_fixture import make_corpus  # noqa: E402

from app.gui.panels.training import Panel  # noqa: E402

pytestmark = pytest.mark.gui


class StandIn(QWidget):
    """The slice of the main window a panel uses."""

    project = None

    def __init__(self) -> None:
        super().__init__()
        self.messages: list[str] = []

    def status(self, text: str, ms: int = 0) -> None:
        self.messages.append(text)

    def show_error(self, e) -> None:
        self.messages.append(str(e))


def test_panel_trains_in_subprocess_and_survives_a_crash(qtbot, tmp_path):
    corpus = make_corpus(tmp_path / "c.h5")
    win = StandIn()
    qtbot.addWidget(win)
    panel = Panel(win)
    panel.corpus_edit.setText(str(corpus))
    panel.epochs.setValue(3)
    panel.window_steps.setValue(40)
    panel.extra.setText("--hidden 8,8 --max-windows 256 --val-stride 4 --threads 1")
    panel.start(tmp_path / "runs" / "r1")
    qtbot.waitUntil(lambda: panel.proc is None, timeout=60000)
    x, y = panel.val_curve.getData()
    assert list(x) == [1, 2, 3] and all(v > 0 for v in y)
    assert panel.peek_curves, "no prediction preview"
    assert panel.runs_list.count() == 1 and "best" in panel.runs_list.item(0).text()
    assert "done" in panel.info.text()
    # a trainer that fails (missing corpus) is reported; the panel keeps working
    panel.corpus_edit.setText(str(tmp_path / "missing.h5"))
    panel.start(tmp_path / "runs" / "r2")
    qtbot.waitUntil(lambda: panel.proc is None, timeout=60000)
    assert "corpus file not found" in panel.last_error
    assert win.messages
