"""The Corpus panel offscreen on the tiny demo project: filter the table, drag an in point on the waveform,
undo/redo (journalled), exclude, see planned splits equal the exported ones, export with progress and
cancel, distribution statistics and correlation tables against the corpus file."""

from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pytestqt")

from PySide6.QtCore import QPointF, Qt  # noqa: E402

from app.gui.main_window import MainWindow  # noqa: E402

pytestmark = pytest.mark.gui
FPS = 60000 / 1001


@pytest.fixture(scope="module")
def tiny_template(tmp_path_factory):
    """The tiny demo project without rendered media; its lavalier audio put in the store as ingest would, and its
    alignment as the project's TextGrids (standing in for the aligner: the panel reads no ground truth)."""
    from app.demo.truth import write_truth_textgrids
    from app.jobs.corpus import Settings
    from capture import groundtruth
    from capture.store import write_array
    from capture.synthetic import generate

    root = tmp_path_factory.mktemp("tiny") / "demo"
    p = generate(root, size="tiny", seed=0, render=False)
    gt = groundtruth.load(root)
    write_truth_textgrids(p, gt, Settings.for_project(p))
    with p.store.transaction() as f:
        for take, subjects in gt.audio.items():
            for s, x in subjects.items():
                write_array(f, f"takes/{take}/audio/{s}", np.asarray(x, np.float32), units="1", stage="ingest")
    p.close()
    return root


@pytest.fixture
def panel(qtbot, tiny_template, tmp_path):
    root = tmp_path / "demo"
    shutil.copytree(tiny_template, root)
    w = MainWindow()
    qtbot.addWidget(w)
    w.show()
    qtbot.waitExposed(w)
    assert w.open_project(root)
    w.show_panel("Corpus")
    return w, w.panels["Corpus"]


def _drag(qtbot, plot, x0_s: float, x1_s: float) -> None:
    """Drag with the mouse on a pyqtgraph plot from data x0 to x1 (at mid height)."""
    vb = plot.getPlotItem().vb
    y = float(np.mean(vb.viewRange()[1]))
    view = plot.viewport()
    a = plot.mapFromScene(vb.mapViewToScene(QPointF(x0_s, y)))
    b = plot.mapFromScene(vb.mapViewToScene(QPointF(x1_s, y)))
    qtbot.mousePress(view, Qt.MouseButton.LeftButton, pos=a)
    for k in range(1, 6):
        qtbot.mouseMove(view, pos=a + (b - a) * (k / 5))
    qtbot.mouseRelease(view, Qt.MouseButton.LeftButton, pos=b)


