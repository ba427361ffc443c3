"""Corpus panel: curate utterances, see the planned splits, inspect the exported corpus, export it.

Utterance tab: the table (filters: subject, role, split, in corpus, text) and, for the selected row, the
waveform of its voice over the take with draggable in/out handles and the phone tier below. Every edit is an
undoable, journalled command. Splits tab: counts per split/subject/role for the seed (the held-out test set
tinted), export settings and "Export corpus…". Distribution tab: nod against yaw coloured by roll per subject
and role, and the per-axis statistics (max, min, mean, std). Correlation tab: Pearson and CCA tables.

Keys: X exclude/include, Alt+Left/Right move the in point one frame, Alt+Shift+Left/Right the out point,
Ctrl+F search, Ctrl+E export, Ctrl+Z / Ctrl+Shift+Z undo / redo, F1 this help.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtGui import QColor
from PySide6.QtWidgets import (
    QComboBox,
    QDoubleSpinBox,
    QFileDialog,
    QFormLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QSpinBox,
    QSplitter,
    QTableWidget,
    QTableWidgetItem,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from app.gui.corpus_commands import SetUtteranceCommand
from app.gui.panels.base import PanelBase
from app.gui.widgets.frame_viewer import waveform_envelope
from app.gui.widgets.legend import swatch
from app.gui.widgets.utterance_table import TEST_BRUSH, UtteranceTable
from app.jobs.corpus import (
    MAX_SCATTER,
    UTTERANCE_DEFINITION,
    corpus_distribution,
    correlations,
    load_corpus_view,
    split_counts_text,
)
from app.jobs.utterance_edit import Filter, UtteranceEditor, counts
from capture.rates import THESIS_FPS
from capture.utterance_edits import ROLES
from geometry.errors import InputError

RATE_HZ = 16000
MARGIN_S = 0.6
COLOUR_LEVELS = 64  # roll colours of the distribution plots
ROT = ("nod", "yaw", "roll")
SHORTCUTS = [("X", "exclude / include the selected utterance"), ("Alt+Left / Alt+Right", "in point ∓1 frame"),
             ("Alt+Shift+Left / Alt+Shift+Right", "out point ∓1 frame"), ("drag the handles", "move in / out"),
             ("Ctrl+F", "search"), ("Ctrl+E", "export corpus"), ("Ctrl+Z / Ctrl+Shift+Z", "undo / redo"),
             ("F1", "this help")]


# -- Qt-free helpers --------------------------------------------------------------------------------------
def _swatch(rgb: tuple[int, int, int], text: str, alpha: float = 1.0) -> str:
    """Rich text: a coloured square and its meaning."""
    return swatch(f"rgba({rgb[0]},{rgb[1]},{rgb[2]},{alpha})", text)


def wave_key_html() -> str:
    """The Utterance tab's colour key (waveform, the in/out span, phones, test rows of the table)."""
    return "&nbsp;&nbsp; ".join([
        _swatch((90, 140, 220), "audio of the row's voice"),
        _swatch((255, 200, 0), "the utterance: drag its edges to move the in / out points"),
        _swatch((150, 150, 150), "phone boundaries, labels between them"),
        _swatch((255, 170, 60), "table rows of the held-out test split", 0.5),
        "<span style='color: rgb(140,140,140)'>grey text</span>: left out of the corpus; <i>italic</i>: "
        "listener row derived from a speaker row"])


def roll_key_html() -> str:
    """The Distribution tab's key: axes and the roll colour scale of the scatter plots."""
    return ("yaw across, nod up (deg); colour = roll: " + _swatch((40, 90, 220), "negative")
            + "&nbsp; " + _swatch((235, 235, 235), "0°") + "&nbsp; " + _swatch((220, 50, 40), "positive")
            + " (linear within ±2°, logarithmic beyond)")


def roll_scale(roll_deg: np.ndarray, limit_deg: float = 2.0) -> np.ndarray:
    """Roll mapped for colouring: linear inside ±limit, logarithmic outside (so small rolls stay visible)."""
    r = np.asarray(roll_deg, float)
    a = np.abs(r)
    return np.where(a <= limit_deg, r, np.sign(r) * limit_deg * (1 + np.log(np.maximum(a, 1e-12) / limit_deg)))


