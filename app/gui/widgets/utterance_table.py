"""A sortable table of utterance rows (dicts from app.jobs.utterance_edit): the held-out test set is tinted,
rows left out of the corpus are greyed, derived listener rows are in italics."""

from __future__ import annotations

from typing import Any

from PySide6.QtCore import QAbstractTableModel, QModelIndex, QSortFilterProxyModel, Qt, Signal
from PySide6.QtGui import QBrush, QColor, QFont
from PySide6.QtWidgets import QAbstractItemView, QTableView, QWidget

from capture.rates import THESIS_FPS

FPS = float(THESIS_FPS)
COLUMNS: list[tuple[str, str]] = [
    ("id", "Id"), ("take", "Take"), ("subject", "Subject"), ("role", "Role"), ("voice", "Voice"),
    ("start_frame", "In (frame)"), ("end_frame", "Out (frame)"), ("duration_s", "Dur (s)"), ("split", "Split"),
    ("included", "In corpus"), ("transcript", "Transcript"),
]
TEST_BRUSH = QBrush(QColor(255, 170, 60, 70))
GREY_BRUSH = QBrush(QColor(140, 140, 140))


def cell(row: dict[str, Any], key: str) -> Any:
    """The value shown in column `key` (sortable: numbers stay numbers)."""
    if key == "duration_s":
        return round((row["end_frame"] - row["start_frame"]) / FPS, 2)
    if key == "included":
        return "yes" if row["included"] else "no"
    if key == "split":
        return "test (held out)" if row.get("split") == "test" else row.get("split", "")
    return row.get(key, "")


class UtteranceModel(QAbstractTableModel):
    """Rows of the utterance view as a Qt model."""

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.rows: list[dict[str, Any]] = []

    def set_rows(self, rows: list[dict[str, Any]]) -> None:
        """Replace every row."""
        self.beginResetModel()
        self.rows = list(rows)
        self.endResetModel()

    def rowCount(self, parent: QModelIndex = QModelIndex()) -> int:  # noqa: N802, B008 - Qt API
        return 0 if parent.isValid() else len(self.rows)

    def columnCount(self, parent: QModelIndex = QModelIndex()) -> int:  # noqa: N802, B008 - Qt API
        return 0 if parent.isValid() else len(COLUMNS)

    def headerData(self, section: int, orientation: Qt.Orientation, role: int = Qt.ItemDataRole.DisplayRole):  # noqa: N802
        if role == Qt.ItemDataRole.DisplayRole and orientation == Qt.Orientation.Horizontal:
            return COLUMNS[section][1]
        return None

    def data(self, index: QModelIndex, role: int = Qt.ItemDataRole.DisplayRole):
        if not index.isValid():
            return None
        row = self.rows[index.row()]
        key = COLUMNS[index.column()][0]
        if role == Qt.ItemDataRole.DisplayRole:
            return cell(row, key)
        if role == Qt.ItemDataRole.UserRole:
            return row
        if role == Qt.ItemDataRole.BackgroundRole and row.get("split") == "test":
            return TEST_BRUSH
        if role == Qt.ItemDataRole.ForegroundRole and not row["included"]:
            return GREY_BRUSH
        if role == Qt.ItemDataRole.FontRole and row.get("derived"):
            f = QFont()
            f.setItalic(True)
            return f
        if role == Qt.ItemDataRole.ToolTipRole and row.get("derived"):
            return "listener row derived from the speaker row: it follows the speaker's in/out points"
        return None


class UtteranceTable(QTableView):
    """Table view over an UtteranceModel; emits `row_selected(dict)` for the current row."""

    row_selected = Signal(object)

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.model_ = UtteranceModel(self)
        self.proxy = QSortFilterProxyModel(self)
        self.proxy.setSourceModel(self.model_)
        self.setModel(self.proxy)
        self.setSortingEnabled(True)
        self.sortByColumn(0, Qt.SortOrder.AscendingOrder)
        self.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.verticalHeader().setVisible(False)
        self.horizontalHeader().setStretchLastSection(True)
        self.selectionModel().currentRowChanged.connect(self._current_changed)

    def set_rows(self, rows: list[dict[str, Any]], keep: tuple[str, str] | None = None) -> None:
        """Show `rows`; re-select the row with (uid, subject) `keep` if it is still there."""
        self.model_.set_rows(rows)
        if keep is not None:
            self.select(*keep)

    def rows(self) -> list[dict[str, Any]]:
        """Rows in display (sorted) order."""
        return [self.proxy.index(i, 0).data(Qt.ItemDataRole.UserRole) for i in range(self.proxy.rowCount())]

    def select(self, uid: str, subject: str, role: str | None = None) -> bool:
        """Make the row of utterance `uid` and `subject` (and `role`) current."""
        for i, r in enumerate(self.rows()):
            if r["id"] == uid and r["subject"] == subject and (role is None or r["role"] == role):
                self.selectRow(i)
                self.setCurrentIndex(self.proxy.index(i, 0))
                self.scrollTo(self.proxy.index(i, 0))
                return True
        return False

    def current_row(self) -> dict[str, Any] | None:
        """The selected row, or None."""
        idx = self.currentIndex()
        return idx.data(Qt.ItemDataRole.UserRole) if idx.isValid() else None

    def _current_changed(self, current: QModelIndex, _previous: QModelIndex) -> None:
        if current.isValid():
            self.row_selected.emit(current.data(Qt.ItemDataRole.UserRole))
