"""Tables that fit: full text in a tooltip wherever a cell is elided, resizable columns that are remembered."""

from __future__ import annotations

from PySide6.QtCore import QEvent, QObject, QSettings, Slot
from PySide6.QtWidgets import QAbstractItemView, QHeaderView, QStyledItemDelegate, QTableView, QToolTip, QWidget


class ElidedToolTipDelegate(QStyledItemDelegate):
    """Draws cells as usual (elided on the right) and shows the whole text as a tooltip when it was cut."""

    def helpEvent(self, event, view, option, index) -> bool:  # noqa: N802 - Qt override
        """A tooltip with the cell's own tooltip, or its full text when that does not fit the cell."""
        if event is None or event.type() != QEvent.Type.ToolTip:
            return super().helpEvent(event, view, option, index)
        tip = index.data(3)                                   # Qt.ToolTipRole
        text = str(index.data() or "")
        if not tip and text and option.fontMetrics.horizontalAdvance(text) > option.rect.width() - 6:
            tip = text
        if tip:
            QToolTip.showText(event.globalPos(), str(tip), view)
            return True
        QToolTip.hideText()
        return True


class _WidthMemory(QObject):
    """Saves a header's column widths under one settings key; dies with the header (a child of it)."""

    def __init__(self, header: QHeaderView, settings: QSettings, key: str) -> None:
        super().__init__(header)
        self.header, self.settings, self.key = header, settings, key
        header.sectionResized.connect(self.save)

    @Slot()
    def save(self) -> None:
        """Remember the header's state (widths, order); nothing while the header is being destroyed."""
        try:
            self.settings.setValue(self.key, self.header.saveState())
        except RuntimeError:                    # the table is going away: its last widths are already saved
            pass


def shows_full_text(view: QAbstractItemView) -> bool:
    """Whether a cut cell of `view` shows its whole text on hover (the delegate is installed)."""
    return isinstance(view.itemDelegate(), ElidedToolTipDelegate)


def fit_tables(root: QWidget, settings: QSettings, prefix: str) -> int:
    """Give every table under `root` elided-text tooltips and interactive, remembered column widths."""
    n = 0
    for i, view in enumerate(root.findChildren(QTableView)):
        view.setItemDelegate(ElidedToolTipDelegate(view))
        if view.property("keep_columns"):          # a table that lays out its own columns
            continue
        header = view.horizontalHeader()
        header.setSectionResizeMode(QHeaderView.ResizeMode.Interactive)
        header.setStretchLastSection(True)
        key = f"columns/{prefix}/{view.objectName() or i}"
        saved = settings.value(key)
        if saved is not None:
            header.restoreState(saved)
        _WidthMemory(header, settings, key)
        n += 1
    return n