def test_filter_drag_in_point_undo_redo_exclude(qtbot, panel):
    from capture.groundtruth import load

    w, pn = panel
    gt = load(w.project.root)
    speakers_b = {u["id"] for u in gt.utterances if u["subject"] == "B" and u["role"] == "speaker"}
    pn.subject_filter.setCurrentText("B")
    pn.role_filter.setCurrentText("speaker")
    assert {r["id"] for r in pn.table.rows()} == speakers_b and len(speakers_b) >= 2
    pn.role_filter.setCurrentIndex(0)
    pn.subject_filter.setCurrentIndex(0)
    u = next(u for u in gt.utterances if u["role"] == "speaker" and u["transcript"])
    qtbot.keyClicks(pn.search, u["transcript"].split()[0].upper())
    assert u["id"] in {r["id"] for r in pn.table.rows()}
    assert all(u["transcript"].split()[0] in r["transcript"] for r in pn.table.rows())
    pn.search.clear()
    # select the speaker row: its waveform is the take's audio of the voice, handles at the in/out points
    assert pn.table.select(u["id"], u["subject"], "speaker")
    assert pn.current["id"] == u["id"]
    lo, hi = pn.region.getRegion()
    assert lo == pytest.approx(u["start_frame"] / FPS) and hi == pytest.approx(u["end_frame"] / FPS)
    t, a = pn.wave_curve.getData()
    x = gt.audio[u["take"]][u["subject"]]
    assert t[-1] == pytest.approx(len(x) / 16000, abs=0.01) and np.abs(a).max() == pytest.approx(np.abs(x).max())
    # the phone tier shows the voice's phones around the utterance (from the demo's alignment)
    want = [p for p in gt.phones[u["take"]][u["subject"]] if p[1] > lo - 0.6 and p[0] < hi + 0.6 and p[2] != "sil"]
    assert [p[2] for p in pn.phone_items if p[2] != "sil"] == [p[2] for p in want] and want
    # drag the in point with the mouse ~10 frames later: journalled, table and handles follow
    seq0 = w.project.journal.last_seq
    pn.wave_plot.resize(1000, 300)
    _drag(qtbot, pn.wave_plot, lo, lo + 10 / FPS)
    moved = pn.editor.row(u["id"], u["subject"])["start_frame"]
    assert abs(moved - (u["start_frame"] + 10)) <= 1 and moved != u["start_frame"]
    assert moved == pn.in_spin.value() and pn.region.getRegion()[0] == pytest.approx(moved / FPS)
    rec = list(w.project.journal.records(after=seq0))
    assert [r["args"]["changes"] for r in rec] == [{"start_frame": moved}]
    assert w.undo_stack.count() == 1
    # undo / redo: each is a journal record and the row follows
    w.undo_stack.undo()
    assert pn.editor.row(u["id"], u["subject"])["start_frame"] == u["start_frame"] == pn.in_spin.value()
    w.undo_stack.redo()
    assert pn.editor.row(u["id"], u["subject"])["start_frame"] == moved
    assert w.project.journal.last_seq == seq0 + 3
    # keyboard: X excludes it (the row and its derived listener row leave the corpus), Alt+Right nudges
    n_in = sum(r["included"] for r in pn.view)
    w.activateWindow()
    pn.table.setFocus()
    qtbot.waitUntil(pn.table.hasFocus, timeout=2000)
    qtbot.keyClick(pn.table, Qt.Key.Key_X)
    assert pn.editor.row(u["id"], u["subject"])["excluded"] is True
    assert sum(r["included"] for r in pn.view) == n_in - 2
    pn.included_filter.setCurrentText("left out")
    assert u["id"] in {r["id"] for r in pn.table.rows()}
    w.undo_stack.undo()
    assert sum(r["included"] for r in pn.view) == n_in
    pn.included_filter.setCurrentIndex(0)
    assert pn.table.select(u["id"], u["subject"], "speaker")
    qtbot.keyClick(pn.table, Qt.Key.Key_Right, Qt.KeyboardModifier.AltModifier)
    assert pn.editor.row(u["id"], u["subject"])["start_frame"] == moved + 1
    # a bad edit is refused with a dialog and changes nothing
    seq1 = w.project.journal.last_seq
    pn.out_spin.setValue(pn.in_spin.value())
    assert w.last_error is not None and "fewer than 2 frames" in w.last_error.text()
    assert w.project.journal.last_seq == seq1
    # derived listener rows follow their speaker row and cannot be edited alone
    assert pn.table.select(u["id"], "A" if u["subject"] == "B" else "B", "listener")
    assert pn.current["derived"] and not pn.exclude_button.isEnabled()
    # the edits survive a reopen (journal replayed into the store)
    root = w.project.root
    w.set_project(None)
    from capture.project import Project
    from capture.utterances import read_table

    rows = {(r["id"], r["subject"]): r for r in read_table(Project.open(root).store)}
    assert rows[(u["id"], u["subject"])]["start_frame"] == moved + 1


