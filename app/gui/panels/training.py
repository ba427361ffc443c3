"""Training panel: pick corpus, model and hyper-parameters, train in a subprocess (a crash there cannot take the
window down), stream metrics.jsonl into live loss curves, list runs, peek at a prediction.

With a project open, Start runs the train stage through a RunStageCommand in a child process
(app.gui.subprocess_job), so the run writes the same stages/train.json record as any other stage run; without
one it runs `headpose train` on the corpus file."""

from __future__ import annotations

import json
import shlex
import sys
import time
from pathlib import Path

import pyqtgraph as pg
from PySide6.QtCore import QProcess, Qt, QTimer
from PySide6.QtWidgets import (
    QComboBox,
    QDoubleSpinBox,
    QFileDialog,
    QFormLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QListWidget,
    QPushButton,
    QSpinBox,
    QSplitter,
    QVBoxLayout,
    QWidget,
)

from app.gui.panels.base import PanelBase
from learning.models import registry

MODELS = {k.name: k.label for k in registry.KINDS.values()}


class Panel(PanelBase):
    """Train models and watch them learn."""

    title = "Training"
    HELP = ("<p><b>Loss</b>: standardised MSE per epoch (x: epoch), train in cyan, validation in yellow; a "
            "red dashed line marks an epoch where the learning rate was cut.</p>"
            "<p><b>Prediction preview</b>: the run's first validation utterance predicted with its current best "
            "weights (in a separate process), x: frame of the utterance, y: the target in deg (rotations) or mm "
            "(translations); truth dashed, prediction solid, one colour per axis (legend).</p>"
            "<p><b>Runs</b>: every run folder of the project with its best validation loss; selecting one loads "
            "its settings and curves.</p>")

    def __init__(self, window) -> None:
        super().__init__(window)
        self.proc: QProcess | None = None
        self.run_dir: Path | None = None
        self._epochs: list[dict] = []
        self._best_mtime = 0.0
        self.last_error = ""
        self._runs: list[Path] = []
        self.peek_proc: QProcess | None = None   # the running prediction preview (app.gui.peek)
        self._build()
        self.update_buttons()
        self.timer = QTimer(self)
        self.timer.setInterval(300)
        self.timer.timeout.connect(self.poll)

    # -- layout ---------------------------------------------------------------------------------
    def _build(self) -> None:
        """Form on the left, curves and runs on the right."""
        form = QFormLayout()
        self.corpus_edit = QLineEdit()
        browse = QPushButton("…")
        browse.clicked.connect(self._browse)
        row = QHBoxLayout()
        row.addWidget(self.corpus_edit)
        row.addWidget(browse)
        form.addRow("Corpus", row)
        self.model_box = QComboBox()
        for i, (name, tip) in enumerate(MODELS.items()):
            self.model_box.addItem(name)
            self.model_box.setItemData(i, tip, Qt.ItemDataRole.ToolTipRole)
        self.model_box.setToolTip("model kind (thesis section in each item's tooltip)")
        form.addRow("Model", self.model_box)
        self.subject_edit = QLineEdit()
        self.subject_edit.setPlaceholderText("first subject")
        self.subject_edit.setToolTip("§6.5: one speaker model per subject; 'all' pools every subject")
        form.addRow("Subject", self.subject_edit)
        self.features_box = QComboBox()
        self.features_box.addItems(["logfbank", "phones", "pca"])
        self.features_box.setToolTip("§4.1 LogfBank (standard) or §4.4 aligned phones")
        form.addRow("Features", self.features_box)
        self.epochs = self._spin(1, 10000, 100, "§8.3: 25–100 epochs")
        form.addRow("Epochs", self.epochs)
        self.window_steps = self._spin(29, 129, 129, "§5.7: window n in [29, 129], 129 used")
        form.addRow("Window (frames)", self.window_steps)
        self.batch = self._spin(1, 4096, 64, "windows per batch (not stated in the thesis)")
        form.addRow("Batch size", self.batch)
        self.patience = self._spin(1, 1000, 10, "§6.4: patience 10 epochs")
        form.addRow("Patience", self.patience)
        self.seed = self._spin(0, 2**31 - 1, 0, "random seed (runs are reproducible on CPU)")
        form.addRow("Seed", self.seed)
        self.lr = QDoubleSpinBox()
        self.lr.setDecimals(6)
        self.lr.setRange(1e-6, 1.0)
        self.lr.setValue(1e-3)
        self.lr.setToolTip("§6.4: RMSprop lr 1e-3 (§8.6: Adam lr 1e-3 for the joint model)")
        form.addRow("Learning rate", self.lr)
        self.dropout = QDoubleSpinBox()
        self.dropout.setRange(0.0, 0.95)
        self.dropout.setValue(0.5)
        self.dropout.setToolTip("§5.6: dropout 0.5 between layers")
        form.addRow("Dropout", self.dropout)
        self.schedule = QComboBox()
        self.schedule.addItems(["default", "early", "thesis"])
        self.schedule.setToolTip("§6.4: 'thesis' reloads the best weights and divides lr by 10 down to 1e-5")
        form.addRow("Schedule", self.schedule)
        self.extra = QLineEdit()
        self.extra.setToolTip("more `headpose train` options, e.g. --hidden 32,32,32 --max-windows 5000")
        form.addRow("Extra options", self.extra)
        self.out_edit = QLineEdit()
        self.out_edit.setPlaceholderText("<project>/models/runs/<model>-<time>")
        form.addRow("Run folder", self.out_edit)
        self.start_btn = QPushButton("Start")
        self.stop_btn = QPushButton("Stop")
        self.resume_btn = QPushButton("Resume selected")
        self.start_btn.clicked.connect(self.start)
        self.stop_btn.clicked.connect(self.stop)
        self.resume_btn.clicked.connect(self.resume_selected)
        buttons = QHBoxLayout()
        for b in (self.start_btn, self.stop_btn, self.resume_btn):
            buttons.addWidget(b)
        self.info = QLabel("idle")
        self.info.setWordWrap(True)
        left = QWidget()
        lv = QVBoxLayout(left)
        lv.addLayout(form)
        lv.addLayout(buttons)
        lv.addWidget(self.info)
        self.runs_list = QListWidget()
        self.runs_list.currentRowChanged.connect(self._show_run)
        lv.addWidget(QLabel("Runs (best validation loss)"))
        lv.addWidget(self.runs_list)

        self.loss_plot = pg.PlotWidget(title="loss (standardised MSE)")
        self.loss_plot.addLegend(offset=(-8, 8), brush=pg.mkBrush(20, 20, 20, 210), pen=pg.mkPen(110, 110, 110))
        self.loss_plot.setLabel("bottom", "epoch")
        self.loss_plot.setLabel("left", "loss (standardised MSE)")
        self.train_curve = self.loss_plot.plot([], [], pen="c", name="train")
        self.val_curve = self.loss_plot.plot([], [], pen="y", name="validation")
        self.loss_plot.plot([], [], pen=pg.mkPen("r", style=Qt.PenStyle.DashLine), name="learning rate cut")
        self.lr_lines: list[pg.InfiniteLine] = []
        self.peek_plot = pg.PlotWidget(title="one validation utterance: truth (dashed) vs prediction")
        self.peek_plot.setLabel("bottom", "frame of the utterance")
        self.peek_plot.setLabel("left", "target")
        self.peek_curves: list = []
        self.loss_hint = pg.TextItem("No run shown: press Start to train on the corpus, or pick a run in the list.",
                                     color=(200, 200, 200), anchor=(0.5, 0.5))
        self.peek_hint = pg.TextItem("The preview appears once the run saves its first best weights.",
                                     color=(200, 200, 200), anchor=(0.5, 0.5))
        for plot, hint in ((self.loss_plot, self.loss_hint), (self.peek_plot, self.peek_hint)):
            plot.addItem(hint, ignoreBounds=True)
            hint.setPos(0.5, 0.5)
        right = QSplitter()
        right.setOrientation(Qt.Orientation.Vertical)
        right.addWidget(self.loss_plot)
        right.addWidget(self.peek_plot)
        split = QSplitter(self)
        split.addWidget(left)
        split.addWidget(right)
        QVBoxLayout(self).addWidget(split)

    def _spin(self, lo: int, hi: int, value: int, tip: str) -> QSpinBox:
        """A spin box with a tooltip."""
        s = QSpinBox()
        s.setRange(lo, hi)
        s.setValue(value)
        s.setToolTip(tip)
        return s

    def _browse(self) -> None:
        """Pick a corpus file."""
        path, _ = QFileDialog.getOpenFileName(self, "Corpus", "", "Corpus (*.h5)")
        if path:
            self.corpus_edit.setText(path)

    # -- project --------------------------------------------------------------------------------
    def set_project(self, project) -> None:
        """Default the corpus to the project's last export (the corpus stage's load(), else the first one in
        exports/) and list its runs."""
        if self.proc is None:
            self.run_dir = None
            self._reset_curves()
            self.peek_plot.clear()
            self.peek_plot.addItem(self.peek_hint, ignoreBounds=True)
            self.peek_curves = []
            self.corpus_edit.clear()
            self.out_edit.clear()
            self.info.setText("idle")
        if project is not None:
            from app.jobs import corpus

            last = corpus.load(project)
            for cand in [last.corpus] if last is not None else sorted(Path(project.root, "exports").glob("**/*.h5")):
                self.corpus_edit.setText(str(cand))
                break
        self.refresh_runs()
        if self.proc is None and self._runs:           # open on the result: the newest run, curves and preview
            newest = max(range(len(self._runs)), key=lambda i: _trained_at(self._runs[i]))
            self.runs_list.setCurrentRow(newest)

    def runs_root(self) -> Path:
        """<project>/models/runs, or a folder beside the corpus without a project."""
        project = getattr(self.window_, "project", None)
        if project is not None:
            return Path(project.root) / "models" / "runs"
        return Path(self.corpus_edit.text() or ".").resolve().parent / "runs"

    def refresh_runs(self) -> None:
        """List run folders with their best validation loss."""
        self.runs_list.clear()
        self._runs = []
        root = self.runs_root()
        known = getattr(self.window_, "project", None) is not None or bool(self.corpus_edit.text())
        for d in sorted(root.glob("*/config.json")) if known and root.exists() else []:
            best = _best_of(d.parent)
            cfg = json.loads(d.read_text(encoding="utf-8"))
            self._runs.append(d.parent)
            flag = overfit_of(d.parent)
            text = (f"{d.parent.name}  {cfg.get('model')} {cfg.get('subject') or ''}  best {best:.4f}"
                    if best is not None else f"{d.parent.name}  (no epoch)") + ("  ⚠ overfit" if flag else "")
            self.runs_list.addItem(text)
            if flag:
                self.runs_list.item(self.runs_list.count() - 1).setToolTip(f"overfit: {flag['reason']}")
        if hasattr(self, "start_btn"):
            self.update_buttons()

    # -- running --------------------------------------------------------------------------------
    def command(self, run_dir: Path) -> list[str]:
        """The `headpose train` command line for the form's settings."""
        args = ["-m", "app.cli", "train", self.corpus_edit.text(), "--model", self.model_box.currentText(),
                "--out", str(run_dir), "--epochs", str(self.epochs.value()), "--window",
                str(self.window_steps.value()), "--batch-size", str(self.batch.value()), "--patience",
                str(self.patience.value()), "--seed", str(self.seed.value()), "--lr", repr(self.lr.value()),
                "--dropout", repr(self.dropout.value()), "--json"]
        if self.features_box.currentText() != "logfbank" or self.model_box.currentText() == "pca-pose":
            feats = "pca" if self.model_box.currentText() == "pca-pose" else self.features_box.currentText()
            args += ["--features", feats]
        if self.subject_edit.text().strip():
            args += ["--subject", self.subject_edit.text().strip()]
        if self.schedule.currentText() != "default":
            args += ["--schedule", self.schedule.currentText()]
        return args + shlex.split(self.extra.text())

    def stage_command(self, run_dir: Path):
        """The form as a RunStageCommand of the train stage (the same Settings `headpose train` builds from
        these options); ValueError naming a bad option."""
        import argparse

        from app.commands import train as train_cli
        from app.gui.commands import RunStageCommand
        from app.jobs.train import Settings

        parser = argparse.ArgumentParser(prog="train", exit_on_error=False, add_help=False)
        train_cli.add_arguments(parser)
        try:
            args = parser.parse_args(self.command(run_dir)[3:])    # after "-m app.cli train"
        except (argparse.ArgumentError, SystemExit) as e:
            raise ValueError(f"the training options do not parse: {e}") from None
        opts = {k: getattr(args, k) for k in train_cli.OPTIONS if k != "subject" and getattr(args, k) is not None}
        st = Settings(model=args.model, subject=args.subject, out=args.out, corpus=args.corpus, nproc=args.nproc,
                      extra=opts)
        return RunStageCommand("train", st, title=f"train {Path(run_dir).name}")

    def start(self, run_dir: Path | None = None) -> None:
        """Launch the trainer subprocess (a new run folder unless one is given)."""
        if self.proc is not None:
            self.window_.status("a training run is already going")
            return
        if not run_dir:
            text = self.out_edit.text().strip()
            run_dir = Path(text) if text else self.runs_root() / f"{self.model_box.currentText()}-" \
                f"{time.strftime('%Y%m%d-%H%M%S')}"
        self.run_dir = Path(run_dir)
        project = getattr(self.window_, "project", None)
        command = None
        if project is not None:
            try:
                command = self.stage_command(self.run_dir)
            except ValueError as e:
                self.window_.status(str(e))
                return
        self._reset_curves()
        if command is not None:
            from app.gui import subprocess_job

            self.proc = subprocess_job.start(self, command, project)
        else:
            self.proc = QProcess(self)
            self.proc.setProcessChannelMode(QProcess.ProcessChannelMode.SeparateChannels)
            self.proc.start(sys.executable, self.command(self.run_dir))
        self.proc.finished.connect(self._finished)
        self.info.setText(f"training → {self.run_dir}")
        self.timer.start()
        self.update_buttons()

    def resume_selected(self) -> None:
        """Resume the selected run with its own settings (the trainer continues from last.pt)."""
        row = self.runs_list.currentRow()
        if row < 0 or row >= len(self._runs):
            self.window_.status("select a run to resume")
            return
        self.load_settings(self._runs[row])
        self.start(self._runs[row])

    def load_settings(self, run_dir: Path) -> None:
        """Fill the form with a run's own settings (from its config.json)."""
        cfg = json.loads((run_dir / "config.json").read_text(encoding="utf-8"))
        self.corpus_edit.setText(cfg["corpus"])
        self.model_box.setCurrentText(cfg["model"])
        self.subject_edit.setText(cfg.get("subject") or "")
        for w, key in ((self.window_steps, "window"), (self.batch, "batch_size"), (self.patience, "patience"),
                       (self.seed, "seed")):
            w.setValue(int(cfg[key]))
        if "epochs" in cfg:
            self.epochs.setValue(int(cfg["epochs"]))
        self.lr.setValue(float(cfg["lr"]))
        self.dropout.setValue(float(cfg["dropout"]))
        self.schedule.setCurrentText(cfg["schedule"])
        self.extra.setText(f"--hidden {','.join(map(str, cfg['hidden']))}"
                           + (f" --max-windows {cfg['max_windows']}" if cfg.get("max_windows") else "")
                           + f" --val-stride {cfg['val_stride']}")
        self.out_edit.setText(str(run_dir))

    def stop(self) -> None:
        """Stop the trainer (it can be resumed from its last checkpoint)."""
        if self.proc is not None:
            self.proc.kill()

    def _finished(self, code: int, _status) -> None:
        """Trainer exited: show the result or what went wrong, keep the window alive."""
        proc, self.proc = self.proc, None
        err = bytes(proc.readAllStandardError()).decode("utf-8", "replace") if proc else ""
        self.poll()
        self.timer.stop()
        if code == 0:
            self.info.setText(f"done: {self.run_dir}")
        else:
            lines = [ln for ln in err.splitlines() if "error" in ln.lower()] or err.splitlines()[-1:] or [""]
            self.last_error = lines[-1].strip() or f"trainer stopped (exit {code})"
            self.info.setText(f"stopped: {self.last_error}")
            self.window_.status(self.last_error)
        self.refresh_runs()
        self.update_buttons()

    # -- live view ------------------------------------------------------------------------------
    def _reset_curves(self) -> None:
        """Clear curves and the log position."""
        self._epochs, self._best_mtime = [], 0.0
        self.loss_hint.setVisible(True)
        self.train_curve.setData([], [])
        self.val_curve.setData([], [])
        for line in self.lr_lines:
            self.loss_plot.removeItem(line)
        self.lr_lines = []

    def poll(self) -> None:
        """Read new metrics.jsonl records, update curves, ETA, and the prediction peek."""
        if self.run_dir is None:
            return
        path = self.run_dir / "metrics.jsonl"
        if not path.exists():
            return
        records = []
        for line in path.read_text(encoding="utf-8").splitlines():   # small: one line per epoch/checkpoint
            try:
                records.append(json.loads(line))
            except ValueError:
                continue                        # a line being written right now
        self._epochs = []
        for line in self.lr_lines:
            self.loss_plot.removeItem(line)
        self.lr_lines = []
        for rec in records:
            if rec.get("event") == "start":
                self._epochs = []
            if rec.get("event") == "epoch":
                self._epochs.append(rec)
                if rec.get("lr_step"):
                    ln = pg.InfiniteLine(pos=len(self._epochs), angle=90,
                                         pen=pg.mkPen("r", style=Qt.PenStyle.DashLine))
                    self.loss_plot.addItem(ln)
                    self.lr_lines.append(ln)
        self.loss_hint.setVisible(not self._epochs)
        if self._epochs:
            xs = list(range(1, len(self._epochs) + 1))
            self.train_curve.setData(xs, [e["train_loss"] for e in self._epochs])
            self.val_curve.setData(xs, [e["val_loss"] for e in self._epochs])
            t = sum(e["epoch_time_s"] for e in self._epochs) / len(self._epochs)
            left = max(self.epochs.value() - len(self._epochs), 0)
            vals = [e["val_loss"] for e in self._epochs]
            best = int(min(range(len(vals)), key=vals.__getitem__))
            if self.proc is not None:
                self.info.setText(f"epoch {len(self._epochs)}: val {vals[-1]:.4f}, {t:.1f} s/epoch, "
                                  f"ETA ≤ {t * left:.0f} s, lr {self._epochs[-1]['lr']:g}")
            else:
                flag = overfit_of(self.run_dir)
                self.info.setText(f"{self.run_dir.name}: {len(self._epochs)} epochs, best val {vals[best]:.4f} "
                                  f"at epoch {best + 1} ({t:.1f} s/epoch)"
                                  + (f"\nOVERFIT: {flag['reason']}" if flag else ""))
                self.info.setStyleSheet("color: #a50f15;" if flag else "")
        self._peek()

    def _peek(self) -> None:
        """Preview one validation utterance with the current best weights (when they changed): predicted in a
        subprocess (app.gui.peek), so neither torch nor the model is ever loaded in the GUI process."""
        best = self.run_dir / "best.pt" if self.run_dir else None
        if best is None or not best.exists() or best.stat().st_mtime <= self._best_mtime or self.peek_proc:
            return
        import tempfile

        self._best_mtime = best.stat().st_mtime
        self._peek_file = Path(tempfile.mkdtemp(prefix="headpose-peek-")) / "peek.npz"
        self.peek_proc = QProcess(self)
        self.peek_proc.finished.connect(self._peeked)
        self.peek_proc.start(sys.executable, ["-m", "app.gui.peek", str(self.run_dir), str(self._peek_file)])

    def _peeked(self, code: int, _status) -> None:
        """The preview process ended: draw its truth (dashed) and prediction per axis, or say why not."""
        import shutil

        import numpy as np

        proc, self.peek_proc = self.peek_proc, None
        try:
            if code != 0:
                err = bytes(proc.readAllStandardError()).decode("utf-8", "replace").strip().splitlines()
                self.window_.status(f"prediction preview unavailable: {err[-1] if err else f'exit {code}'}")
                return
            with np.load(self._peek_file, allow_pickle=False) as z:
                self.show_peek(str(z["uid"]), z["truth"], z["pred"], [str(t) for t in z["targets"]])
        finally:
            shutil.rmtree(self._peek_file.parent, ignore_errors=True)
        self._peek()                    # the best weights may have changed again while it ran

    def show_peek(self, uid: str, truth, pred, names: list[str]) -> None:
        """Plot up to three target columns of one utterance: truth dashed, prediction solid, one colour each."""
        self.peek_plot.clear()
        if self.peek_plot.plotItem.legend is None:     # one legend, in the top-right corner on a background
            self.peek_plot.addLegend(offset=(-8, 8), colCount=2, brush=pg.mkBrush(20, 20, 20, 210),
                                     pen=pg.mkPen(110, 110, 110))
        self.peek_plot.setTitle(f"validation utterance {uid}: truth (dashed) vs prediction (solid)")
        units = {"deg" if n in ("nod", "yaw", "roll") else "mm" if n in ("tx", "ty", "tz") else "" for n in names[:3]}
        self.peek_plot.setLabel("left", "target", units=units.pop() if len(units) == 1 else None)
        self.peek_curves = []
        for j, colour in zip(range(min(3, pred.shape[1])), "rgb", strict=False):
            dashed = pg.mkPen(colour, style=Qt.PenStyle.DashLine)
            self.peek_curves.append(self.peek_plot.plot(truth[:, j], pen=dashed, name=f"{names[j]} truth"))
            self.peek_curves.append(self.peek_plot.plot(pred[:, j], pen=colour, name=f"{names[j]} predicted"))

    def _show_run(self, row: int) -> None:
        """Show a listed run's curves and load its settings into the form."""
        if 0 <= row < len(self._runs) and self.proc is None:
            self.run_dir = self._runs[row]
            self._reset_curves()
            try:
                self.load_settings(self.run_dir)
            except (OSError, ValueError, KeyError) as e:
                self.window_.status(f"{self.run_dir}: its settings cannot be read ({e})")
            self.poll()
        self.update_buttons()

    def wait_preview(self, timeout_s: float = 60.0) -> None:
        """Process events until the running prediction preview has been drawn (screenshots, tests)."""
        from PySide6.QtCore import QCoreApplication, QDeadlineTimer, QEventLoop

        deadline = QDeadlineTimer(int(timeout_s * 1000))
        while self.peek_proc is not None and not deadline.hasExpired():
            if self.peek_proc.waitForFinished(100):
                QCoreApplication.processEvents(QEventLoop.ProcessEventsFlag.AllEvents)
            QCoreApplication.processEvents(QEventLoop.ProcessEventsFlag.AllEvents)

    def update_buttons(self) -> None:
        """Start and Resume only while idle (Resume with a run selected), Stop only while training."""
        running = self.proc is not None
        self.start_btn.setEnabled(not running)
        self.stop_btn.setEnabled(running)
        self.resume_btn.setEnabled(not running and 0 <= self.runs_list.currentRow() < len(self._runs))


def overfit_of(run_dir: Path) -> dict | None:
    """The run's overfit flag from its summary.json (app.jobs.evaluate.overfit_of)."""
    from app.jobs.evaluate import overfit_of as read

    return read(str(run_dir))


def _trained_at(run_dir: Path) -> float:
    """When a run was last trained (app.jobs.evaluate's reading of its files)."""
    from app.jobs.evaluate import trained_at as read

    return read(str(run_dir))


def _best_of(run_dir: Path) -> float | None:
    """Best validation loss of a run from its log."""
    path = run_dir / "metrics.jsonl"
    if not path.exists():
        return None
    vals = [json.loads(line).get("val_loss") for line in path.read_text(encoding="utf-8").splitlines()]
    vals = [v for v in vals if v is not None]
    return min(vals) if vals else None
