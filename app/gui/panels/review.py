"""Review panel: held-out predictions vs truth over the audio, samples, metrics beside nulls, animation, study.

Pick a run (found under <project>/models/runs or added by hand) and Evaluate: the run's held-out split is
predicted and scored in a background job (learning.evaluate). Then pick an utterance: nod / yaw / roll (and
translation) in real units over the time-domain audio, N generative samples with their spread, the metrics
table with every null beside the model, and a comparison across runs and against published numbers.
The 2D animation (truth | prediction) plays in the panel, with sound when Qt Multimedia imports, and
exports to .mp4 with audio. A forced-choice real-vs-fake study session runs from a manifest.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt, QTimer
from PySide6.QtGui import QBrush, QColor, QImage, QKeySequence, QPixmap, QShortcut
from PySide6.QtWidgets import (
    QCheckBox,
    QComboBox,
    QDialog,
    QFileDialog,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QPushButton,
    QSpinBox,
    QSplitter,
    QTableWidget,
    QTableWidgetItem,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from app.gui.panels.base import PanelBase

AXES = ("nod (deg)", "yaw (deg)", "roll (deg)", "tx (mm)", "ty (mm)", "tz (mm)")
TRUTH_PEN, PRED_PEN, NULL_PEN, MEAN_PEN = (30, 30, 30), (220, 80, 30), (49, 130, 189), (117, 107, 177)
BAND_BRUSH, LOSE_BG = (158, 202, 225, 110), (253, 224, 221)
POSE_ONLY = "pose only: the face is the neutral mean"
ROW_METRICS = [("rmse_deg", "RMSE deg"), ("rmse_deg_centred", "RMSE centred"), ("cca_per_utterance", "CCA (utt.)"),
               ("rmse_mm", "RMSE mm"), ("mean_angular_speed_deg_s", "speed deg/s")]


def _bgr_to_pixmap(img: np.ndarray) -> QPixmap:
    """A QPixmap of a BGR uint8 image."""
    rgb = np.ascontiguousarray(img[..., ::-1])
    h, w = rgb.shape[:2]
    return QPixmap.fromImage(QImage(rgb.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy())


def _cell(v: Any) -> str:
    """Table text of a number."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return "—" if v is None else str(v)
    return "—" if not np.isfinite(f) else f"{f:.3f}"