def test_export_progress_splits_distribution_correlation(qtbot, panel, monkeypatch):
    w, pn = panel
    out = w.project.root / "exports" / "mine.h5"
    # cancel: nothing is written
    assert pn.export_corpus(out)
    w.jobs.cancel()
    qtbot.waitUntil(lambda: not w.jobs.busy, timeout=30000)
    assert not out.exists()
    # exclude one speaker row first: the export reflects the journalled edit
    u = next(r for r in pn.view if r["role"] == "speaker" and r["included"])
    assert pn.table.select(u["id"], u["subject"], "speaker")
    pn.toggle_excluded()
    n_included = sum(r["included"] for r in pn.view)
    values = []
    w.jobs.bar.valueChanged.connect(values.append)
    monkeypatch.setattr("app.gui.panels.corpus.QFileDialog.getSaveFileName", lambda *a, **k: (str(out), ""))
    pn.export_button.click()
    qtbot.waitUntil(lambda: not w.jobs.busy, timeout=30000)
    qtbot.waitUntil(lambda: pn.corpus_path == out, timeout=5000)
    assert max(values) >= 990 and len(set(values)) >= 3  # progress went through the runner to the end
    with h5py.File(out, "r") as f:
        exported = {uid: g.attrs["split"] for uid, g in f["utterances"].items()}
        poses = {uid: g["pose"][()] for uid, g in f["utterances"].items()}
        subj = {uid: (g.attrs["subject"], g.attrs["role"]) for uid, g in f["utterances"].items()}
    assert len(exported) == n_included and f"{u['id']}-{u['subject']}-speaker" not in exported
    # the split view planned exactly what was exported (the held-out test set included)
    planned = {r["uid"]: r["split"] for r in pn.view if r["included"]}
    assert planned == exported and "test" in exported.values()
    test_rows = [i for i in range(pn.split_table.rowCount()) if pn.split_table.item(i, 0).text() == "test (held out)"]
    assert sum(int(pn.split_table.item(i, 3).text()) for i in test_rows) == list(exported.values()).count("test")
    # after the export the phone tier reads the TextGrid the job imported; the corpus one-hots agree with it
    from app.jobs.corpus import Settings, corpus_phones, textgrid_path
    from capture.textgrid import read_textgrid

    row = pn.current
    tg = read_textgrid(textgrid_path(w.project, row["take"], row["voice"], Settings.for_project(w.project))).phones
    lo, hi = pn.region.getRegion()
    assert pn.phone_items == [(a, b, lab) for a, b, lab in tg if b > lo - 0.6 and a < hi + 0.6 and lab.strip()]
    runs = corpus_phones(str(out), row["take"], row["voice"], FPS)
    assert len(runs) >= 3
    for a, b, lab in runs:
        mid = (a + b) / 2
        assert lab == next(p[2] for p in tg if p[0] <= mid < p[1]) or (lab == "sil" and not any(
            p[2].strip() and p[0] <= mid < p[1] for p in tg))
    # Tables 6.1/6.2: per subject and role, max/min/mean/std of nod, yaw, roll over the corpus frames (read
    # and drawn when the Distribution tab is shown)
    assert pn.stats_table.rowCount() == 0 and pn.corpus is not None and "pose_stats" not in pn.corpus
    pn.tabs.setCurrentWidget(pn.distribution_tab)
    key = ("A", "speaker")
    pose = np.concatenate([p for uid, p in sorted(poses.items()) if subj[uid] == key])
    r = next(i for i in range(pn.stats_table.rowCount()) if [pn.stats_table.item(i, j).text() for j in range(3)]
             == ["A", "speaker", "yaw"])
    assert [float(pn.stats_table.item(r, j).text()) for j in range(3, 7)] == pytest.approx(
        [pose[:, 1].max(), pose[:, 1].min(), pose[:, 1].mean(), pose[:, 1].std()], abs=0.006)
    x, y = pn.scatters[key].getData()
    np.testing.assert_allclose(np.sort(x), np.sort(pose[:, 1]), atol=1e-4)  # yaw across, nod up
    np.testing.assert_allclose(np.sort(y), np.sort(pose[:, 0]), atol=1e-4)
    # correlation tables in the background; energy vs nod mean r checked with numpy per utterance
    assert pn.compute_correlations()
    qtbot.waitUntil(lambda: bool(pn.correlation), timeout=30000)
    with h5py.File(out, "r") as f:
        rs = []
        for g in f["utterances"].values():
            if g.attrs["subject"] == "A" and g.attrs["role"] == "speaker":
                rs.append(np.corrcoef(g["energy"][:, 0], g["pose"][:, 0])[0, 1])
    row = next(i for i in range(pn.corr_table.rowCount()) if [pn.corr_table.item(i, j).text() for j in range(3)]
               == ["A", "energy", "Pearson r (mean)"])
    assert float(pn.corr_table.item(row, 3).text()) == pytest.approx(np.mean(rs), abs=0.0006)
    assert any(pn.corr_table.item(i, 2).text() == "CCA r (concatenated)" for i in range(pn.corr_table.rowCount()))


REPR_MARKS = ("{'", "[(", "': ", "True", "False", "None")


def _shown_texts(widget) -> list[str]:
    """Every label's text and every table cell's text under a widget."""
    from PySide6.QtWidgets import QLabel, QTableWidget

    texts = [lab.text() for lab in widget.findChildren(QLabel)]
    for tab in widget.findChildren(QTableWidget):
        texts += [tab.item(i, j).text() for i in range(tab.rowCount()) for j in range(tab.columnCount())
                  if tab.item(i, j) is not None]
    return texts


def test_split_summaries_read_as_text_not_python(panel, tmp_path):
    """The exported corpus and the planned splits are summarised as "train 30 · val 6 · test 5 utterances",
    never as a Python dict or list; no label or table cell of the filled panel shows a repr."""
    from test_train_fixture import make_corpus

    from app.jobs.corpus import UTTERANCE_DEFINITION, split_counts_text

    assert split_counts_text({"test": 5, "train": 30, "val": 6}) == "train 30 · val 6 · test 5 utterances"
    assert split_counts_text({"-": 2, "train": 1}) == "train 1 · no split 2 utterances"
    w, pn = panel
    path = make_corpus(tmp_path / "c.h5", n_utts=12, min_len=20, max_len=30, seed=2)
    pn.load_corpus(path)
    from learning.corpus_reader import Corpus

    with Corpus(path) as c:
        n = {s: sum(u.split == s for u in c.utterances.values()) for s in ("train", "val", "test")}
    assert f"train {n['train']} · val {n['val']} · test {n['test']} utterances" in pn.corpus_label.text()
    assert pn.corpus_label.toolTip() == UTTERANCE_DEFINITION
    planned = {}
    for r in pn.view:
        if r["included"]:
            planned[r["split"] or "-"] = planned.get(r["split"] or "-", 0) + 1
    assert pn.plan_label.text() == f"planned: {split_counts_text(planned)}"
    bad = [t for t in _shown_texts(pn) if any(m in t for m in REPR_MARKS)]
    assert not bad, bad
