"""Screenshot review: every panel, empty, filled (tracked tiny demo) and trained (a small trained project),
at 1400 x 900 and 1024 x 700.

The pictures go to a temporary folder; `scripts/screenshots.sh` sets HEADPOSE_SCREENSHOTS=docs/screenshots to
regenerate the committed ones. Beside writing them it reads every visible label and table cell: text that
does not fit its widget must carry a tooltip with the whole text, and every empty panel must say what is
missing (a hint, not a blank plot). The trained state also checks what the Review panel draws.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

pytest.importorskip("PySide6")
import trained_fixture  # noqa: E402
from PySide6.QtWidgets import QAbstractItemView, QApplication, QLabel, QTableWidget  # noqa: E402

from app.gui.widgets.tables import shows_full_text  # noqa: E402

SIZES = ((1400, 900), (1024, 700))
trained_project = trained_fixture.trained_project


@pytest.fixture
def out_dir(tmp_path) -> Path:
    """Where the pictures go: HEADPOSE_SCREENSHOTS (scripts/screenshots.sh), else a temporary folder."""
    return Path(os.environ["HEADPOSE_SCREENSHOTS"]) if os.environ.get("HEADPOSE_SCREENSHOTS") else tmp_path


def _slug(text: str) -> str:
    return text.lower().replace(" ", "-")


def _clipped_without_tooltip(page) -> list[str]:
    """Visible labels and table cells whose text is wider than their room and that have no tooltip."""
    bad = []
    for lab in page.findChildren(QLabel):
        if not lab.isVisible() or lab.wordWrap() or not lab.text() or lab.textFormat() == 1 or "<" in lab.text():
            continue
        if lab.fontMetrics().horizontalAdvance(lab.text()) > lab.contentsRect().width() + 1 and not lab.toolTip():
            bad.append(f"label {lab.text()!r}")
    for table in page.findChildren(QTableWidget):
        if not table.isVisible() or shows_full_text(table):
            continue
        fm = table.fontMetrics()
        for r in range(min(table.rowCount(), 40)):
            for c in range(table.columnCount()):
                item = table.item(r, c)
                if item is None or not item.text() or table.isColumnHidden(c):
                    continue
                room = table.columnWidth(c) - 8
                if fm.horizontalAdvance(item.text()) > room and not item.toolTip():
                    bad.append(f"{type(page).__name__} table cell {item.text()!r}")
    return bad


def _shoot(window, qtbot, state: str, out: Path) -> list[str]:
    """Save every tab at both sizes into `out`; the clipped texts found on the way."""
    out.mkdir(parents=True, exist_ok=True)
    problems = []
    for w, h in SIZES:
        window.resize(w, h)
        for i in range(window.tabs.count()):
            window.tabs.setCurrentIndex(i)
            getattr(window.tabs.widget(i), "wait_thumbnails", lambda: None)()   # pictures decoded off-thread
            getattr(window.tabs.widget(i), "wait_preview", lambda: None)()      # a run's preview (subprocess)
            for _ in range(3):
                QApplication.processEvents()
            name = window.tabs.tabText(i)
            assert window.grab().save(str(out / f"{_slug(name)}-{state}-{w}x{h}.png"))
            problems += [f"{name} {w}x{h}: {p}" for p in _clipped_without_tooltip(window.tabs.widget(i))]
    return problems



def test_empty_panels_say_what_is_missing(window, qtbot, out_dir):
    problems = _shoot(window, qtbot, "empty", out_dir)
    assert not problems, problems
    for i in range(window.tabs.count()):
        window.tabs.setCurrentIndex(i)
        QApplication.processEvents()
        page = window.tabs.widget(i)
        texts = " ".join(lab.text() for lab in page.findChildren(QLabel) if lab.isVisible()).lower()
        assert any(w in texts for w in ("open", "project", "run", "no ")), window.tabs.tabText(i)


def test_filled_panels_fit_their_text(window, qtbot, tracked_tiny_demo, out_dir):
    assert window.open_project(tracked_tiny_demo.root)
    qtbot.waitUntil(lambda: window.current_take is not None, timeout=10000)
    problems = _shoot(window, qtbot, "filled", out_dir)
    assert not problems, problems
    assert isinstance(window.pipeline.table, QAbstractItemView)


def test_trained_panels_show_the_result_and_fit_their_text(window, qtbot, trained_project, out_dir):
    assert window.open_project(trained_project.root)
    problems = _shoot(window, qtbot, "trained", out_dir)
    assert not problems, problems
    review = window.panels["Review"]
    assert {"ground truth", "prediction", "mean pose", "smooth random motion (5-95 %)"} <= set(review.curves)
    assert review.verdict_label.text().count("PASS") + review.verdict_label.text().count("FAIL") == 2
    assert (out_dir / "review-trained-1024x700.png").stat().st_size > 10_000