class Panel(PanelBase):
    """The Review panel."""

    title = "Review"
    HELP = ("<p><b>Trajectories</b>: the chosen utterance, x: utterance time in s; the top strip is its audio, "
            "then one plot per axis (nod, yaw, roll in deg; tx, ty, tz in mm when shown): ground truth black, "
            "prediction orange, the best null (pooled CCA) blue dashed, the mean pose purple dotted, and a "
            "light-blue band where smooth random motion falls (5-95 %); for a CVAE up to 10 samples thin "
            "orange and a shaded band of ±2σ over samples. Beside the plot: the pooled margins over the best "
            "null and their permutation p-values; above it, one verdict line per run.</p>"
            "<p><b>Metrics</b>: the utterance's scores for the model and each null baseline; the "
            "comparison table pools every utterance and sets published numbers beside them.</p>"
            "<p><b>Animation</b>: ground truth and prediction as posed face meshes side by side, with the "
            "utterance's sound; export writes an .mp4 with audio. A side whose face PCA coefficients are known "
            "(the corpus's for the truth, a joint model's own prediction) moves its mouth and face through the "
            "subject's shape model; a side without them is written 'pose only: the face is the neutral "
            "mean'.</p>")

    def __init__(self, window) -> None:
        super().__init__(window)
        self.results: dict[str, dict] = {}
        self.pairs: dict[str, list] = {}
        self._overfit: dict[str, dict | None] = {}
        self._anim_frames: Iterator[np.ndarray] | None = None   # frames drawn as the timer asks for them
        self._player = None
        self._build()

    # -- layout ---------------------------------------------------------------------------------
    def _build(self) -> None:
        lay = QVBoxLayout(self)
        top = QHBoxLayout()
        self.run_box = QComboBox()
        self.run_box.setToolTip("Training run to review (models/runs/<name>)")
        self.run_box.currentTextChanged.connect(self._run_selected)
        add = QPushButton("Add run…")
        add.clicked.connect(self._add_run_dialog)
        self.split_box = QComboBox()
        self.split_box.addItems(["test", "val", "train"])
        self.split_box.setToolTip("Corpus split: test is the held-out set never used in training")
        self.samples_spin = QSpinBox()
        self.samples_spin.setRange(1, 500)
        self.samples_spin.setValue(100)
        self.samples_spin.setToolTip("Samples per utterance for a CVAE (thesis §6.6 drew 100)")
        self.eval_button = QPushButton("Evaluate")
        self.eval_button.setToolTip("Predict the split and score it beside every null (Ctrl+E)")
        self.eval_button.clicked.connect(self.evaluate_selected)
        self.add_shortcuts({"Ctrl+E": self.evaluate_selected})
        for w in (QLabel("Run"), self.run_box, add, QLabel("Split"), self.split_box, QLabel("Samples"),
                  self.samples_spin, self.eval_button):
            top.addWidget(w)
        top.addStretch(1)
        lay.addLayout(top)
        self.small_sample_label = QLabel("")
        self.small_sample_label.setWordWrap(True)
        self.small_sample_label.setStyleSheet("color: #b00000; font-weight: bold;")
        self.small_sample_label.setToolTip("Few held-out utterances or seconds: the scores may not generalise")
        self.small_sample_label.setVisible(False)
        lay.addWidget(self.small_sample_label)
        self.verdict_label = QLabel("")
        self.verdict_label.setWordWrap(True)
        self.verdict_label.setToolTip("One line per evaluated run: how it stands against every null baseline")
        lay.addWidget(self.verdict_label)

        split = QSplitter(Qt.Orientation.Horizontal)
        self.utt_list = QListWidget()
        self.utt_list.setToolTip("Held-out utterances of the evaluated run")
        self.utt_list.currentRowChanged.connect(self.show_utterance)
        split.addWidget(self.utt_list)
        self.tabs = QTabWidget()
        split.addWidget(self.tabs)
        split.setStretchFactor(1, 4)
        lay.addWidget(split, 1)

        plots = QWidget()
        pl = QVBoxLayout(plots)
        opts = QHBoxLayout()
        self.show_translation = QCheckBox("translation")
        self.show_translation.toggled.connect(lambda _: self.show_utterance(self.utt_list.currentRow()))
        self.show_samples = QCheckBox("samples")
        self.show_samples.setChecked(True)
        self.show_samples.toggled.connect(lambda _: self.show_utterance(self.utt_list.currentRow()))
        png = QPushButton("Export PNG…")
        png.clicked.connect(lambda: self.export_plot_dialog("png"))
        svg = QPushButton("Export SVG…")
        svg.clicked.connect(lambda: self.export_plot_dialog("svg"))
        for w in (self.show_translation, self.show_samples, png, svg):
            opts.addWidget(w)
        opts.addStretch(1)
        pl.addLayout(opts)
        self.plot = pg.GraphicsLayoutWidget()
        self.plot.setBackground("w")
        beside = QHBoxLayout()
        beside.addWidget(self.plot, 1)
        self.margins_label = QLabel("")
        self.margins_label.setWordWrap(True)
        self.margins_label.setFixedWidth(230)
        self.margins_label.setAlignment(Qt.AlignmentFlag.AlignTop | Qt.AlignmentFlag.AlignLeft)
        self.margins_label.setToolTip("Pooled over every utterance: margin over the best null (positive: ahead "
                                      "of every null) and the permutation p-value")
        beside.addWidget(self.margins_label)
        pl.addLayout(beside, 1)
        self.curves: dict[str, Any] = {}      # what the first axis draws, by legend name (tests read it)
        self.tabs.addTab(plots, "Trajectories")

        self.metrics_table = QTableWidget()
        self.metrics_table.setToolTip("This utterance: the model and every null baseline, scored the same way")
        self.tabs.addTab(self.metrics_table, "Metrics vs nulls")
        self.compare_table = QTableWidget()
        self.compare_table.setToolTip("Runs side by side and the published numbers, each with how computed")
        self.tabs.addTab(self.compare_table, "Comparison")

        anim = QWidget()
        al = QVBoxLayout(anim)
        row = QHBoxLayout()
        self.play_button = QPushButton("Play animation")
        self.play_button.clicked.connect(self.toggle_animation)
        export = QPushButton("Export video…")
        export.clicked.connect(self.export_animation_dialog)
        study = QPushButton("Study session…")
        study.clicked.connect(self.study_dialog)
        self.sound_label = QLabel("")
        self.readout_box = QCheckBox("nod / yaw / roll readout")
        self.readout_box.setToolTip("Write each panel's angles (deg) on the frame")
        self.readout_box.toggled.connect(lambda _: self.show_first_frame())
        for w in (self.play_button, export, study, self.readout_box, self.sound_label):
            row.addWidget(w)
        row.addStretch(1)
        al.addLayout(row)
        self.anim_label = QLabel("Evaluate a run, pick an utterance, then play.")
        self.anim_label.setWordWrap(True)
        self.anim_caption = ""                # what the frame says about the face (tests read it)
        self.anim_captions: list[str] = []    # the same, per panel (truth, prediction)
        self.anim_scene = None                # what the tab draws: projected points and mesh edges
        self.anim_panels: list = []           # and the panels' poses and per-frame shapes
        self.anim_label.setAlignment(Qt.AlignmentFlag.AlignCenter)
        al.addWidget(self.anim_label, 1)
        self.tabs.addTab(anim, "Animation")
        self.timer = QTimer(self)
        self.timer.timeout.connect(self._next_anim_frame)

    # -- runs -----------------------------------------------------------------------------------
    def set_project(self, project) -> None:
        """List the project's runs (and forget everything shown of the previous project)."""
        self.run_box.clear()
        self.results.clear()
        self.pairs.clear()
        self._overfit = {}
        self.verdict_label.setText("")
        self.margins_label.setText("")
        self.utt_list.clear()
        self.metrics_table.clear()
        self.metrics_table.setRowCount(0)
        self.small_sample_label.setVisible(False)
        self._stop_animation()
        self._hint("No evaluation shown yet: pick a run above and press Evaluate (Ctrl+E).")
        if project is None:
            return
        from app.jobs import evaluate, train

        for name, run_dir in train.runs(project).items():
            self.run_box.addItem(name, run_dir)
        last = evaluate.load(project)  # the project's stored evaluation, shown again as it was
        if last is None:
            return
        self._overfit = {n: evaluate.overfit_of(r.get("run", "")) for n, r in last.results.items()}
        for name, result in last.results.items():
            self.load_result(name, result, last.pairs(name), select=False)
        newest = last.newest()
        if newest is not None:
            self.run_box.setCurrentText(newest)
            self._fill_utterances(newest)

    def _add_run_dialog(self) -> None:
        d = QFileDialog.getExistingDirectory(self, "Run folder (with config.json)")
        if d:
            self.run_box.addItem(Path(d).name, d)
            self.run_box.setCurrentIndex(self.run_box.count() - 1)

    def _run_selected(self, name: str) -> None:
        if name in self.results:
            self._fill_utterances(name)

    def evaluate_selected(self) -> None:
        """Start the evaluation job of the selected run."""
        run_dir = self.run_box.currentData()
        if not run_dir:
            self.window_.status("No run: train one in the Training panel or add a run folder.")
            return
        from app.gui.commands import RunStageCommand
        from app.jobs import evaluate

        try:
            corpus = evaluate.run_corpus(run_dir)
        except Exception as e:  # noqa: BLE001 - shown as a dialog
            self.window_.show_error(e)
            return
        name = self.run_box.currentText()
        st = evaluate.Settings(runs=[run_dir], corpus=corpus, split=self.split_box.currentText(),
                               samples=self.samples_spin.value())

        def shown(res) -> None:
            key = evaluate.run_names([run_dir], None).popitem()[0]
            self._overfit[name] = evaluate.overfit_of(run_dir)
            self.load_result(name, res.results[key], res.pairs(key))

        self.window_.start_stage(RunStageCommand("evaluate", st, title=f"evaluate {name}"), on_done=shown)

    def load_result(self, name: str, result: dict, pairs: list, select: bool = True) -> None:
        """Show an evaluation result (also used by tests and after the job); other runs' results stay."""
        self.results[name] = result
        self.pairs[name] = pairs
        if self.run_box.findText(name) < 0:
            self.run_box.addItem(name, result.get("run", ""))
        if select:
            self.run_box.setCurrentText(name)
            self._fill_utterances(name)
        self._fill_comparison()
        self._fill_verdicts()

    def verdict_lines(self) -> dict[str, str]:
        """One line per shown run: PASS/FAIL, the verdict against the nulls, and its overfit flag."""
        from learning.evaluate import verdict

        out = {}
        for name, r in self.results.items():
            v = r["summary"].get("verdict") or verdict(r["summary"])
            flag = self._overfit.get(name)
            out[name] = (f"{name}: {'PASS' if v['pass'] else 'FAIL'} — {v['line']}"
                         + (f"; overfit: {flag['reason']}" if flag else ""))
        return out

    def _fill_verdicts(self) -> None:
        self.verdict_label.setText("\n".join(self.verdict_lines().values()))

    def _fill_margins(self, name: str) -> None:
        """Beside the plot: pooled margins over the best null with permutation p-values, and chance."""
        s = self.results[name]["summary"]
        lines = [f"{name}, pooled over {self.results[name]['n_utterances']} utterances:"]
        perm = s.get("permutation", {})
        for key, label, unit in (("cca_pooled", "CCA pooled", ""), ("rmse_deg", "RMSE", " deg"),
                                 ("cca_per_utterance", "CCA per utt.", "")):
            m = s["margins"].get(key)
            if not m or not m["best_null"]:
                continue
            p = perm.get(key, {}).get("p")
            lines.append(f"{label}: margin {m['margin']:+.3f}{unit} over {m['best_null']}"
                         + (f", p = {p:.3g}" if p is not None and np.isfinite(p) else ""))
        sr = s.get("smooth_random_cca_per_utterance")
        if sr:
            lines.append(f"chance: smooth random motion, per-utterance CCA {sr['mean']:.2f} (95th pct "
                         f"{sr['p95']:.2f})")
        if self._overfit.get(name):
            lines.append(f"overfit: {self._overfit[name]['reason']}")
        self.margins_label.setText("\n\n".join(lines))

    def _current(self) -> tuple[dict | None, Any]:
        name = self.run_box.currentText()
        row = self.utt_list.currentRow()
        if name not in self.results or row < 0:
            return None, None
        return self.results[name], self.pairs[name][row]

    def _fill_utterances(self, name: str) -> None:
        small = self.results[name].get("small_sample")
        self.small_sample_label.setText(f"Warning: {small['message']}" if small else "")
        self.small_sample_label.setVisible(bool(small))
        from learning.evaluate import null_wins

        self.utt_list.clear()
        for u in self.results[name]["utterances"]:
            wins = null_wins(u)
            self.utt_list.addItem(("⚠ " if wins else "") + f"{u['uid']}  ({u['frames']} frames)")
            if wins:
                it = self.utt_list.item(self.utt_list.count() - 1)
                it.setBackground(QBrush(QColor(*LOSE_BG)))
                it.setToolTip(f"a null wins here: {', '.join(wins)} scored it at least as well as the model")
        self._fill_margins(name)
        if self.utt_list.count():
            self.utt_list.setCurrentRow(0)

    # -- plots ----------------------------------------------------------------------------------
    def show_utterance(self, row: int) -> None:
        """Plot the utterance and fill its metrics table."""
        res, pair = self._current()
        self.plot.clear()
        self._stop_animation()
        if res is None:
            self._hint("No evaluation shown yet: pick a run above and press Evaluate (Ctrl+E)."
                       if self.run_box.count() else "No trained run in this project yet: train one in the "
                       "Training panel, or add a run folder.")
            return
        fps = float(res["fps"])
        truth, pred = np.asarray(pair.truth, float), np.asarray(pair.pred, float)
        n = min(len(truth), len(pred))
        t = np.arange(n) / fps
        first = None
        legend = pg.LegendItem(colCount=3, offset=None)   # a row of its own above the plots: never over data
        self.plot.addItem(legend, row=0, col=0)
        self._legend = legend                               # held: the layout keeps no Python reference
        self._legend_proxies: list = []
        if pair.audio is not None and len(pair.audio):
            from app.gui.widgets.frame_viewer import waveform_envelope

            tw, aw = waveform_envelope(np.asarray(pair.audio, float), 16000)
            p = self.plot.addPlot(row=1, col=0)
            p.plot(tw, aw, pen=pg.mkPen((150, 150, 150)))
            p.setLabel("left", "audio")
            p.setMaximumHeight(90)
            _plain_axes(p)
            first = p
        dims = min(truth.shape[1], 6 if self.show_translation.isChecked() else 3)
        base = 2
        self.curves = {}
        nulls = {k: np.asarray(v, float) for k, v in (pair.nulls or {}).items()}
        for k in range(dims):
            p = self.plot.addPlot(row=base + k, col=0)
            p.setLabel("left", AXES[k])
            _plain_axes(p)
            drawn = self._draw_axis(p, t, n, k, truth, pred, pair, nulls)
            if k == 0:
                self.curves = drawn
                for label, item in drawn.items():
                    legend.addItem(_legend_sample(item, self._legend_proxies), label)
            if first is not None:
                p.setXLink(first)
            first = first or p
        if first is not None:
            p.setLabel("bottom", "utterance time (s)")
        self._fill_metrics(res["utterances"][row])
        self.show_first_frame()

    def _draw_axis(self, p, t: np.ndarray, n: int, k: int, truth: np.ndarray, pred: np.ndarray, pair,
                   nulls: dict[str, np.ndarray]) -> dict[str, Any]:
        """One axis: chance band, samples, best null, mean pose, truth and prediction; {legend name: item}."""
        drawn: dict[str, Any] = {}
        if "smooth_random_lo" in nulls and "smooth_random_hi" in nulls:
            lo = pg.PlotDataItem(t, nulls["smooth_random_lo"][:n, k])
            hi = pg.PlotDataItem(t, nulls["smooth_random_hi"][:n, k])
            self._legend_proxies += [lo, hi]     # the band's edges, held while it is drawn
            band = pg.FillBetweenItem(lo, hi, brush=pg.mkBrush(*BAND_BRUSH))
            p.addItem(band)
            drawn["smooth random motion (5-95 %)"] = band
        if pair.samples is not None and self.show_samples.isChecked() and len(pair.samples) > 1:
            s = np.asarray(pair.samples, float)[:, :n, k]
            lo = pg.PlotDataItem(t, s.mean(0) - 2 * s.std(0))
            hi = pg.PlotDataItem(t, s.mean(0) + 2 * s.std(0))
            self._legend_proxies += [lo, hi]
            p.addItem(pg.FillBetweenItem(lo, hi, brush=pg.mkBrush(230, 150, 60, 60)))
            for j in range(min(len(s), 10)):
                c = p.plot(t, s[j], pen=pg.mkPen((230, 150, 60, 90), width=1))
                if j == 0:
                    drawn[f"samples ({min(len(s), 10)} of {len(s)}; band ±2σ)"] = c
        for key, seq in nulls.items():
            if key.startswith("best:"):
                drawn[f"best null: {key[5:]}"] = p.plot(t, seq[:n, k], pen=pg.mkPen(
                    NULL_PEN, width=1.5, style=Qt.PenStyle.DashLine))
        if "mean_pose" in nulls:
            drawn["mean pose"] = p.plot(t, nulls["mean_pose"][:n, k], pen=pg.mkPen(
                MEAN_PEN, width=1.5, style=Qt.PenStyle.DotLine))
        drawn["ground truth"] = p.plot(t, truth[:n, k], pen=pg.mkPen(TRUTH_PEN, width=2))
        drawn["prediction"] = p.plot(t, pred[:n, k], pen=pg.mkPen(PRED_PEN, width=2))
        return drawn

    def _hint(self, text: str) -> None:
        """Say in the plot area what is missing (instead of blank white axes)."""
        self.plot.clear()
        self.plot.addLabel(text, row=0, col=0, color=(90, 90, 90))

    def plot_items(self) -> list:
        """The curves currently drawn (for tests)."""
        return [it for ci in self.plot.ci.items for it in getattr(ci, "listDataItems", lambda: [])()]

    def _fill_metrics(self, u: dict) -> None:
        rows = [("model", u["metrics"])] + list(u["nulls"].items())
        tab = self.metrics_table
        tab.clear()
        tab.setRowCount(len(rows))
        tab.setColumnCount(len(ROW_METRICS) + 1)
        tab.setHorizontalHeaderLabels(["sequence"] + [h for _, h in ROW_METRICS])
        model = u["metrics"]
        for i, (name, m) in enumerate(rows):
            tab.setItem(i, 0, QTableWidgetItem(name))
            for j, (k, _) in enumerate(ROW_METRICS):
                item = QTableWidgetItem(_cell(m.get(k)))
                if i and _null_wins_on(k, m.get(k), model.get(k)):
                    item.setBackground(QBrush(QColor(*LOSE_BG)))
                    item.setToolTip(f"{name} scores {_cell(m.get(k))}, the model {_cell(model.get(k))}: the null wins")
                tab.setItem(i, j + 1, item)
        tab.resizeColumnsToContents()

    def _fill_comparison(self) -> None:
        from app.jobs.report import PUBLISHED

        tab = self.compare_table
        rows = []
        for name, r in self.results.items():
            s = r["summary"]
            rows.append([f"{name} (this workstation)", s.get("cca_per_utterance"), s.get("cca_pooled"),
                         s.get("rmse_deg"), s["margins"]["cca_pooled"]["margin"],
                         "per-utterance CCA fitted on each utterance (mean); pooled: one projection; margin "
                         "over the best null"])
            best = s["margins"]["cca_pooled"]["best_null"]
            if best:
                n = s["nulls"][best]
                rows.append([f"  best null: {best}", n.get("cca_per_utterance"), n.get("cca_pooled"),
                             n.get("rmse_deg"), None, "the same metrics on the same utterances"])
        for p in PUBLISHED:
            rows.append([f"{p['source']} (published)", p["cca"], None, p["rmse_deg"], None, p["how"]])
        tab.clear()
        tab.setRowCount(len(rows))
        tab.setColumnCount(6)
        tab.setHorizontalHeaderLabels(["source", "CCA per utt.", "CCA pooled", "RMSE deg", "margin", "how"])
        for i, r in enumerate(rows):
            for j, v in enumerate(r):
                tab.setItem(i, j, QTableWidgetItem(v if isinstance(v, str) else _cell(v)))
        tab.resizeColumnsToContents()

    def export_plot(self, path: str | Path) -> Path:
        """Write the trajectory plots as PNG or SVG (by suffix).

        SVG goes through QSvgGenerator: pyqtgraph's SVGExporter cannot parse the paths Qt 6 writes.
        """
        from pyqtgraph.exporters import ImageExporter

        path = Path(path)
        if path.suffix.lower() == ".svg":
            from PySide6.QtGui import QPainter
            from PySide6.QtSvg import QSvgGenerator

            scene = self.plot.scene()
            rect = scene.sceneRect()
            gen = QSvgGenerator()
            gen.setFileName(str(path))
            gen.setSize(rect.size().toSize())
            gen.setViewBox(rect)
            gen.setTitle("trajectories")
            painter = QPainter(gen)
            scene.render(painter)
            painter.end()
        else:
            ImageExporter(self.plot.scene()).export(str(path))
        return path

    def export_plot_dialog(self, kind: str) -> None:
        path, _ = QFileDialog.getSaveFileName(self, "Export plot", f"trajectories.{kind}", f"*.{kind}")
        if path:
            self.window_.status(f"plot written to {self.export_plot(path)}")

    # -- animation ------------------------------------------------------------------------------
    def _reference_shape(self, subject: str) -> np.ndarray:
        """The subject's neutral reference shape, else the average face (app.jobs.evaluate.reference_shape)."""
        from app.jobs import evaluate

        return evaluate.reference_shape(getattr(self.window_, "project", None), subject)[0]

    def _face_model(self, subject: str, corpus: str | None) -> dict | None:
        """The subject's face shape model the coefficients are in (app.jobs.evaluate.face_model), or None."""
        from app.jobs import evaluate

        return evaluate.face_model(getattr(self.window_, "project", None), subject, corpus)

    def _triangles(self, n_points: int) -> np.ndarray | None:
        """The project markup's own triangles for the mesh (None: the animation triangulates the reference)."""
        from app.jobs import evaluate

        return evaluate.mesh_triangles(getattr(self.window_, "project", None), n_points)

    @staticmethod
    def _shapes(ref: np.ndarray, coefficients: np.ndarray | None, model: dict | None, frames: int) -> np.ndarray:
        """Per-frame shapes (frames × M × 3) from face coefficients when the subject's shape model fits them and
        the reference, else the reference held still (a pose-only panel)."""
        from capture.animation import face_shapes
        from geometry.errors import InputError

        if coefficients is None or model is None or np.asarray(model["mean"]).size != ref.size:
            return ref
        try:
            return face_shapes(coefficients, model["mean"], model["components"], model["std"], frames)
        except InputError:
            return ref

    def _panels(self):
        """The animation's panels (truth, prediction), each moving its face where its coefficients allow."""
        from capture.animation import Panel as AnimPanel

        res, pair = self._current()
        if res is None:
            return None, None, None
        ref = self._reference_shape(pair.subject)
        model = self._face_model(pair.subject, res.get("corpus"))
        panels = []
        for title, pose, face, colour in (("ground truth", pair.truth, pair.face_truth, (60, 60, 60)),
                                          ("prediction", pair.pred, pair.face_pred, (40, 90, 230))):
            pose = np.asarray(pose, float)
            panels.append(AnimPanel(title, pose, self._shapes(ref, face, model, len(pose)), colour))
        return panels, ref, res

    def _scene(self, panels, ref):
        """The animation's scene (capture.animation.animation_scene), kept as what the tab draws (tests read
        anim_scene and anim_panels)."""
        from capture.animation import animation_scene

        self.anim_scene = animation_scene(panels, ref, (320, 360), self._triangles(len(ref)))
        self.anim_panels = panels
        return self.anim_scene

    def toggle_animation(self) -> None:
        """Play / stop the side-by-side animation (with sound when Qt Multimedia is available)."""
        if self.timer.isActive():
            self._stop_animation()
            return
        try:
            panels, ref, res = self._panels()
        except Exception as e:  # noqa: BLE001 - shown as a dialog
            self.window_.show_error(e)
            return
        if panels is None:
            return
        from capture.animation import animation_frames

        # drawn one frame per tick (a few ms each), never the whole utterance up front on the GUI thread
        self._anim_frames = animation_frames(panels, ref, (320, 360), float(res["fps"]),
                                             scene=self._scene(panels, ref))
        self._anim_panels, self._anim_index = panels, 0
        self.timer.start(int(1000 / float(res["fps"])))
        self.play_button.setText("Stop")
        self._play_sound()

    def _decorate(self, frame: np.ndarray, i: int, panels) -> np.ndarray:
        """Write on the frame what it cannot show: a pose-only prediction keeps the neutral face; optionally
        each panel's nod / yaw / roll."""
        import cv2

        h, w = frame.shape[:2]
        width = w // max(len(panels), 1)
        # per panel: only one whose face is held still (no coefficients, or no shape model for them) says so
        self.anim_captions = [POSE_ONLY if np.asarray(pl.shapes).ndim == 2 else "" for pl in panels]
        self.anim_caption = POSE_ONLY if any(self.anim_captions) else ""
        for k, cap in enumerate(self.anim_captions):
            if not cap:
                continue
            head, tail = cap.split(": ", 1)
            for j, line in enumerate((head + ":", tail)):          # two lines: each fits a 320 px panel
                cv2.putText(frame, line, (k * width + 8, h - 46 + 16 * j), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                            (0, 0, 160), 1, cv2.LINE_AA)
        if self.readout_box.isChecked():
            for k, pl in enumerate(panels):
                a = np.asarray(pl.pose, float)[min(i, len(pl.pose) - 1), :3]
                cv2.putText(frame, f"nod {a[0]:+.1f} yaw {a[1]:+.1f} roll {a[2]:+.1f}", (k * width + 8, 42),
                            cv2.FONT_HERSHEY_SIMPLEX, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
        return frame

    def show_first_frame(self) -> None:
        """Draw the animation's first frame of the shown utterance (the tab is never blank once it has one)."""
        if self.timer.isActive():
            return
        try:
            panels, ref, res = self._panels()
        except Exception as e:  # noqa: BLE001 - said on the tab instead of a dialog on every utterance
            self.anim_label.setText(f"No animation: {e}")
            return
        if panels is None:
            return
        from capture.animation import animation_frames

        frame = next(animation_frames(panels, ref, (320, 360), float(res["fps"]), scene=self._scene(panels, ref)))
        self.anim_label.setPixmap(_bgr_to_pixmap(self._decorate(frame, 0, panels)))

    def _play_sound(self) -> None:
        _, pair = self._current()
        if pair is None or pair.audio is None:
            self.sound_label.setText("no audio")
            return
        try:
            from PySide6.QtCore import QUrl
            from PySide6.QtMultimedia import QAudioOutput, QMediaPlayer
        except ImportError:
            self.sound_label.setText("no sound (Qt Multimedia unavailable)")
            return
        import os
        import tempfile

        from capture.media import write_wav

        if getattr(self, "_sound_dir", None) is None:  # this panel's own folder, removed with the panel
            self._sound_dir = tempfile.TemporaryDirectory(prefix="headpose-review-")
        fd, name = tempfile.mkstemp(suffix=".wav", dir=self._sound_dir.name)  # a fresh file per play
        os.close(fd)
        wav = Path(name)
        write_wav(wav, np.asarray(pair.audio, np.float32), 16000)
        self._audio_out = QAudioOutput(self)
        self._player = QMediaPlayer(self)
        self._player.setAudioOutput(self._audio_out)
        self._player.setSource(QUrl.fromLocalFile(str(wav)))
        self._player.play()
        self.sound_label.setText("sound on")

    def _next_anim_frame(self) -> None:
        """Draw and show the animation's next frame; stop after the last."""
        frame = next(self._anim_frames, None) if self._anim_frames is not None else None
        if frame is None:
            self._stop_animation()
            return
        self.anim_label.setPixmap(_bgr_to_pixmap(self._decorate(frame, self._anim_index, self._anim_panels)))
        self._anim_index += 1

    def _stop_animation(self) -> None:
        self.timer.stop()
        self._anim_frames = None
        self.play_button.setText("Play animation")
        if self._player is not None:
            self._player.stop()

    def animation_inputs(self) -> dict | None:
        """What an animation export needs, read from the widgets on the GUI thread as plain values (pose
        panels, reference shape, audio, frame rate); None when no utterance is shown."""
        panels, ref, res = self._panels()
        if panels is None:
            return None
        _, pair = self._current()
        audio = None if pair.audio is None else np.array(pair.audio, float)
        return {"panels": panels, "reference": ref, "audio": audio, "fps": float(res["fps"]),
                "triangles": self._triangles(len(ref))}

    def export_animation(self, path: str | Path) -> dict:
        """Write the side-by-side animation with the utterance's audio to an .mp4 (here, synchronously)."""
        return write_animation_file(path, self.animation_inputs())

    def export_animation_dialog(self) -> None:
        """Ask for a file, then render the animation as a job; the worker gets plain values only."""
        path, _ = QFileDialog.getSaveFileName(self, "Export animation", "animation.mp4", "*.mp4")
        if not path:
            return
        try:
            inputs = self.animation_inputs()
        except Exception as e:  # noqa: BLE001 - shown as a dialog
            self.window_.show_error(e)
            return
        if inputs is None:
            self.window_.status("Evaluate a run and pick an utterance first.")
            return
        self.window_.run_job(write_animation_job, path, inputs, title="export animation",
                             on_done=lambda info: self.window_.status(f"video written to {info['path']}"))

    # -- study ----------------------------------------------------------------------------------
    def study_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Study manifest", "", "study.json (*.json)")
        if not path:
            return
        try:
            dlg = StudySession(self, path, participant="p1")
        except Exception as e:  # noqa: BLE001 - shown as a dialog
            self.window_.show_error(e)
            return
        dlg.exec()


class StudySession(QDialog):
    """Forced-choice session: one clip at a time, the participant answers Real (R) or Fake (F).

    Every answer is appended to <manifest>_responses_<participant>.csv at once, so a crash loses nothing.
    """

    def __init__(self, parent: QWidget, manifest: str | Path, participant: str) -> None:
        super().__init__(parent)
        from learning.study import load_study

        self.setWindowTitle("Real or fake?")
        self.manifest = Path(manifest)
        self.study = load_study(self.manifest)
        self.participant = participant
        self.out = self.manifest.with_name(f"{self.manifest.stem}_responses_{participant}.csv")
        self.rows: list[dict] = []
        self.index = 0
        self._frames: list[np.ndarray] = []
        self._fi = 0
        lay = QVBoxLayout(self)
        self.prompt = QLabel("")
        self.view = QLabel("")
        self.view.setAlignment(Qt.AlignmentFlag.AlignCenter)
        row = QHBoxLayout()
        self.real_button = QPushButton("Real (R)")
        self.fake_button = QPushButton("Fake (F)")
        self.real_button.clicked.connect(lambda: self.answer("real"))
        self.fake_button.clicked.connect(lambda: self.answer("fake"))
        QShortcut(QKeySequence("R"), self, activated=lambda: self.answer("real"))
        QShortcut(QKeySequence("F"), self, activated=lambda: self.answer("fake"))
        row.addWidget(self.real_button)
        row.addWidget(self.fake_button)
        lay.addWidget(self.prompt)
        lay.addWidget(self.view, 1)
        lay.addLayout(row)
        self.timer = QTimer(self)
        self.timer.timeout.connect(self._tick)
        self._started = 0.0
        self._show()

    def _show(self) -> None:
        import time

        trials = self.study["trials"]
        if self.index >= len(trials):
            self._finish()
            return
        t = trials[self.index]
        self.prompt.setText(f"Clip {self.index + 1} of {len(trials)}: real or fake?")
        self._frames = self._load(t["stimulus"])
        self._fi = 0
        self.timer.start(17)
        self._started = time.monotonic()

    def _load(self, stim: str) -> list[np.ndarray]:
        from capture.media import VideoReader

        p = Path(stim)
        p = p if p.is_absolute() else self.manifest.parent / p
        try:
            r = VideoReader(p)
            return [r.frame(i) for i in range(len(r))]
        except Exception:  # noqa: BLE001 - a missing clip is answered but marked
            return []

    def _tick(self) -> None:
        if self._frames:
            self.view.setPixmap(_bgr_to_pixmap(self._frames[self._fi % len(self._frames)]))
            self._fi += 1

    def answer(self, response: str) -> None:
        """Record the answer to the current clip and show the next one."""
        import time

        from learning.study import write_responses

        trials = self.study["trials"]
        if self.index >= len(trials):
            return
        t = trials[self.index]
        self.rows.append({"participant": self.participant, "trial": t["trial"], "stimulus": t["stimulus"],
                          "kind": t["kind"], "response": response,
                          "seconds": round(time.monotonic() - self._started, 3)})
        write_responses(self.out, self.rows)
        self.index += 1
        self._show()

    def _finish(self) -> None:
        from learning.study import count_responses, score_counts

        self.timer.stop()
        self.real_button.setEnabled(False)
        self.fake_button.setEnabled(False)
        s = score_counts(count_responses(self.rows))
        self.result = s
        self.prompt.setText(f"Done. d' = {s['d_prime']:.2f} (hit {s['hit_rate']:.2f}, false alarm "
                            f"{s['false_alarm_rate']:.2f}); responses in {self.out.name}")
        self.view.setText(json.dumps(s["counts"]))


def write_animation_file(path: str | Path, inputs: dict | None) -> dict:
    """Render `animation_inputs()` to an .mp4 with its audio; {path, frames, duration_s}."""
    from capture.animation import write_animation
    from geometry.errors import InputError

    if inputs is None:
        raise InputError("no utterance to animate", hint="evaluate a run and pick an utterance first")
    return write_animation(path, inputs["panels"], inputs["reference"], audio=inputs["audio"], fps=inputs["fps"],
                           triangles=inputs.get("triangles"))


def write_animation_job(ctx, path: str | Path, inputs: dict) -> dict:
    """The export job (worker thread): plain values in, the written file's summary out; no widget touched."""
    ctx.report(0.0, "rendering the animation")
    return write_animation_file(path, inputs)


def _legend_sample(item, keep: list):
    """What the legend shows for a drawn item: the item itself, or for a filled band a stand-in curve with the
    band's brush (pyqtgraph's legend sample cannot paint a FillBetweenItem: it crashes)."""
    if not isinstance(item, pg.FillBetweenItem):
        return item
    proxy = pg.PlotDataItem([0, 1], [0, 0], pen=None, fillLevel=1, fillBrush=item.brush())
    keep.append(proxy)
    return proxy


def _null_wins_on(key: str, null_value: Any, model_value: Any) -> bool:
    """Whether a null's value of a metric is at least as good as the model's (RMSE lower, CCA higher)."""
    try:
        a, b = float(null_value), float(model_value)
    except (TypeError, ValueError):
        return False
    if not (np.isfinite(a) and np.isfinite(b)) or key == "mean_angular_speed_deg_s":
        return False
    return a <= b if key.startswith("rmse") else a >= b


def _plain_axes(p) -> None:
    """Axes that show their values as they are (no '(x0.001)' rescaling of seconds, degrees or mm)."""
    for side in ("bottom", "left"):
        p.getAxis(side).enableAutoSIPrefix(False)
