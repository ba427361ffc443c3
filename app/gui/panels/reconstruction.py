"""Reconstruction panel: is the head pose right? 3D points, rigid removal, pose over the audio, distribution.

For the current take and a chosen subject: the frame's 3D points as orthographic front / side / top views
with the triangulation (stable points highlighted); every landmark's motion over a span around the frame
before and after the rigid motion is removed; nod / yaw / roll and tx / ty / tz on one time axis with the
subject's audio; nod against yaw coloured by roll, with per-axis statistics. The neutral span and stable
points can be edited (or suggested) and the stage re-run in the background.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pyqtgraph as pg
from PySide6.QtWidgets import (
    QComboBox,
    QGridLayout,
    QHBoxLayout,
    QLabel,
    QLineEdit,
    QPushButton,
    QSpinBox,
    QTableWidget,
    QTableWidgetItem,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from app.gui.panels.base import PanelBase

SPAN_FRAMES = 60  # frames either side of the current one in the motion plots
AXES = ("nod_deg", "yaw_deg", "roll_deg", "tx_mm", "ty_mm", "tz_mm")


def _segments(pts2: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x, y arrays with NaN breaks drawing every edge of 2D points (M, 2)."""
    seg = np.full((len(edges), 3, 2), np.nan)
    seg[:, 0] = pts2[edges[:, 0]]
    seg[:, 1] = pts2[edges[:, 1]]
    flat = seg.reshape(-1, 2)
    return flat[:, 0], flat[:, 1]


