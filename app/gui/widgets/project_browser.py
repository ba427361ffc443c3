"""Tree of the open project: rig (subjects, cameras, pairs), takes, utterances, per-stage status."""

from __future__ import annotations

from PySide6.QtCore import Signal
from PySide6.QtWidgets import QTreeWidget, QTreeWidgetItem, QWidget

from app.jobs.info import outline
from capture.project import Project

TAKE_ROLE = 1000


class ProjectBrowser(QTreeWidget):
    """Shows the project's structure; emits `take_selected(name)` when a take is chosen."""

    take_selected = Signal(str)

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self.setHeaderLabels(["Project", "Details"])
        self.setColumnWidth(0, 180)
        self.itemSelectionChanged.connect(self._selection)
        self.takes_item: QTreeWidgetItem | None = None

    def set_project(self, project: Project | None) -> None:
        """Rebuild the tree from the project's summary."""
        self.clear()
        self.takes_item = None
        if project is None:
            return
        info = outline(project)  # rig, takes, utterances, stages: no per-stream numbers
        rig = QTreeWidgetItem(self, ["Rig", f"{info['rig']['fps']} fps"])
        for s in info["rig"]["subjects"]:
            subj = QTreeWidgetItem(rig, [f"Subject {s['name']}", f"{len(s['cameras'])} cameras"])
            for c in s["cameras"]:
                QTreeWidgetItem(subj, [c, ""])
        QTreeWidgetItem(rig, ["Pairs", ", ".join(info["rig"]["pairs"])])
        b = info["rig"]["board"]
        QTreeWidgetItem(rig, ["Board", f"{b['inner_cols']}x{b['inner_rows']} inner, {b['square_mm']} mm"])
        self.takes_item = QTreeWidgetItem(self, ["Takes", str(len(info["takes"]))])
        for name, t in info["takes"].items():
            it = QTreeWidgetItem(self.takes_item, [name, f"{t['frames']} frames"])
            it.setData(0, TAKE_ROLE, name)
        utt = QTreeWidgetItem(self, ["Utterances", str(len(info["utterances"]))])
        for u in info["utterances"][:500]:
            QTreeWidgetItem(utt, [str(u.get("id", "")), f"{u.get('subject', '')} {u.get('role', '')} "
                                  f"{u.get('transcript', '')[:40]}"])
        stages = QTreeWidgetItem(self, ["Stages", ""])
        for k, v in info["stages"].items():
            QTreeWidgetItem(stages, [k, v])
        for item in (rig, self.takes_item, stages):
            item.setExpanded(True)
        self._tooltips(self.invisibleRootItem())
        self.resizeColumnToContents(0)

    def _tooltips(self, item: QTreeWidgetItem) -> None:
        """Every cell's whole text as its tooltip (a narrow dock cuts 'A_left-A_centre, …')."""
        for i in range(item.childCount()):
            child = item.child(i)
            for col in range(child.columnCount()):
                child.setToolTip(col, child.text(col))
            self._tooltips(child)

    def take_names(self) -> list[str]:
        """Names of the listed takes, in order."""
        if self.takes_item is None:
            return []
        return [self.takes_item.child(i).data(0, TAKE_ROLE) for i in range(self.takes_item.childCount())]

    def select_take(self, name: str) -> None:
        """Select a take's row (emits take_selected)."""
        if self.takes_item is None:
            return
        for i in range(self.takes_item.childCount()):
            child = self.takes_item.child(i)
            if child.data(0, TAKE_ROLE) == name:
                self.setCurrentItem(child)
                return

    def _selection(self) -> None:
        items = self.selectedItems()
        if items and items[0].data(0, TAKE_ROLE):
            self.take_selected.emit(items[0].data(0, TAKE_ROLE))
