"""Review panel driven offscreen: results, plots, tables, exports, animation and a study session."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("PySide6")
from test_animation import _face  # noqa: E402
from test_evaluate import _pairs  # noqa: E402

from app.gui.main_window import MainWindow  # noqa: E402
from learning.evaluate import evaluate_pairs  # noqa: E402
from learning.study import build_study, save_study  # noqa: E402


@pytest.fixture
def panel(qtbot, monkeypatch):
    w = MainWindow()
    qtbot.addWidget(w)
    p = w.panels["Review"]
    monkeypatch.setattr(p, "_reference_shape", lambda subject: _face())
    rng = np.random.default_rng(0)
    pairs = _pairs(rng, True, k=3)
    pairs[0].samples = np.stack([pairs[0].pred + rng.normal(0, 0.5, pairs[0].pred.shape) for _ in range(5)])
    pairs[0].audio = rng.normal(0, 0.1, int(len(pairs[0].truth) / 59.94 * 16000))
    p.load_result("blstm", evaluate_pairs(pairs, fps=59.94), pairs)
    return p


def test_tables_and_plots(panel, tmp_path):
    assert panel.utt_list.count() == 3 and panel.utt_list.currentRow() == 0
    items = panel.plot_items()
    assert len(items) >= 1 + 3 * 2 + 3 * 5       # audio, truth + prediction per axis, samples per axis
    assert panel.metrics_table.rowCount() == 1 + 6
    assert panel.metrics_table.item(0, 0).text() == "model"
    texts = [panel.compare_table.item(i, 0).text() for i in range(panel.compare_table.rowCount())]
    assert any("Ding et al. 2015" in t for t in texts) and any("best null" in t for t in texts)
    assert panel.export_plot(tmp_path / "p.png").stat().st_size > 1000
    assert "<svg" in (panel.export_plot(tmp_path / "p.svg")).read_text(encoding="utf-8")[:2000]
    panel.show_translation.setChecked(True)
    assert len(panel.plot_items()) > len(items)


def test_animation_play_and_export(panel, tmp_path, qtbot):
    import av

    panel.toggle_animation()
    assert panel.timer.isActive()
    qtbot.waitUntil(lambda: panel.anim_label.pixmap() is not None and not panel.anim_label.pixmap().isNull())
    panel.toggle_animation()
    assert not panel.timer.isActive()
    info = panel.export_animation(tmp_path / "a.mp4")
    with av.open(str(tmp_path / "a.mp4")) as c:
        assert len(c.streams.audio) == 1
        assert sum(1 for _ in c.decode(video=0)) == info["frames"] == len(panel.pairs["blstm"][0].truth)


def test_study_session_records_answers(panel, tmp_path):
    from app.gui.panels.review import StudySession
    from capture.animation import Panel as AnimPanel
    from capture.animation import write_animation

    ref = _face()
    pose = np.zeros((10, 6))
    for name in ("r.mp4", "f.mp4"):
        write_animation(tmp_path / name, [AnimPanel("", pose, ref)], ref, size=(80, 90))
    save_study(tmp_path / "study.json", build_study(["r.mp4"], ["f.mp4"], seed=1, repeats=2), seed=1)
    dlg = StudySession(panel, tmp_path / "study.json", participant="t")
    for _ in dlg.study["trials"]:
        dlg.answer("fake")          # says "fake" to everything: hit rate 1, false-alarm rate 1
    text = (tmp_path / "study_responses_t.csv").read_text()
    assert text.count("\n") == 5
    assert np.isfinite(dlg.result["d_prime"]) and abs(dlg.result["d_prime"]) < 1e-9
    dlg.close()


def test_small_sample_warning_is_visible(panel):
    panel.window_.show()
    assert panel.small_sample_label.isVisibleTo(panel) and "3 utterance(s)" in panel.small_sample_label.text()
    big = dict(panel.results["blstm"], small_sample=None)
    panel.load_result("big", big, panel.pairs["blstm"])
    assert not panel.small_sample_label.isVisibleTo(panel)


def test_animation_export_job_gets_plain_values(panel, tmp_path, qtbot, monkeypatch):
    """The export dialog reads the widgets on the GUI thread; the worker only gets arrays and numbers."""
    import threading

    import av
    from PySide6.QtCore import QObject

    import app.gui.panels.review as review

    seen = []
    real = review.write_animation_job

    def spy(ctx, path, inputs):
        flat = [inputs["reference"], inputs["audio"], inputs["fps"]] + [
            v for p in inputs["panels"] for v in vars(p).values()]
        seen.append((threading.current_thread() is threading.main_thread(),
                     [type(v).__name__ for v in flat if isinstance(v, QObject)]))
        return real(ctx, path, inputs)

    monkeypatch.setattr(review, "write_animation_job", spy)
    monkeypatch.setattr(review.QFileDialog, "getSaveFileName", lambda *a, **k: (str(tmp_path / "b.mp4"), ""))
    panel.utt_list.setCurrentRow(1)
    panel.export_animation_dialog()
    qtbot.waitUntil(lambda: not panel.window_.jobs.busy and bool(seen), timeout=60000)
    assert seen == [(False, [])]                      # off the GUI thread, no widget among its inputs
    with av.open(str(tmp_path / "b.mp4")) as c:
        assert sum(1 for _ in c.decode(video=0)) == len(panel.pairs["blstm"][1].truth)
