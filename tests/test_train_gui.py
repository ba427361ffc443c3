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


def test_panel_trains_in_subprocess_and_survives_a_crash(qtbot, tmp_path, monkeypatch):
    import sys

    import numpy as np

    import learning.predict
    from learning.corpus_reader import Corpus

    def in_this_process(*_a, **_k):
        raise AssertionError("the preview must not load the model in the GUI process")

    monkeypatch.setattr(learning.predict, "load_run", in_this_process)
    torch_before = "torch" in sys.modules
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
    qtbot.waitUntil(lambda: bool(panel.peek_curves), timeout=60000)   # predicted in its own process
    with Corpus(corpus) as c:
        first = c.select("val", role="speaker", subject=c.subjects()[0])[0]
        nod = c.array(first, "pose")[:, 0]
    assert np.allclose(panel.peek_curves[0].getData()[1], nod, atol=1e-4)   # the dashed truth is that utterance's nod
    assert len(panel.peek_curves[1].getData()[1]) == len(nod)
    qtbot.waitUntil(lambda: panel.peek_proc is None, timeout=60000)   # the last best weights previewed too
    assert torch_before or "torch" not in sys.modules
    assert panel.runs_list.count() == 1 and "best" in panel.runs_list.item(0).text()
    assert "done" in panel.info.text()
    # a trainer that fails (missing corpus) is reported; the panel keeps working
    panel.corpus_edit.setText(str(tmp_path / "missing.h5"))
    panel.start(tmp_path / "runs" / "r2")
    qtbot.waitUntil(lambda: panel.proc is None, timeout=60000)
    assert "corpus file not found" in panel.last_error
    assert win.messages


def test_selecting_a_run_loads_its_settings_and_idle_buttons(qtbot, tmp_path):
    """A listed run fills the form with its own settings; a finished run shows no ETA; Stop only while training."""
    import json

    corpus = make_corpus(tmp_path / "c.h5")
    run = tmp_path / "runs" / "r1"
    run.mkdir(parents=True)
    cfg = {"corpus": str(corpus), "model": "blstm", "subject": "B", "window": 61, "batch_size": 12, "patience": 7,
           "seed": 3, "lr": 0.002, "dropout": 0.25, "schedule": "thesis", "hidden": [8, 8], "val_stride": 2}
    (run / "config.json").write_text(json.dumps(cfg), encoding="utf-8")
    epochs = [{"event": "epoch", "train_loss": 1.0 - 0.1 * i, "val_loss": v, "epoch_time_s": 2.0, "lr": 0.002}
              for i, v in enumerate((0.9, 0.7, 0.8))]
    (run / "metrics.jsonl").write_text("\n".join(json.dumps(e) for e in epochs), encoding="utf-8")
    win = StandIn()
    qtbot.addWidget(win)
    panel = Panel(win)
    panel.corpus_edit.setText(str(corpus))
    panel.refresh_runs()
    assert not panel.stop_btn.isEnabled() and panel.start_btn.isEnabled() and not panel.resume_btn.isEnabled()
    panel.runs_list.setCurrentRow(0)
    assert panel.subject_edit.text() == "B" and panel.window_steps.value() == 61 and panel.batch.value() == 12
    assert panel.schedule.currentText() == "thesis" and panel.lr.value() == pytest.approx(0.002)
    assert "--hidden 8,8" in panel.extra.text()
    assert "ETA" not in panel.info.text() and "best val 0.7000 at epoch 2" in panel.info.text()
    assert panel.resume_btn.isEnabled() and not panel.stop_btn.isEnabled()