class Panel(PanelBase):
    """The Reconstruction tab."""

    title = "Reconstruction"
    HELP = ("<p><b>3D views</b>: the frame's triangulated landmarks in the seat frame, front / side / top "
            "(axes in mm): blue dots landmarks, grey mesh, orange squares the stable points used for the "
            "rigid fit.</p><p><b>Motion</b>: each landmark's path over ±60 frames around the current one "
            "(front view, mm), before (blue: head motion and deformation) and after (green: deformation only) "
            "the rigid motion is removed.</p><p><b>Pose</b>: nod / yaw / roll in deg and tx / ty / tz in mm "
            "(red, green, blue in that order) over the subject's audio (peak 1), x: take time in s; the yellow "
            "line is the current frame; click a plot to go to that time. Magenta spans (flagged) are suspicious "
            "pose frames, listed under the plots with their reason: a rotation step over max(5°, 6 × the "
            "take's median step), e.g. a nod that jumps 20° beside a gap in the pose; click a row to go "
            "there.</p><p><b>Distribution</b>: nod "
            "against yaw (deg), colour = roll in deg (colour bar), and the per-axis statistics.</p>")

    def __init__(self, window) -> None:
        super().__init__(window)
        self.project = None
        self.take: str | None = None
        self.frame = 0
        self.data: dict[str, Any] = {}
        self.edges = np.zeros((0, 2), int)
        lay = QVBoxLayout(self)
        lay.addLayout(self._controls())
        self.tabs = QTabWidget()
        lay.addWidget(self.tabs, 1)
        self.tabs.addTab(self._shape_tab(), "Points")
        self.tabs.addTab(self._motion_tab(), "Rigid removal")
        self.tabs.addTab(self._pose_tab(), "Pose over time")
        self.tabs.addTab(self._scatter_tab(), "Distribution")
        window.take_changed.connect(self.set_take)
        self.follow_frames(self.set_frame)
        self.add_shortcuts({"Right": lambda: self.step(1), "Left": lambda: self.step(-1),
                            "Shift+Right": lambda: self.step(10), "Shift+Left": lambda: self.step(-10)},
                           {"Right": "next frame", "Left": "previous frame", "Shift+Right": "10 frames on",
                            "Shift+Left": "10 frames back"})
        self.pose_widget.scene().sigMouseClicked.connect(self._pose_clicked)

    # -- layout -----------------------------------------------------------------------------------
    def _controls(self) -> QHBoxLayout:
        row = QHBoxLayout()
        self.subject_box = QComboBox()
        self.subject_box.currentTextChanged.connect(lambda _: self.reload())
        self.span_start = QSpinBox()
        self.span_stop = QSpinBox()
        for sb in (self.span_start, self.span_stop):
            sb.setRange(0, 10_000_000)
        self.stable_edit = QLineEdit()
        self.stable_edit.setPlaceholderText("stable point indices, e.g. 27,28,39,42")
        self.stable_edit.setMinimumWidth(self.stable_edit.fontMetrics().horizontalAdvance("27,28,39,42,30,33") + 16)
        self.stable_edit.textChanged.connect(   # a long list scrolls in the field: the whole list on hover
            lambda text: self.stable_edit.setToolTip(f"stable points: {text}" if text else ""))
        self.suggest_button = QPushButton("Suggest")
        self.suggest_button.setToolTip("lowest-motion neutral span and still points spread over the head")
        self.suggest_button.clicked.connect(self.suggest)
        self.run_button = QPushButton("Re-run reconstruction")
        self.run_button.clicked.connect(self.rerun)
        self.info = QLabel("")
        for w in (QLabel("subject"), self.subject_box, QLabel("neutral span"), self.span_start, QLabel("to"),
                  self.span_stop, QLabel("stable"), self.stable_edit, self.suggest_button, self.run_button):
            row.addWidget(w)
        row.addWidget(self.info, 1)
        row.addWidget(self.frame_lock())
        return row

    def _shape_tab(self) -> QWidget:
        w = QWidget()
        grid = QGridLayout(w)
        self.views = {}
        for i, (name, ax) in enumerate((("front (x, y)", (0, 1)), ("side (z, y)", (2, 1)), ("top (x, z)", (0, 2)))):
            plot = pg.PlotWidget(title=f"{name}, seat frame")
            plot.setAspectLocked(True)
            plot.invertY(ax[1] == 1)
            plot.setLabel("bottom", "xyz"[ax[0]], units="mm")
            plot.setLabel("left", "xyz"[ax[1]], units="mm")
            for side in ("bottom", "left"):
                plot.getAxis(side).enableAutoSIPrefix(False)      # millimetres stay millimetres
            plot.addLegend(offset=(5, 5))
            mesh = plot.plot(pen=pg.mkPen((120, 120, 120), width=1), connect="finite", name="mesh")
            pts = plot.plot(pen=None, symbol="o", symbolSize=5, symbolBrush=(60, 140, 230), name="landmarks")
            stable = plot.plot(pen=None, symbol="s", symbolSize=8, symbolBrush=(230, 80, 40), name="stable points")
            self.views[name] = (plot, ax, mesh, pts, stable)
            grid.addWidget(plot, 0, i)
        self.frame_note = QLabel("")
        self.frame_note.setWordWrap(True)
        grid.addWidget(self.frame_note, 1, 0, 1, 3)
        return w

    def _motion_tab(self) -> QWidget:
        w = QWidget()
        row = QHBoxLayout(w)
        self.before_plot = pg.PlotWidget(title="landmark motion in the seat frame (before)")
        self.after_plot = pg.PlotWidget(title="after rigid removal (head frame)")
        for p in (self.before_plot, self.after_plot):
            p.setAspectLocked(True)
            p.invertY(True)
            p.setLabel("bottom", "x (front view)", units="mm")
            p.setLabel("left", "y (front view)", units="mm")
            p.addLegend(offset=(5, 5))
            row.addWidget(p)
        span = f"each landmark's path, ±{SPAN_FRAMES} frames"
        self.before_curve = self.before_plot.plot(pen=pg.mkPen((60, 140, 230), width=1), connect="finite",
                                                  name=f"{span}: head motion + deformation")
        self.after_curve = self.after_plot.plot(pen=pg.mkPen((60, 180, 90), width=1), connect="finite",
                                                name=f"{span}: deformation only")
        return w

    def _pose_tab(self) -> QWidget:
        from app.gui.widgets.legend import flagged_key_html

        tab = QWidget()
        col = QVBoxLayout(tab)
        self.pose_widget = pg.GraphicsLayoutWidget()
        col.addWidget(self.pose_widget, 1)
        self.flag_label = QLabel(flagged_key_html())
        self.flag_label.setWordWrap(True)
        self.flag_label.setToolTip("A rotation step far beyond the take's own frame-to-frame motion (over "
                                   "max(5°, 6 × its median step)), blamed on the frame that jumps: beside a "
                                   "gap in the pose, a spike and back, or a jump")
        col.addWidget(self.flag_label)
        self.flag_table = QTableWidget(0, 3)
        self.flag_table.setHorizontalHeaderLabels(["frames", "count", "reason"])
        self.flag_table.verticalHeader().setVisible(False)
        self.flag_table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        self.flag_table.setSelectionBehavior(QTableWidget.SelectionBehavior.SelectRows)
        self.flag_table.horizontalHeader().setStretchLastSection(True)
        self.flag_table.setMaximumHeight(110)
        self.flag_table.cellClicked.connect(self._flag_jump)
        self.flag_table.cellActivated.connect(self._flag_jump)
        col.addWidget(self.flag_table)
        self.flag_regions: list = []
        self.angle_plot = self.pose_widget.addPlot(row=0, col=0, title="rotation (deg)")
        self.trans_plot = self.pose_widget.addPlot(row=1, col=0, title="translation (mm)")
        self.audio_plot = self.pose_widget.addPlot(row=2, col=0, title="audio")
        for p in (self.trans_plot, self.audio_plot):
            p.setXLink(self.angle_plot)
        for p in (self.angle_plot, self.trans_plot, self.audio_plot):  # one row in the top-right corner, backed
            p.addLegend(offset=(-8, 4), colCount=3, brush=pg.mkBrush(20, 20, 20, 210), pen=pg.mkPen(110, 110, 110))
        colours = ((230, 80, 40), (60, 180, 90), (60, 140, 230))
        self.angle_curves = [self.angle_plot.plot(pen=pg.mkPen(c, width=1), name=n)
                             for c, n in zip(colours, ("nod", "yaw", "roll"), strict=True)]
        self.trans_curves = [self.trans_plot.plot(pen=pg.mkPen(c, width=1), name=n)
                             for c, n in zip(colours, ("tx", "ty", "tz"), strict=True)]
        from app.gui.widgets.pose_band import PoseSigmaBands  # monocular pose: its ±1 sigma band

        self.sigma_bands = PoseSigmaBands(self.angle_plot, colours)
        self.audio_curve = self.audio_plot.plot(pen=pg.mkPen((150, 150, 150), width=1), name="subject's audio")
        # pyqtgraph draws only the visible stretch, each pixel column's min and max: the waveform's envelope
        self.audio_curve.setDownsampling(auto=True, method="peak")
        self.audio_curve.setClipToView(True)
        self.audio_plot.plot([], [], pen=pg.mkPen((250, 200, 0), width=1), name="current frame")
        self.cursors = [p.addLine(x=0, pen=pg.mkPen((250, 200, 0), width=1))
                        for p in (self.angle_plot, self.trans_plot, self.audio_plot)]
        self.audio_plot.setLabel("bottom", "take time", units="s")
        self.audio_plot.setLabel("left", "audio (peak 1)")
        self.angle_plot.setLabel("left", "deg")
        self.trans_plot.setLabel("left", "mm")
        for p in (self.angle_plot, self.trans_plot, self.audio_plot):
            p.getAxis("bottom").enableAutoSIPrefix(False)
            p.getAxis("left").enableAutoSIPrefix(False)
        return tab

    def _scatter_tab(self) -> QWidget:
        w = QWidget()
        row = QHBoxLayout(w)
        self.scatter_plot = pg.PlotWidget(title="nod vs yaw, coloured by roll")
        self.scatter_plot.setLabel("bottom", "yaw (deg)")
        self.scatter_plot.setLabel("left", "nod (deg)")
        self.scatter = pg.ScatterPlotItem(size=4, pen=None)
        self.scatter_plot.addItem(self.scatter)
        self.colour_bar = pg.ColorBarItem(values=(0.0, 1.0), colorMap=pg.colormap.get("viridis"),
                                          label="roll (deg)", interactive=False)
        self.scatter_plot.getPlotItem().layout.addItem(self.colour_bar, 2, 5)
        row.addWidget(self.scatter_plot, 2)
        self.stats_table = QTableWidget(len(AXES), 4)
        self.stats_table.setHorizontalHeaderLabels(["min", "max", "mean", "std"])
        self.stats_table.setVerticalHeaderLabels(list(AXES))
        row.addWidget(self.stats_table, 1)
        return w

    # -- project / take / frame ---------------------------------------------------------------------
    def set_project(self, project) -> None:
        """Show the subjects of a newly opened project (nothing of a closed one stays drawn)."""
        self.project = project
        if project is None:
            self._clear()
        self.subject_box.blockSignals(True)
        self.subject_box.clear()
        if project is not None:
            self.subject_box.addItems([s.name for s in project.config.rig.subjects])
        self.subject_box.blockSignals(False)
        self.take = getattr(self.window_, "current_take", None)
        self.reload()

    def set_take(self, take: str) -> None:
        """Follow the main window's take."""
        self.take = take
        self.reload()

    def set_frame(self, frame: int) -> None:
        """Follow the main window's frame."""
        self.frame = int(frame)
        self.draw_frame()

    def step(self, frames: int) -> None:
        """Move this panel's frame by `frames` (within the take) and the shared cursor with it."""
        take = self.project.config.takes.get(self.take) if self.project is not None and self.take else None
        last = int(take.frames) - 1 if take is not None and take.frames else max(self.frame + frames, 0)
        self.set_frame(int(min(max(self.frame + frames, 0), last)))
        self.publish_frame(self.frame)

    def _pose_clicked(self, event) -> None:
        """A click on the pose-over-time plots moves to the frame at that take time."""
        if self.project is None:
            return
        for plot in (self.angle_plot, self.trans_plot, self.audio_plot):
            if plot.sceneBoundingRect().contains(event.scenePos()):
                t_s = plot.vb.mapSceneToView(event.scenePos()).x()
                self.step(int(round(t_s * float(self.project.config.rig.frame_rate))) - self.frame)
                return

    def _clear(self) -> None:
        """Empty every plot and the statistics."""
        self.data = {}
        for c in [*self.angle_curves, *self.trans_curves, self.audio_curve, self.before_curve, self.after_curve]:
            c.setData([], [])
        for _plot, _ax, mesh, pts, stable in self.views.values():
            for item in (mesh, pts, stable):
                item.setData([], [])
        self.scatter.setData([], [])
        self.stats_table.clearContents()
        self.draw_flags()
        self.info.setText("")

    @property
    def subject(self) -> str:
        """The subject shown."""
        return self.subject_box.currentText()

    def reload(self) -> None:
        """Read the current take's reconstruction from the store and redraw everything."""
        self.data = {}
        if self.project is None or not self.take or not self.subject:
            return
        if self.take not in self.project.config.takes and self.project.config.takes:
            self.take = next(iter(self.project.config.takes))
        from app.jobs import reconstruct

        res = reconstruct.load(self.project)
        d = res.arrays(self.project, self.take, self.subject) if res is not None else None
        if d is None:
            self.info.setText(f"{self.take} {self.subject}: not reconstructed yet — press Re-run")
            self.draw_flags()
            return
        self.data = d
        self.edges = d["edges"]
        self._fill_controls()
        self.draw_pose()
        self.draw_flags()
        self.draw_frame()

    def _fill_controls(self) -> None:
        d = self.data
        span = d["span"] if isinstance(d["span"], dict) else {}
        self.span_start.setValue(int(span.get("start", 0)))
        self.span_stop.setValue(int(span.get("stop", 10)))
        self.stable_edit.setText(",".join(str(i) for i in d["stable"]))
        valid = np.isfinite(d["pose"]).all(1)
        self.info.setText(f"reference {span.get('take', '?')} {span.get('start', '?')}:{span.get('stop', '?')}; "
                          f"{int(valid.sum())}/{len(valid)} frames posed")

    # -- drawing ------------------------------------------------------------------------------------
    def draw_frame(self) -> None:
        """The current frame's points (3 views) and the motion around it."""
        d = self.data
        if not d:
            return
        f = int(min(max(self.frame, 0), len(d["seat"]) - 1))
        shape = d["seat"][f]
        posed = bool(np.isfinite(shape).any())
        self.frame_note.setText("" if posed else f"frame {f} has no 3D shape (not tracked in two views, "
                                                 f"excluded, or outside the take): its views are left empty")
        for _plot, ax, mesh, pts, stable in self.views.values():
            p2 = shape[:, list(ax)]
            if len(self.edges):
                mesh.setData(*_segments(p2, self.edges))
            pts.setData(p2[:, 0], p2[:, 1])
            st = p2[d["stable"]] if d["stable"] else np.zeros((0, 2))
            stable.setData(st[:, 0], st[:, 1])
        lo, hi = max(0, f - SPAN_FRAMES), min(len(d["seat"]), f + SPAN_FRAMES + 1)
        self.before_curve.setData(*self._tracks(d["seat"][lo:hi]))
        self.after_curve.setData(*self._tracks(d["deformation"][lo:hi]))
        fps = float(self.project.config.rig.frame_rate)
        for c in self.cursors:
            c.setValue(f / fps)

    @staticmethod
    def _tracks(shapes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x, y with NaN breaks: each landmark's front-view path over the frames of `shapes` (T, M, 3)."""
        paths = np.concatenate([np.transpose(shapes[..., :2], (1, 0, 2)),
                                np.full((shapes.shape[1], 1, 2), np.nan)], axis=1).reshape(-1, 2)
        return paths[:, 0], paths[:, 1]

    def draw_pose(self) -> None:
        """Pose trajectories over the audio, the nod/yaw scatter and the statistics table."""
        d = self.data
        fps = float(self.project.config.rig.frame_rate)
        pose = d["pose"].astype(float)
        t = np.arange(len(pose)) / fps
        for i, c in enumerate(self.angle_curves):
            c.setData(t, pose[:, i], connect="finite")
        for i, c in enumerate(self.trans_curves):
            c.setData(t, pose[:, 3 + i], connect="finite")
        self.sigma_bands.update(t, pose[:, :3], d.get("pose_sigma"))
        band = self.sigma_bands.caption
        self.angle_plot.setTitle("rotation (deg)" + (f" — {band}" if band else ""))
        if d["audio"] is not None and len(d["audio"]):
            a = np.asarray(d["audio"], np.float32)  # drawn peak-downsampled to the view (see _pose_tab)
            self.audio_curve.setData(np.arange(len(a), dtype=np.float64) / 16000.0, a)
        else:
            self.audio_curve.setData([], [])
        ok = np.isfinite(pose[:, :3]).all(1)
        roll = pose[ok, 2]
        span = max(np.ptp(roll), 1e-9) if roll.size else 1.0
        cmap = pg.colormap.get("viridis")
        colours = cmap.map((roll - (roll.min() if roll.size else 0)) / span, mode="qcolor")
        self.scatter.setData(x=pose[ok, 1], y=pose[ok, 0], brush=list(colours))
        if roll.size:
            self.colour_bar.setLevels((float(roll.min()), float(roll.min() + span)))
        stats = d["pose_statistics"]
        for r, name in enumerate(AXES):
            for c, key in enumerate(("min", "max", "mean", "std")):
                v = stats[name][key]
                self.stats_table.setItem(r, c, QTableWidgetItem("—" if v is None else f"{v:.2f}"))

    def draw_flags(self) -> None:
        """The suspicious pose frames (read model's pose_flags): a row each in the flag table, shaded on the
        rotation plot in the flagged colour."""
        from app.gui.widgets.legend import FLAGGED_RGB, flagged_key_html

        for r in self.flag_regions:
            self.angle_plot.removeItem(r)
        self.flag_regions = []
        flags = self.data.get("pose_flags", []) if self.data else []
        self.flag_table.setRowCount(len(flags))
        fps = float(self.project.config.rig.frame_rate) if self.project is not None else 1.0
        for row, f in enumerate(flags):
            span = str(f["first"]) if f["first"] == f["last"] else f"{f['first']}–{f['last']}"
            for c, text in enumerate((span, str(f["frames"]), f["reason"])):
                item = QTableWidgetItem(text)
                item.setToolTip(f"frame {span}: {f['reason']}")
                self.flag_table.setItem(row, c, item)
            region = pg.LinearRegionItem(((f["first"] - 0.5) / fps, (f["last"] + 0.5) / fps), movable=False,
                                         brush=pg.mkBrush(*FLAGGED_RGB, 90), pen=pg.mkPen(FLAGGED_RGB))
            self.angle_plot.addItem(region)
            self.flag_regions.append(region)
        self.flag_table.resizeColumnsToContents()
        self.flag_label.setText(f"{flagged_key_html()} — {len(flags)} suspicious pose "
                                f"span{'s' if len(flags) != 1 else ''}" if flags else
                                f"{flagged_key_html()} — no suspicious pose frame")

    def _flag_jump(self, row: int, _col: int = 0) -> None:
        """Go to the first frame of a flagged span."""
        flags = self.data.get("pose_flags", []) if self.data else []
        if 0 <= row < len(flags):
            self.step(int(flags[row]["first"]) - self.frame)

    # -- editing ------------------------------------------------------------------------------------
    def suggest(self) -> None:
        """Fill in the lowest-motion neutral span and still, spread stable points of the current take (as many
        as are typed in, else as many as fix the rotation best), found in a background job
        (reconstruct.suggest_reference), showing their rigidity and spread."""
        from app.jobs.reconstruct import suggest_reference

        if not self.data:
            self.window_.status("Reconstruct the take first; suggestions need its 3D points.")
            return
        typed = self.stable_indices()
        started = self.window_.jobs.start(
            suggest_reference, self.project, self.take, self.subject,
            max(2, self.span_stop.value() - self.span_start.value()), max(3, len(typed)) if typed else None,
            title="Suggest reference", on_done=self._suggested, on_error=self.window_.show_error)
        if not started:
            self.window_.status("Another job is running; cancel it first (Esc).")

    def _suggested(self, choice: dict) -> None:
        """Show a suggestion (GUI thread)."""
        self.span_start.setValue(choice["start"])
        self.span_stop.setValue(choice["stop"])
        self.stable_edit.setText(",".join(str(i) for i in choice["stable"]))
        text = (f"suggested neutral span {choice['start']}:{choice['stop']} and stable points "
                f"{', '.join(str(i) for i in choice['stable'])}: "
                f"rigidity {choice['rigidity_mm']:.2f} mm, conditioning {choice['conditioning']:.1f}, "
                f"coverage {choice['coverage']:.2f}")
        self.info.setText(text)
        self.window_.status(text)

    def stable_indices(self) -> list[int] | None:
        """The stable points typed in (None when the field is empty or not a list of integers)."""
        text = self.stable_edit.text().strip()
        try:
            return [int(v) for v in text.replace(" ", "").split(",") if v] or None
        except ValueError:
            return None

    def rerun(self) -> None:
        """Re-run the stage with the edited neutral span and stable points (background job)."""
        if self.project is None or not self.take:
            self.window_.status("Open a project and pick a take first.")
            return
        if self.stable_edit.text().strip() and self.stable_indices() is None:
            self.window_.show_error("Stable points must be comma-separated integers, e.g. 27,28,39,42.")
            return
        from app.gui.commands import RunStageCommand

        overrides: dict[str, Any] = {
            "reference": {self.subject: {"take": self.take, "start": self.span_start.value(),
                                         "stop": self.span_stop.value()}}}
        if self.stable_indices():
            overrides["stable"] = {self.subject: self.stable_indices()}
        self.window_.start_stage(RunStageCommand("reconstruct", overrides=overrides),
                                 on_done=lambda _: self.reload())