def _item(value: Any, fmt: str = "{:.2f}") -> QTableWidgetItem:
    """A read-only table cell."""
    text = fmt.format(value) if isinstance(value, float) else str(value)
    it = QTableWidgetItem(text)
    it.setFlags(it.flags() & ~Qt.ItemFlag.ItemIsEditable)
    return it


def fill_table(table: QTableWidget, header: list[str], rows: list[list[Any]], fmt: str = "{:.2f}") -> None:
    """Replace a QTableWidget's content (floats written with `fmt`)."""
    table.clear()
    table.setColumnCount(len(header))
    table.setHorizontalHeaderLabels(header)
    table.setRowCount(len(rows))
    for i, r in enumerate(rows):
        for j, v in enumerate(r):
            table.setItem(i, j, _item(v, fmt))
    table.resizeColumnsToContents()


class Panel(PanelBase):
    """Utterance curation and the curated corpus."""

    HELP = ("<p><b>Table</b>: one row per utterance and subject; the split column is where the export will "
            "put it (drawn from the seed and fractions of the Splits tab).</p>"
            "<p><b>Utterance tab</b>: the row's voice over its take (x: take time in s, y: audio at full "
            "scale ±1), the utterance as a yellow span whose edges are the in / out points, and the phone "
            "tier under it.</p><p>" + wave_key_html().replace("&nbsp;&nbsp; ", "<br>") + "</p>"
            "<p><b>Splits &amp; export</b>: utterances and frames per split, subject and role; test rows tinted "
            "orange.</p><p><b>Distribution</b>: per subject and role, nod (up, deg) against yaw (across, deg), "
            "each point a frame, coloured by roll: " + roll_key_html() + "; each plot's title gives the roll "
            "at the ends of its scale. The table gives max, min, mean and std per axis in deg.</p>"
            "<p><b>Correlation</b>: Pearson r and CCA r between speech features and nod, yaw, roll.</p>")

    def __init__(self, window) -> None:
        super().__init__(window)
        self.editor: UtteranceEditor | None = None
        self.view: list[dict[str, Any]] = []
        self.splits: dict[str, str] = {}
        self.current: dict[str, Any] | None = None
        self.corpus: dict[str, Any] | None = None
        self.corpus_path: Path | None = None
        self.correlation: dict[str, Any] = {}
        self.phone_items: list[tuple] = []
        self._audio: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
        self._phones: dict[tuple[str, str], list[tuple]] = {}
        self._gt: Any = False  # False: not looked up yet
        self._distribution_stale = False  # the corpus changed while the Distribution tab was hidden
        self.fps = float(THESIS_FPS)
        self._build()
        window.take_changed.connect(self._take_changed)

    # -- layout ---------------------------------------------------------------------------------
    def _build(self) -> None:
        lay = QVBoxLayout(self)
        lay.addLayout(self._filter_bar())
        split = QSplitter(Qt.Orientation.Vertical)
        self.table = UtteranceTable()
        self.table.row_selected.connect(self.show_row)
        split.addWidget(self.table)
        self.tabs = QTabWidget()
        self.tabs.addTab(self._utterance_tab(), "Utterance")
        self.tabs.addTab(self._splits_tab(), "Splits && export")
        self.distribution_tab = self._distribution_tab()
        self.tabs.addTab(self.distribution_tab, "Distribution")
        self.tabs.addTab(self._correlation_tab(), "Correlation")
        self.tabs.currentChanged.connect(self._tab_changed)
        split.addWidget(self.tabs)
        split.setSizes([300, 500])
        lay.addWidget(split)
        self._shortcuts()

    def _filter_bar(self) -> QHBoxLayout:
        bar = QHBoxLayout()
        self.subject_filter = QComboBox()
        self.role_filter = QComboBox()
        self.role_filter.addItems(["any role", *ROLES])
        self.split_filter = QComboBox()
        self.split_filter.addItems(["any split", "train", "val", "test"])
        self.included_filter = QComboBox()
        self.included_filter.addItems(["all rows", "in corpus", "left out"])
        self.search = QLineEdit()
        self.search.setPlaceholderText("search transcript, id or scene (Ctrl+F)")
        self.search.setClearButtonEnabled(True)
        self.count_label = QLabel("")
        for w in (self.subject_filter, self.role_filter, self.split_filter, self.included_filter):
            w.currentIndexChanged.connect(lambda _: self.apply_filter())
            bar.addWidget(w)
        self.search.textChanged.connect(lambda _: self.apply_filter())
        bar.addWidget(self.search, 1)
        bar.addWidget(self.count_label)
        help_button = QPushButton("Shortcuts (F1)")
        help_button.clicked.connect(self.show_help)
        bar.addWidget(help_button)
        return bar

    def _utterance_tab(self) -> QWidget:
        w = QWidget()
        lay = QVBoxLayout(w)
        controls = QHBoxLayout()
        self.row_label = QLabel("select an utterance")
        self.in_spin, self.out_spin = QSpinBox(), QSpinBox()
        for s, tip in ((self.in_spin, "in point (take frame)"), (self.out_spin, "out point (take frame, exclusive)")):
            s.setRange(0, 10**8)
            s.setToolTip(tip)
            s.setKeyboardTracking(False)
        self.in_spin.valueChanged.connect(lambda v: self._spin_edit())
        self.out_spin.valueChanged.connect(lambda v: self._spin_edit())
        self.role_box = QComboBox()
        self.role_box.addItems(list(ROLES))
        self.role_box.activated.connect(lambda _: self.set_role(self.role_box.currentText()))
        self.exclude_button = QPushButton("Exclude (X)")
        self.exclude_button.clicked.connect(self.toggle_excluded)
        controls.addWidget(self.row_label, 1)
        for label, widget in (("In", self.in_spin), ("Out", self.out_spin), ("Role", self.role_box)):
            controls.addWidget(QLabel(label))
            controls.addWidget(widget)
        controls.addWidget(self.exclude_button)
        lay.addLayout(controls)
        self.wave_plot = pg.PlotWidget()
        self.wave_plot.setLabel("bottom", "take time", units="s")
        self.wave_plot.setLabel("left", "audio (full scale ±1)")
        self.wave_plot.getAxis("left").enableAutoSIPrefix(False)
        self.wave_plot.setMouseEnabled(x=True, y=False)
        self.wave_plot.addLegend(offset=(-5, 5))
        self.wave_curve = self.wave_plot.plot(pen=pg.mkPen((90, 140, 220)), name="voice's audio (min/max envelope)")
        self.region = pg.LinearRegionItem(values=(0, 1), movable=True, brush=pg.mkBrush(255, 200, 0, 50))
        self.region.setZValue(10)
        self.region.sigRegionChangeFinished.connect(self._region_finished)
        self.wave_plot.addItem(self.region)
        self.phone_plot = pg.PlotWidget()
        self.phone_plot.setMaximumHeight(70)
        self.phone_plot.getAxis("left").setStyle(showValues=False)
        self.phone_plot.getAxis("left").setTicks([[]])
        self.phone_plot.setLabel("left", "phones")
        for plot in (self.wave_plot, self.phone_plot):  # equal axis widths keep the two time axes aligned
            plot.getAxis("left").setWidth(48)
        self.phone_plot.setXLink(self.wave_plot)
        self.phone_plot.setYRange(0, 1)
        self.phone_plot.setMouseEnabled(x=True, y=False)
        self.phone_lines = self.phone_plot.plot(pen=pg.mkPen((150, 150, 150)), connect="pairs")
        self.phone_texts: list[pg.TextItem] = []
        lay.addWidget(self.wave_plot, 4)
        lay.addWidget(self.phone_plot, 1)
        self.wave_key = QLabel(wave_key_html())
        self.wave_key.setWordWrap(True)
        lay.addWidget(self.wave_key)
        self._set_row_controls(None)
        return w

    def _splits_tab(self) -> QWidget:
        w = QWidget()
        lay = QHBoxLayout(w)
        form = QFormLayout()
        self.seed_spin = QSpinBox()
        self.seed_spin.setRange(0, 2**31 - 1)
        self.test_spin, self.val_spin = QDoubleSpinBox(), QDoubleSpinBox()
        for s in (self.test_spin, self.val_spin):
            s.setRange(0.0, 0.9)
            s.setSingleStep(0.05)
            s.setDecimals(2)
        for s in (self.seed_spin, self.test_spin, self.val_spin):
            s.valueChanged.connect(lambda _: self.refresh_rows())
        self.pose_box = QComboBox()
        self.pose_box.addItems(["auto", "store", "groundtruth"])
        self.pose_box.setToolTip("pose from reconstruction (store) or a demo project's ground truth")
        self.preset_box = QComboBox()
        self.preset_box.addItems(["thesis", "greenwood2018"])
        form.addRow("Split seed", self.seed_spin)
        form.addRow("Held-out test fraction", self.test_spin)
        form.addRow("Validation fraction (of the rest)", self.val_spin)
        form.addRow("Pose from", self.pose_box)
        form.addRow("Feature preset", self.preset_box)
        self.export_button = QPushButton("Export corpus… (Ctrl+E)")
        self.export_button.clicked.connect(self.export_dialog)
        form.addRow(self.export_button)
        self.corpus_label = QLabel("no corpus exported yet")
        self.corpus_label.setWordWrap(True)
        form.addRow(self.corpus_label)
        lay.addLayout(form, 1)
        self.split_table = QTableWidget()
        self.plan_label = QLabel("")
        self.plan_label.setWordWrap(True)
        self.plan_label.setToolTip(UTTERANCE_DEFINITION)
        right = QVBoxLayout()
        right.addWidget(self.plan_label)
        right.addWidget(self.split_table, 1)
        lay.addLayout(right, 2)
        return w

    def _distribution_tab(self) -> QWidget:
        w = QWidget()
        lay = QHBoxLayout(w)
        self.scatter_view = pg.GraphicsLayoutWidget()
        self.scatters: dict[tuple[str, str], pg.ScatterPlotItem] = {}
        self.stats_table = QTableWidget()
        left = QVBoxLayout()
        legend = QLabel(roll_key_html())
        legend.setToolTip("Each plot scales its colours to its own largest roll (named in its title)")
        legend.setWordWrap(True)
        left.addWidget(self.scatter_view, 1)
        left.addWidget(legend)
        lay.addLayout(left, 3)
        lay.addWidget(self.stats_table, 2)
        return w

    def _correlation_tab(self) -> QWidget:
        w = QWidget()
        lay = QVBoxLayout(w)
        top = QHBoxLayout()
        self.corr_role = QComboBox()
        self.corr_role.addItems(["speaker", "listener"])
        self.corr_button = QPushButton("Compute (Tables 4.1–4.3)")
        self.corr_button.clicked.connect(self.compute_correlations)
        top.addWidget(QLabel("Rows of role"))
        top.addWidget(self.corr_role)
        top.addWidget(self.corr_button)
        top.addStretch(1)
        lay.addLayout(top)
        self.corr_table = QTableWidget()
        lay.addWidget(self.corr_table)
        return w

    def _shortcuts(self) -> None:
        keys = {"X": self.toggle_excluded, "Alt+Left": lambda: self.nudge(0, -1), "Alt+Right": lambda: self.nudge(0, 1),
                "Alt+Shift+Left": lambda: self.nudge(1, -1), "Alt+Shift+Right": lambda: self.nudge(1, 1),
                "Ctrl+F": self.search.setFocus, "Ctrl+E": self.export_dialog, "F1": self.show_help}
        self.add_shortcuts(keys)

    def help_keys(self) -> list[tuple[str, str]]:
        """The keys listed in the F1 help (mouse gestures included)."""
        return list(SHORTCUTS)

    # -- project --------------------------------------------------------------------------------
    def set_project(self, project) -> None:
        """Load a newly opened project's utterances and corpus; nothing of the previous one stays drawn."""
        self.editor, self.current, self.corpus, self.corpus_path, self.correlation = None, None, None, None, {}
        self.wave_curve.setData([], [])
        self.phone_lines.setData([], [])
        for t in self.phone_texts:
            self.phone_plot.removeItem(t)
        self.phone_texts, self.phone_items = [], []
        self.corpus_label.setText("no corpus exported yet")
        self._audio, self._phones, self._gt = {}, {}, False
        self.subject_filter.blockSignals(True)
        self.subject_filter.clear()
        self.subject_filter.addItem("any subject")
        if project is not None:
            from app.jobs import corpus

            self.fps = float(project.config.rig.frame_rate)
            self.subject_filter.addItems([s.name for s in project.config.rig.subjects])
            st = corpus.Settings.for_project(project)
            for s, v in ((self.seed_spin, int(st.seed)), (self.test_spin, float(st.test_fraction)),
                         (self.val_spin, float(st.val_fraction))):
                s.blockSignals(True)
                s.setValue(v)
                s.blockSignals(False)
            self.preset_box.setCurrentText(st.preset)
            self.editor = UtteranceEditor(project)
            last = corpus.load(project)
            if last is not None:
                self.load_corpus(last.corpus)
        self.subject_filter.blockSignals(False)
        self.refresh_rows()
        self.refresh_distribution()
        fill_table(self.corr_table, [], [])
        self._set_row_controls(None)
        if project is not None and self.window_.current_take:  # loaded after the take was chosen (lazy)
            self._take_changed(self.window_.current_take)

    def _take_changed(self, take: str) -> None:
        """Follow the project browser: show the first row of that take unless one is shown already."""
        if self.current is not None and self.current["take"] == take:
            return
        row = next((r for r in self.table.rows() if r["take"] == take), None)
        if row is not None:
            self.table.select(row["id"], row["subject"], row["role"])

    def load_corpus(self, path: str | Path) -> None:
        """Read an exported corpus for the distribution view (a damaged file is reported, not fatal)."""
        try:
            self.corpus = load_corpus_view(Path(path))
        except (OSError, KeyError, InputError) as e:
            self.corpus = None
            self.window_.status(f"cannot read corpus {path}: {e}")
            return
        self.corpus_path = Path(path)
        self._phones = {}
        n = len(self.corpus["utterances"])
        split_n: dict[str, int] = {}
        for m in self.corpus["utterances"].values():
            split_n[m.split] = split_n.get(m.split, 0) + 1
        self.corpus_label.setText(f"corpus {path}: {split_counts_text(split_n)} ({n} in all)")
        self.corpus_label.setToolTip(UTTERANCE_DEFINITION)

    # -- the table ------------------------------------------------------------------------------
    def current_filter(self) -> Filter:
        """The filter the bar describes."""
        subj = self.subject_filter.currentText() if self.subject_filter.currentIndex() > 0 else None
        role = self.role_filter.currentText() if self.role_filter.currentIndex() > 0 else None
        split = self.split_filter.currentText() if self.split_filter.currentIndex() > 0 else None
        inc = {0: None, 1: True, 2: False}[self.included_filter.currentIndex()]
        return Filter(subject=subj, role=role, split=split, included=inc, text=self.search.text())

    def refresh_rows(self) -> None:
        """Recompute the view rows and planned splits, then the table and the split counts."""
        if self.editor is None:
            self.view, self.splits = [], {}
        else:
            self.splits = self.editor.plan_splits(self.seed_spin.value(), self.test_spin.value(),
                                                  self.val_spin.value())
            self.view = self.editor.view_rows(self.splits)
        self.apply_filter()
        self.refresh_split_counts()

    def apply_filter(self) -> None:
        """Show the rows that pass the filters, keeping the selection where possible."""
        f = self.current_filter()
        rows = [r for r in self.view if f.accepts(r)]
        keep = (self.current["id"], self.current["subject"]) if self.current else None
        self.table.blockSignals(True)
        self.table.set_rows(rows)
        found = keep is not None and self.table.select(*keep, self.current["role"])
        self.table.blockSignals(False)
        if self.current is not None:
            fresh = next((r for r in self.view if (r["id"], r["subject"], r["role"]) ==
                          (self.current["id"], self.current["subject"], self.current["role"])), None)
            if fresh is not None:
                self.current = fresh
                self._set_row_controls(fresh)
            elif not found:
                self.current = None
                self._set_row_controls(None)
        total = sum(r["included"] for r in self.view)
        self.count_label.setText(f"{len(rows)} of {len(self.view)} rows · {total} in corpus")

    def refresh_split_counts(self) -> None:
        """Counts per split / subject / role; the held-out test rows tinted."""
        c = counts(self.view, self.fps)
        rows = [["test (held out)" if k[0] == "test" else k[0], k[1], k[2], int(v["utterances"]),
                 int(v["frames"]), float(v["seconds"])] for k, v in c.items()]
        fill_table(self.split_table, ["Split", "Subject", "Role", "Utterances", "Frames", "Seconds"], rows)
        per_split: dict[str, int] = {}
        for k, v in c.items():
            per_split[k[0]] = per_split.get(k[0], 0) + int(v["utterances"])
        self.plan_label.setText(f"planned: {split_counts_text(per_split)}" if per_split else "")
        for i, r in enumerate(rows):
            if r[0].startswith("test"):
                for j in range(len(r)):
                    self.split_table.item(i, j).setBackground(TEST_BRUSH)

    # -- the selected utterance -----------------------------------------------------------------
    def show_row(self, row: dict[str, Any] | None) -> None:
        """Show one row: waveform of its voice over the take, in/out handles, phone tier."""
        self.current = row
        self._set_row_controls(row)
        if row is None or self.window_.project is None:
            return
        voice = row.get("voice") or row["subject"]
        try:
            t, a = self.waveform(row["take"], voice)
        except Exception as e:  # noqa: BLE001 - no waveform is not fatal; the table still works
            t, a = np.zeros(0), np.zeros(0)
            self.window_.status(f"no waveform for {row['take']} {voice}: {e}")
        self.wave_curve.setData(t, a)
        a_s, b_s = row["start_frame"] / self.fps, row["end_frame"] / self.fps
        self.wave_plot.setXRange(max(0.0, a_s - MARGIN_S), b_s + MARGIN_S, padding=0)
        self._draw_phones(row["take"], voice, a_s - MARGIN_S, b_s + MARGIN_S)

    def _set_row_controls(self, row: dict[str, Any] | None) -> None:
        """Spin boxes, role, exclude button and handles follow `row` (disabled for derived rows)."""
        editable = row is not None and not row.get("derived")
        for w in (self.in_spin, self.out_spin, self.role_box, self.exclude_button):
            w.setEnabled(editable)
            w.blockSignals(True)
        self.region.setMovable(editable)
        if row is None:
            self.row_label.setText("select an utterance")
        else:
            take = self.window_.project.config.takes.get(row["take"]) if self.window_.project else None
            n = int(take.frames) if take is not None and take.frames else 10**8
            self.in_spin.setValue(row["start_frame"])
            self.out_spin.setValue(row["end_frame"])
            self.in_spin.setMaximum(n)
            self.out_spin.setMaximum(n)
            self.role_box.setCurrentText(row["role"])
            self.exclude_button.setText("Include (X)" if row.get("excluded") else "Exclude (X)")
            note = " · follows its speaker row (edit that one)" if row.get("derived") else ""
            self.row_label.setText(f"{row['uid']} · {row['split'] or 'not in corpus'} · “{row['transcript']}”{note}")
            self.region.blockSignals(True)
            self.region.setBounds((0, n / self.fps))
            self.region.setRegion((row["start_frame"] / self.fps, row["end_frame"] / self.fps))
            self.region.blockSignals(False)
        for w in (self.in_spin, self.out_spin, self.role_box, self.exclude_button):
            w.blockSignals(False)

    def waveform(self, take: str, subject: str) -> tuple[np.ndarray, np.ndarray]:
        """(time_s, amplitude) envelope of a subject's audio over a take (the audio the export reads)."""
        key = (take, subject)
        if key not in self._audio:
            from app.jobs.corpus import take_audio

            x = take_audio(self.window_.project, take, subject)
            self._audio[key] = waveform_envelope(np.asarray(x, np.float32), RATE_HZ, 6000)
        return self._audio[key]

    def phones(self, take: str, subject: str) -> list[tuple]:
        """Phone intervals of a take's voice: its TextGrid, else the exported corpus (app/jobs/corpus.py)."""
        key = (take, subject)
        if key not in self._phones:
            from app.jobs.corpus import take_phone_intervals

            self._phones[key] = take_phone_intervals(self.window_.project, take, subject, self.corpus_path)
        return self._phones[key]

    def _draw_phones(self, take: str, subject: str, lo_s: float, hi_s: float) -> None:
        """Boundaries and labels of the phones overlapping [lo_s, hi_s]."""
        for t in self.phone_texts:
            self.phone_plot.removeItem(t)
        self.phone_texts = []
        try:
            ivs = self.phones(take, subject)
        except InputError as e:
            ivs = []
            self.window_.status(str(e))
        self.phone_items = [iv for iv in ivs if iv[1] > lo_s and iv[0] < hi_s and iv[2].strip()]
        xs = np.array([[a, a, b, b] for a, b, _ in self.phone_items]).ravel()
        ys = np.tile([0.0, 1.0], 2 * len(self.phone_items))
        self.phone_lines.setData(xs, ys)
        for a, b, lab in self.phone_items:
            t = pg.TextItem(lab, anchor=(0.5, 0.5), color=(220, 220, 220))
            t.setPos((a + b) / 2, 0.5)
            self.phone_plot.addItem(t)
            self.phone_texts.append(t)

    # -- edits ----------------------------------------------------------------------------------
    def edit(self, changes: dict[str, Any], text: str) -> bool:
        """Push one undoable, journalled edit of the selected row; False (and a dialog) when refused."""
        row = self.current
        if self.editor is None or row is None or row.get("derived"):
            return False
        try:
            self.editor.validate(row["id"], row["subject"], **changes)
        except InputError as e:
            self.window_.show_error(e)
            self._set_row_controls(row)
            return False
        self.window_.undo_stack.push(SetUtteranceCommand(self.editor, row["id"], row["subject"], changes,
                                                         self._edited, text))
        return True

    def _edited(self, uid: str, subject: str, seq: int) -> None:
        """After an edit or its undo: the row, splits and counts follow; the status bar says it is saved."""
        row = self.editor.row(uid, subject)
        if self.current is None or (self.current["id"], self.current["subject"]) != (uid, subject):
            self.current = {**row, "derived": False}
        else:
            self.current = {**self.current, **row}
        self.refresh_rows()
        self.window_.status(f"{uid} {subject}: saved (journal #{seq})")

    def _region_finished(self, *_: Any) -> None:
        a_s, b_s = self.region.getRegion()
        self._move_to(int(round(a_s * self.fps)), int(round(b_s * self.fps)), "move in/out points")

    def _spin_edit(self) -> None:
        self._move_to(self.in_spin.value(), self.out_spin.value(), "set in/out points")

    def _move_to(self, a: int, b: int, text: str) -> None:
        row = self.current
        if row is None or (a, b) == (row["start_frame"], row["end_frame"]):
            return
        changes = {}
        if a != row["start_frame"]:
            changes["start_frame"] = a
        if b != row["end_frame"]:
            changes["end_frame"] = b
        self.edit(changes, text)

    def nudge(self, which: int, frames: int) -> None:
        """Move the in (0) or out (1) point of the selected row by `frames`."""
        if self.current is None:
            return
        a, b = self.current["start_frame"], self.current["end_frame"]
        self._move_to(a + frames * (which == 0), b + frames * (which == 1), "nudge in/out point")

    def toggle_excluded(self) -> None:
        """Exclude the selected row from the corpus, or include it again."""
        if self.current is not None:
            ex = not self.current.get("excluded")
            self.edit({"excluded": ex}, "exclude utterance" if ex else "include utterance")

    def set_role(self, role: str) -> None:
        """Change the selected row's role."""
        if self.current is not None and role != self.current["role"]:
            self.edit({"role": role}, f"role {role}")

    # -- export, distribution, correlation ------------------------------------------------------
    def export_dialog(self) -> None:
        """Ask where to write the corpus, then export it."""
        project = self.window_.project
        if project is None:
            self.window_.show_error("Open a project first.")
            return
        from app.jobs.corpus import default_out

        default = str(self.corpus_path or default_out(project))
        path, _ = QFileDialog.getSaveFileName(self, "Export corpus", default, "HDF5 corpus (*.h5)")
        if path:
            self.export_corpus(path)

    def export_corpus(self, out: str | Path | None = None) -> bool:
        """Apply the journal to the store, then run the export job with progress and cancel."""
        project = self.window_.project
        if project is None or self.editor is None:
            return False
        from app.jobs.corpus import default_out

        out = Path(out) if out else default_out(project)
        if self.window_.jobs.busy:  # the flush below writes store.h5, which a running job may be reading
            self.window_.status("Another job is running; cancel it first (Esc).")
            return False
        try:
            self.editor.flush()
        except Exception as e:  # noqa: BLE001 - e.g. a full disk: say so, the journal still holds the edits
            self.window_.show_error(e)
            return False
        pose = self.pose_box.currentText()
        overrides = {"seed": self.seed_spin.value(), "test_fraction": self.test_spin.value(),
                     "val_fraction": self.val_spin.value(), "preset": self.preset_box.currentText(),
                     "pose_source": pose}
        from app.gui.commands import RunStageCommand

        return self.window_.start_stage(RunStageCommand("corpus", overrides={**overrides, "out": str(out)},
                                                        title="Export corpus"), on_done=self._exported)

    def _exported(self, result) -> None:
        self.load_corpus(result.corpus)
        self._phones = {}
        self.refresh_distribution()
        if self.current is not None:
            self.show_row(self.current)
        self.window_.status(f"corpus written: {result.utterances} utterances -> {result.corpus}")

    def _tab_changed(self, _index: int) -> None:
        """Draw the distribution when its tab is shown and the corpus changed since it was last drawn."""
        if self._distribution_stale:
            self.refresh_distribution()

    def refresh_distribution(self) -> None:
        """Nod vs yaw coloured by roll per subject and role; Tables 6.1/6.2 statistics beside them. Only while
        the Distribution tab is shown (the corpus's pose is read then, once): else it is marked stale."""
        self._distribution_stale = self.tabs.currentWidget() is not self.distribution_tab
        if self._distribution_stale:
            return
        self.scatter_view.clear()
        self.scatters = {}
        rows = []
        if self.corpus is not None and "pose_stats" not in self.corpus:
            self.corpus.update(corpus_distribution(Path(self.corpus["path"]), self.corpus["utterances"]))
        if self.corpus is not None:
            cmap = pg.ColorMap([0.0, 0.5, 1.0], [(40, 90, 220), (235, 235, 235), (220, 50, 40)])
            for i, ((subject, role), pose) in enumerate(self.corpus["pose"].items()):
                self._scatter(i, subject, role, pose, cmap)
                st = self.corpus["pose_stats"][(subject, role)]  # over every frame, not the plotted sample
                for j, axis in enumerate(ROT):
                    rows.append([subject, role, axis, float(st.maximum[j]), float(st.minimum[j]),
                                 float(st.mean[j]), float(st.std[j]), st.frames])
        fill_table(self.stats_table, ["Subject", "Role", "Axis (deg)", "Max", "Min", "Mean", "Std", "Frames"], rows)

    def _scatter(self, i: int, subject: str, role: str, pose: np.ndarray, cmap: pg.ColorMap) -> None:
        """One Fig. 6.3 plot: yaw (x) against nod (y), colour = roll (linear in ±2°, log beyond)."""
        step = max(1, len(pose) // MAX_SCATTER)
        p = pose[::step]
        c = roll_scale(p[:, 2])
        lim = max(float(np.abs(c).max()), 1e-6)
        # a palette of COLOUR_LEVELS shared brushes: pyqtgraph renders one symbol image per distinct brush, so
        # a brush per point cost a rendered image per point (~90 MB and 30 s for 32 000 points)
        palette = [pg.mkBrush(QColor(*map(int, col)))
                   for col in cmap.map(np.linspace(0.0, 1.0, COLOUR_LEVELS), mode="byte")]
        level = np.rint((c / lim + 1) / 2 * (COLOUR_LEVELS - 1)).astype(int)
        roll_max = float(np.abs(p[:, 2]).max()) if len(p) else 0.0
        plot = self.scatter_view.addPlot(row=i // 2, col=i % 2,
                                         title=f"{subject} {role}: colour = roll, ends at ±{roll_max:.1f}°")
        plot.setLabel("bottom", "yaw", units="deg")
        plot.setLabel("left", "nod", units="deg")
        sp = pg.ScatterPlotItem(p[:, 1], p[:, 0], size=4, pen=None, brush=[palette[k] for k in level])
        plot.addItem(sp)
        self.scatters[(subject, role)] = sp

    def compute_correlations(self) -> bool:
        """Run the correlation tables over the exported corpus in the background."""
        if self.corpus_path is None:
            self.window_.show_error(InputError("no corpus exported yet", hint="export the corpus first (Ctrl+E)"))
            return False
        return self.window_.run_job(correlations, str(self.corpus_path), self.corr_role.currentText(),
                                    title="Correlation tables", on_done=self._show_correlations)

    def _show_correlations(self, rep: dict[str, Any]) -> None:
        self.correlation = rep
        rows = []
        for subject, r in rep.items():
            for feat, t in r["pearson"].items():
                for stat in ("mean", "best"):
                    rows.append([subject, feat, f"Pearson r ({stat})" if stat == "mean" else "best |r|",
                                 *[float(t[a][stat]) if a in t else "" for a in ROT], ""])
            for feat, t in r["cca"].items():
                if t:
                    rows.append([subject, feat, "CCA r (per-utterance mean)", "", "", "", float(t["mean"])])
                    rows.append([subject, feat, "CCA r (concatenated)", "", "", "", float(t["conc"])])
        fill_table(self.corr_table, ["Subject", "Feature", "Statistic", "Nod", "Yaw", "Roll", "Nod·yaw·roll"],
                   rows, "{:.3f}")
