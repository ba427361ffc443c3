"""Tracking panel: three views of a subject, timelines, editing with undo, bad-frame queue, retrain loop.

Keyboard first (F1 lists everything): Right/Left ±1 frame, Shift ±10, N/P next/previous bad frame,
Ctrl+arrows nudge the selected points (Shift for 0.1 px), A add frame to the training set, F fit from
here, Z reset selected points to the model fit, B rebuild, T re-track, I/O in/out marks, E exclude,
G in-between the marked span, M maximise the view under focus, Ctrl+Z / Ctrl+Shift+Z undo / redo.
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QComboBox,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QScrollArea,
    QSplitter,
    QTableWidget,
    QTableWidgetItem,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from app.gui.commands import AnnotationCommand, ExclusionCommand, MovePointsCommand
from app.gui.panels.base import PanelBase
from app.gui.widgets.frame_prefetch import FramePrefetch
from app.gui.widgets.frame_viewer import no_footage_text, waveform_envelope
from app.gui.widgets.legend import ColourKey, tracking_help_html
from app.gui.widgets.stream_view import StreamView, mesh_edges
from app.gui.widgets.timeline import Timeline
from app.jobs.tracking_session import TrackingSession
from capture.media import VideoReader, read_audio
from capture.store import STATUS_NAMES
from tracking.markup import markup_for
from tracking.review_queue import spans

SHORTCUTS = [
    ("Right / Left", "next / previous frame"), ("Shift+Right / Shift+Left", "±10 frames"),
    ("N / P", "next / previous frame in the bad-frame queue"), ("Ctrl+Arrows", "nudge selected points 1 px"),
    ("Ctrl+Shift+Arrows", "nudge selected points 0.1 px"), ("Shift+drag", "lasso-select points"),
    ("A", "add this frame to the training set"), ("F", "fit from here (this frame, seeded by the edit)"),
    ("Z", "reset selected points to the model fit"), ("B", "rebuild the model"), ("T", "re-track the stream"),
    ("I / O", "set in / out mark"), ("E", "exclude the marked span"), ("G", "in-between the marked span"),
    ("M", "maximise / restore the current view"), ("Tab", "next camera"), ("Ctrl+Z / Ctrl+Shift+Z", "undo / redo"),
    ("F1", "this help"),
]


class Panel(PanelBase):
    """The data wrangler's workspace."""

    HELP = tracking_help_html()

    def __init__(self, window) -> None:
        super().__init__(window)
        self.session: TrackingSession | None = None
        self.readers: dict[str, VideoReader] = {}
        self.source = FramePrefetch({})  # all reads of self.readers go through it (worker threads decode ahead)
        self.views: dict[str, StreamView] = {}
        self.timelines: dict[str, Timeline] = {}
        self.frame = 0
        self.current_camera: str | None = None
        self.marks = [None, None]
        self.queue_items = []
        self.last_seq = 0
        self.draw_images = True
        self.propose_frames = 8  # frames the "Propose landmarks" button annotates, and how many it samples
        self.propose_samples = 300
        self.setFocusPolicy(Qt.FocusPolicy.StrongFocus)  # keyboard first: the panel takes the focus
        self._build()
        window.take_changed.connect(self._take_changed)
        self.follow_frames(self._follow)

    # -- layout ---------------------------------------------------------------------------------
    def _build(self) -> None:
        lay = QVBoxLayout(self)
        top = QHBoxLayout()
        self.subject_box = QComboBox()
        self.subject_box.setToolTip("Subject whose three cameras are shown")
        self.subject_box.currentTextChanged.connect(lambda _: self._reload_session())
        self.frame_label = QLabel("no take")
        self.saved_label = QLabel("")
        self.saved_label.setObjectName("savedLabel")
        help_button = QPushButton("Shortcuts (F1)")
        help_button.clicked.connect(self.show_help)
        top.addWidget(QLabel("Subject"))
        top.addWidget(self.subject_box)
        top.addWidget(self.frame_label, 1)
        top.addWidget(self.saved_label)
        top.addWidget(self.frame_lock())
        top.addWidget(help_button)
        lay.addLayout(top)
        body = QSplitter(Qt.Orientation.Horizontal)
        left = QWidget()
        self.left_lay = QVBoxLayout(left)
        self.left_lay.setContentsMargins(0, 0, 0, 0)
        self.view_row = QSplitter(Qt.Orientation.Horizontal)
        self.left_lay.addWidget(self.view_row, 5)
        strips = QWidget()                  # the timelines scroll: each keeps its readable height (>= 100 px)
        self.timeline_box = QVBoxLayout(strips)
        self.timeline_box.setContentsMargins(0, 0, 0, 0)
        self.timeline_scroll = QScrollArea()
        self.timeline_scroll.setWidgetResizable(True)
        self.timeline_scroll.setFrameShape(QScrollArea.Shape.NoFrame)
        self.timeline_scroll.setWidget(strips)
        self.left_lay.addWidget(self.timeline_scroll, 2)
        self.colour_key = ColourKey()
        self.left_lay.addWidget(self.colour_key)
        body.addWidget(left)
        body.addWidget(self._side())
        body.setStretchFactor(0, 5)
        body.setStretchFactor(1, 1)
        body.setSizes([1100, 280])
        lay.addWidget(body)
        self._shortcuts()

    def _side(self) -> QWidget:
        tabs = QTabWidget()
        q = QWidget()
        ql = QVBoxLayout(q)
        self.queue_count = QLabel("queue: –")
        self.queue_table = QTableWidget(0, 4)
        self.queue_table.setHorizontalHeaderLabels(["camera", "frames", "count", "worst reason"])
        self.queue_table.verticalHeader().setVisible(False)
        self.queue_table.setEditTriggers(QTableWidget.EditTrigger.NoEditTriggers)
        self.queue_table.setSelectionBehavior(QTableWidget.SelectionBehavior.SelectRows)
        self.queue_table.cellClicked.connect(self._queue_jump)
        self.queue_table.cellActivated.connect(self._queue_jump)
        self.queue_table.setToolTip("runs of consecutive bad frames per camera, worst first; N / P step frame by frame")
        ql.addWidget(self.queue_count)
        ql.addWidget(self.queue_table)
        tabs.addTab(q, "Bad frames")
        s = QWidget()
        sl = QVBoxLayout(s)
        self.suggest_list = QListWidget()
        self.suggest_list.itemClicked.connect(lambda it: self.go(it.data(Qt.ItemDataRole.UserRole)))
        sl.addWidget(QLabel("Frames most worth annotating"))
        sl.addWidget(self.suggest_list)
        self.propose_button = QPushButton("Propose landmarks on suggested frames")
        self.propose_button.setToolTip("generic 68-point landmarks on frames spread over the stream's appearance, "
                                       "stored as auto annotations to accept or correct (extra: [landmarks])")
        self.propose_button.clicked.connect(self.propose_landmarks)
        sl.addWidget(self.propose_button)
        sl.addWidget(QLabel("Training set (auto = proposed, not yet reviewed)"))
        self.annotation_list = QListWidget()
        self.annotation_list.itemClicked.connect(lambda it: self.go(it.data(Qt.ItemDataRole.UserRole)))
        sl.addWidget(self.annotation_list)
        self.accept_button = QPushButton("Accept proposed landmarks of this frame")
        self.accept_button.setToolTip("approve this frame's auto annotation as it is; moving its points instead "
                                      "makes it corrected")
        self.accept_button.clicked.connect(self.accept_proposal)
        sl.addWidget(self.accept_button)
        tabs.addTab(s, "Suggestions")
        a = QWidget()
        al = QVBoxLayout(a)
        for text, fn, tip in (("Add to training set (A)", self.add_annotation, "hand-labelled frame for the AAM"),
                              ("Fit from here (F)", self.fit_here, "run the model on this frame, seeded by the edit"),
                              ("Rebuild model (B)", self.rebuild, "rebuild the stream's AAM from its training set"),
                              ("Re-track (T)", self.retrack, "re-track the stream, keeping manual edits"),
                              ("In-between marks (G)", self.inbetween, "fill between the I/O marks by re-fitting"),
                              ("Exclude marks (E)", self.exclude_marked, "exclude the span from everything")):
            b = QPushButton(text)
            b.setToolTip(tip)
            b.clicked.connect(fn)
            al.addWidget(b)
        self.result_label = QLabel("")
        self.result_label.setWordWrap(True)
        al.addWidget(self.result_label)
        al.addStretch(1)
        tabs.addTab(a, "Retrain")
        return tabs

    def _shortcuts(self) -> None:
        keys = {
            "Right": lambda: self.go(self.frame + 1), "Left": lambda: self.go(self.frame - 1),
            "Shift+Right": lambda: self.go(self.frame + 10), "Shift+Left": lambda: self.go(self.frame - 10),
            "N": lambda: self.next_bad(1), "P": lambda: self.next_bad(-1),
            "Ctrl+Right": lambda: self.nudge(1, 0), "Ctrl+Left": lambda: self.nudge(-1, 0),
            "Ctrl+Up": lambda: self.nudge(0, -1), "Ctrl+Down": lambda: self.nudge(0, 1),
            "Ctrl+Shift+Right": lambda: self.nudge(0.1, 0), "Ctrl+Shift+Left": lambda: self.nudge(-0.1, 0),
            "Ctrl+Shift+Up": lambda: self.nudge(0, -0.1), "Ctrl+Shift+Down": lambda: self.nudge(0, 0.1),
            "A": self.add_annotation, "F": self.fit_here, "Z": self.reset_to_fit, "B": self.rebuild,
            "T": self.retrack, "I": lambda: self.set_mark(0), "O": lambda: self.set_mark(1),
            "E": self.exclude_marked, "G": self.inbetween, "M": self.toggle_maximise, "Tab": self.next_camera,
            "F1": self.show_help,
        }
        self.add_shortcuts(keys)

    # -- project / take -------------------------------------------------------------------------
    def _clear_views(self) -> None:
        """Remove every stream's view and timeline (nothing of a closed project stays on screen)."""
        for w in list(self.views.values()) + list(self.timelines.values()):
            w.setParent(None)
            w.deleteLater()
        self.views, self.timelines = {}, {}

    def _follow(self, frame: int) -> None:
        """Follow the shared frame cursor."""
        if self.session is not None and frame != self.frame:
            self.go(frame)

    def set_project(self, project) -> None:
        self.session = None
        self._close_readers()
        if project is None:
            self._clear_views()
            self.frame_label.setText("no take")
            self.queue_table.setRowCount(0)
            self.suggest_list.clear()
        self.subject_box.blockSignals(True)
        self.subject_box.clear()
        if project is not None:
            self.subject_box.addItems([s.name for s in project.config.rig.subjects])
        self.subject_box.blockSignals(False)
        if project is not None and self.window_.current_take:
            self._take_changed(self.window_.current_take)

    def _take_changed(self, take: str) -> None:
        self._reload_session()

    def _reload_session(self) -> None:
        project = self.window_.project
        take = self.window_.current_take
        subject = self.subject_box.currentText()
        if project is None or not take or not subject:
            return
        try:
            self.load(TrackingSession(project, take, subject))
        except Exception as e:  # noqa: BLE001 - shown as a dialog
            self.window_.show_error(e)

    def load(self, session: TrackingSession) -> None:
        """Show a session: one view and one timeline per camera of its subject."""
        self._close_readers()
        self.session = session
        self._clear_views()
        take = session.take
        wave = self._waveform(session)
        edges = self._edges(session)
        for cam in session.cameras:
            if cam in take.cameras:
                # BGRA is what the views draw without any conversion (QImage RGB32 over the decoder's buffer)
                self.readers[cam] = VideoReader(session.project.resolve(take.cameras[cam].path), pixel_format="bgra")
            v = StreamView(cam)
            v.edges = edges
            v.points_moved.connect(self.on_points_moved)
            v.selection_changed.connect(self._selection_changed)
            v.maximise_requested.connect(self.toggle_maximise)
            self.view_row.addWidget(v)
            self.views[cam] = v
            t = Timeline(cam)
            t.frame_clicked.connect(self.go)
            self.timeline_box.addWidget(t)
            self.timelines[cam] = t
            self._wave = wave
        self.source = FramePrefetch(self.readers)
        self.current_camera = session.cameras[len(session.cameras) // 2]
        self._fix_frame_label(session)
        self.refresh_timelines()
        self.refresh_queue()
        self._restore_state()

    def _fix_frame_label(self, session: TrackingSession) -> None:
        """Size the frame counter for its longest text once: a fixed-size label's setText never re-lays out
        (and so never repaints) the window on a frame step."""
        last = session.frames - 1
        longest = self._frame_text(session.take.name, int("8" * len(str(last))), last, True)
        fm = self.frame_label.fontMetrics()
        self.frame_label.setFixedSize(fm.horizontalAdvance(longest) + 12, self.frame_label.sizeHint().height())

    @staticmethod
    def _frame_text(take: str, frame: int, last: int, excluded: bool) -> str:
        """The frame counter's text."""
        return f"take {take}  frame {frame} / {last}{' · EXCLUDED' if excluded else ''}"

    def _edges(self, session: TrackingSession) -> np.ndarray | None:
        """The mesh drawn over the points: the project markup's triangles (else Delaunay of a shown shape)."""
        markup = markup_for(session.project, session.n_points)
        for s in session.streams.values():
            ok = np.flatnonzero(np.isfinite(s.landmarks).all(axis=(1, 2)))
            if ok.size:
                return mesh_edges(markup.mesh(s.landmarks[ok[0]]))
        return None

    def _waveform(self, session: TrackingSession):
        audio = session.take.audio.get(session.subject)
        if audio is None:
            return None
        try:
            y, rate = read_audio(session.project.resolve(audio.path), 16000, mixdown=True)
        except Exception:  # noqa: BLE001 - no waveform is not fatal
            return None
        t, a = waveform_envelope(y, rate, 3000)
        return t * float(session.project.config.rig.frame_rate) - audio.offset_frames, a

    def _close_readers(self) -> None:
        self.source.close()  # waits for background decodes, then closes the readers
        self.readers = {}

    # -- drawing --------------------------------------------------------------------------------
    def go(self, frame: int) -> None:
        """Show frame `frame` in every view (all views' pictures decoded in parallel), then read the next ahead."""
        if self.session is None:
            return
        previous = self.frame
        self.frame = int(min(max(frame, 0), self.session.frames - 1))
        s = self.session
        local = {cam: self.frame - s.take.cameras[cam].offset_frames for cam in self.readers}
        recording = {cam: 0 <= i < self.source.frames_in(cam) for cam, i in local.items()}
        images = self.source.get({c: i for c, i in local.items() if recording[c]}) if self.draw_images else {}
        for cam, view in self.views.items():
            st = s.streams[cam]
            rec = recording.get(cam, True)
            if self.draw_images and not rec:
                view.image.clear()  # never leave another frame's picture up
            status = STATUS_NAMES.get(int(st.status[self.frame]), "?") if rec else no_footage_text(
                local[cam], self.source.frames_in(cam), s.take.cameras[cam].offset_frames)
            kind = st.kinds.get(self.frame, "manual")
            extra = (" · training" + ("" if kind == "manual" else f" ({kind})")) if self.frame in st.annotated else ""
            view.show(images.get(cam), st.landmarks[self.frame], st.point_source[self.frame], status + extra)
            self.timelines[cam].set_frame(self.frame)
        self.frame_label.setText(self._frame_text(s.take.name, self.frame, s.frames - 1, s.excluded(self.frame)))
        self._cross_view()
        self.publish_frame(self.frame)
        if self.draw_images:
            step = self.frame - previous if 0 < abs(self.frame - previous) <= 10 else 1
            self.source.prefetch({c: i + step for c, i in local.items()})  # decoded while this frame paints

    def refresh_timelines(self) -> None:
        """Redraw every stream's timeline from the session arrays."""
        if self.session is None:
            return
        rows = self._utterances()
        for cam, t in self.timelines.items():
            st = self.session.streams[cam]
            edited = (st.point_source == STATUS_NAMES_INV["corrected"]).any(axis=1)
            t.set_data(st.fit_error, st.status, edited, self._wave, rows, self.session.exclusions)

    def _utterances(self) -> list[tuple[int, int, str]]:
        from app.jobs.info import utterance_rows

        try:
            rows = utterance_rows(self.session.project)
        except Exception:  # noqa: BLE001 - no table yet
            return []
        return [(int(r["start_frame"]), int(r["end_frame"]), str(r.get("transcript", ""))) for r in rows
                if r.get("take") == self.session.take.name and r.get("subject") == self.session.subject]

    def refresh_queue(self) -> None:
        """Recompute the bad-frame queue and the annotation suggestions."""
        if self.session is None:
            return
        self.queue_items = self.session.queue()
        self._queue_pos = -1
        self.queue_spans = spans(self.queue_items, max_gap=2)   # bad frames one good frame apart: one span
        self.queue_table.setRowCount(min(len(self.queue_spans), 2000))
        for row, sp in enumerate(self.queue_spans[:2000]):
            frames = f"{sp.first}" if sp.first == sp.last else f"{sp.first}–{sp.last}"
            reason = f"{', '.join(sp.worst.reasons)} (score {sp.worst.score:.1f} at {sp.worst.frame})"
            for col, text in enumerate((sp.camera, frames, str(sp.count), reason)):
                cell = QTableWidgetItem(text)
                cell.setToolTip(text)
                self.queue_table.setItem(row, col, cell)
        self.queue_table.resizeColumnsToContents()
        self.queue_count.setText(f"{len(self.queue_items)} frames in {len(self.queue_spans)} spans to look at")
        self.suggest_list.clear()
        if self.current_camera:
            for f, d in self.session.suggestions(self.current_camera, 10):
                item = QListWidgetItem(f"{self.current_camera} frame {f}  novelty {d:.3f}")
                item.setData(Qt.ItemDataRole.UserRole, f)
                self.suggest_list.addItem(item)
        self.refresh_annotations()

    def refresh_annotations(self) -> None:
        """List the current stream's training frames with their kind (auto ones first: they await review)."""
        self.annotation_list.clear()
        if self.session is None or not self.current_camera:
            return
        kinds = self.session.streams[self.current_camera].kinds
        for f in sorted(kinds, key=lambda f: (kinds[f] != "auto", f)):
            item = QListWidgetItem(f"{self.current_camera} frame {f}  {kinds[f]}")
            item.setData(Qt.ItemDataRole.UserRole, f)
            self.annotation_list.addItem(item)

    def propose_landmarks(self) -> None:
        """Generic landmarks on frames spread over the current stream's appearance, as a background job."""
        from app.jobs.annotate import propose

        if self.session is None or not self.current_camera:
            return
        self.window_.run_job(propose, self.session.project, self.session.take.name, self.current_camera,
                             self.propose_frames, max_samples=self.propose_samples,
                             title=f"propose landmarks {self.current_camera}", on_done=self._proposed)

    def _proposed(self, result) -> None:
        self.session.reload()
        self.refresh_timelines()
        self.refresh_queue()
        self.result_label.setText(f"proposed landmarks on frames {result['frames']}: accept or correct each")
        if result["frames"]:
            self.go(result["frames"][0])

    def accept_proposal(self) -> None:
        """Accept the current frame's auto annotation as it is."""
        if self.session is None or not self.current_camera:
            return
        try:
            self.session.accept_annotation(self.current_camera, self.frame)
        except Exception as e:  # noqa: BLE001
            self.window_.show_error(e)
            return
        self.refresh_annotations()
        self.go(self.frame)

    def _cross_view(self) -> None:
        """Epipolar curves of the selected points and the re-triangulated reprojections in the other views."""
        s = self.session
        if s is None or len(s.calibration) < 2 or self.current_camera not in s.calibration:
            for v in self.views.values():
                v.show_cross_view([], None)
            return
        src = self.current_camera
        sel = sorted(self.views[src].selected)
        if not sel:  # overlays only follow a selection; stepping stays cheap
            for v in self.views.values():
                v.show_cross_view([], None)
            return
        reproj, err = s.reproject(self.frame)
        for cam, v in self.views.items():
            if cam == src or cam not in s.calibration:
                v.show_cross_view([], None)
                continue
            curves = [s.epipolar_curve(src, cam, s.streams[src].landmarks[self.frame, i]) for i in sel
                      if np.isfinite(s.streams[src].landmarks[self.frame, i]).all()]
            pts = reproj.get(cam)
            v.show_cross_view(curves, pts[sel] if (pts is not None and sel) else pts)
        if err:
            worst = max(err, key=lambda c: np.nanmedian(err[c]))
            flag = [c for c in err if np.nanmedian(err[c]) > 4.0]
            msg = f"reprojection error {np.nanmedian(err[worst]):.2f} px ({worst})"
            self.window_.status(msg + (f" — check {', '.join(flag)}" if flag else ""), 4000)

    # -- editing --------------------------------------------------------------------------------
    def _notify(self, camera: str, frame: int, seq: int) -> None:
        """After an edit is durable: say so and redraw."""
        self.last_seq = seq
        self.saved_label.setText(f"saved (edit #{seq})")
        if frame == self.frame:
            self.go(self.frame)
        self.refresh_timelines()

    def on_points_moved(self, camera: str, points: list[int], xy) -> None:
        """A drag ended: journal it through an undoable command."""
        if self.session is None:
            return
        cmd = MovePointsCommand(self.session, camera, self.frame, points, np.asarray(xy), self._notify)
        self.window_.undo_stack.push(cmd)

    def _selection_changed(self, camera: str, selected) -> None:
        self.current_camera = camera
        for cam, v in self.views.items():
            if cam != camera and v.selected:
                v.selected = set()
                v.show(None, self.session.streams[cam].landmarks[self.frame],
                       self.session.streams[cam].point_source[self.frame], v.title.text().split(" — ")[-1])
        self._cross_view()

    def nudge(self, dx: float, dy: float) -> None:
        """Move the selected points of the current view by (dx, dy) px."""
        if self.session is None or not self.current_camera:
            return
        sel = sorted(self.views[self.current_camera].selected)
        if not sel:
            self.window_.status("Select points first (click, or Shift+drag a lasso).")
            return
        xy = self.session.streams[self.current_camera].landmarks[self.frame, sel] + [dx, dy]
        self.window_.undo_stack.push(MovePointsCommand(self.session, self.current_camera, self.frame, sel, xy,
                                                       self._notify, "nudge"))

    def add_annotation(self) -> None:
        """Add the current frame of the current camera to its training set."""
        if self.session is None or not self.current_camera:
            return
        try:
            self.window_.undo_stack.push(AnnotationCommand(self.session, self.current_camera, self.frame,
                                                           self._notify))
        except Exception as e:  # noqa: BLE001
            self.window_.show_error(e)

    def set_mark(self, which: int) -> None:
        """Set the in (0) or out (1) mark at the current frame."""
        self.marks[which] = self.frame
        self.window_.status(f"{'in' if which == 0 else 'out'} mark at frame {self.frame}; marks {self.marks}")

    def _marked_span(self) -> tuple[int, int] | None:
        a, b = self.marks
        if a is None or b is None or a == b:
            self.window_.show_error("Set the in (I) and out (O) marks first.")
            return None
        return min(a, b), max(a, b)

    def exclude_marked(self) -> None:
        """Exclude the span between the marks (inclusive) from everything downstream."""
        span = self._marked_span()
        if span is None or self.session is None:
            return
        self.window_.undo_stack.push(ExclusionCommand(self.session, span[0], span[1] + 1, "excluded by hand",
                                                      self._notify))
        self.refresh_queue()

    # -- model operations (AAM engine) ----------------------------------------------------------
    def _engine(self):
        from app.jobs import tracking_engine

        return tracking_engine

    def fit_here(self) -> None:
        """Fit the stream's model on this frame, seeded by the current (edited) shape."""
        self._run_engine("fit_frame")

    def reset_to_fit(self) -> None:
        """Reset the selected points to the model's fit of this frame."""
        self._run_engine("reset_points")

    def _run_engine(self, what: str) -> None:
        if self.session is None or not self.current_camera:
            return
        try:
            eng = self._engine()
            xy = eng.fit_frame(self.session, self.current_camera, self.frame, self._frame_image(self.current_camera))
        except Exception as e:  # noqa: BLE001
            self.window_.show_error(e)
            return
        pts = list(range(len(xy)))
        if what == "reset_points":
            pts = sorted(self.views[self.current_camera].selected) or pts
        self.window_.undo_stack.push(MovePointsCommand(self.session, self.current_camera, self.frame, pts, xy[pts],
                                                       self._notify, "fit from here" if what == "fit_frame"
                                                       else "reset to fit"))

    def _frame_image(self, cam: str, frame: int | None = None) -> np.ndarray:
        """A frame (default: the current one) of a camera, BGR (as the tracking engine expects)."""
        frame = self.frame if frame is None else frame
        local = frame - self.session.take.cameras[cam].offset_frames
        return np.ascontiguousarray(self.source.read(cam, local)[..., :3])  # BGRA -> BGR

    def rebuild(self) -> None:
        """Rebuild the current stream's AAM from its training set (a job), then report held-out error."""
        if self.session is None or not self.current_camera:
            return
        eng = self._engine()
        self.window_.run_job(eng.rebuild, self.session, self.current_camera, title=f"rebuild {self.current_camera}",
                             on_done=self._rebuilt)

    def _rebuilt(self, result) -> None:
        self.result_label.setText(result.summary())
        self.last_rebuild = result

    def retrack(self) -> None:
        """Re-track the current stream (the marked span, or all), keeping manual edits."""
        if self.session is None or not self.current_camera:
            return
        a, b = self.marks
        span = (min(a, b), max(a, b) + 1) if a is not None and b is not None and a != b else (0, self.session.frames)
        eng = self._engine()
        self.window_.run_job(eng.retrack, self.session, self.current_camera, span[0], span[1],
                             title=f"re-track {self.current_camera}", on_done=self._retracked)

    def _retracked(self, result) -> None:
        self.session.reload()
        self.refresh_timelines()
        self.refresh_queue()
        self.go(self.frame)
        self.result_label.setText(str(result))

    def inbetween(self) -> None:
        """Fill the marked span by re-fitting from both ends (plain interpolation without a model)."""
        span = self._marked_span()
        if span is None or self.session is None or not self.current_camera:
            return
        session, cam, source, eng = self.session, self.current_camera, self.source, self._engine()
        offset = session.take.cameras[cam].offset_frames

        def frame_image(frame: int) -> np.ndarray:   # on the worker: the locked, shared reader of the stream
            return np.ascontiguousarray(source.read(cam, frame - offset)[..., :3])

        self.window_.run_job(lambda _ctx: eng.inbetween_fill(session, cam, span[0], span[1], frame_image),
                             title=f"in-between {cam}", on_done=lambda shapes: self._inbetweened(cam, span[0], shapes))

    def _inbetweened(self, camera: str, start: int, shapes: list) -> None:
        """The worker's in-between shapes (GUI thread): journal them and redraw."""
        if self.session is None or camera not in self.session.streams:
            return
        self._engine().apply_inbetween(self.session, camera, start, shapes)
        self.refresh_timelines()
        self.go(self.frame)

    # -- navigation -----------------------------------------------------------------------------
    def next_bad(self, direction: int) -> None:
        """Jump to the next (or previous) frame of the queue, in queue order."""
        if not self.queue_items:
            self.window_.status("No frames in the bad-frame queue.")
            return
        pos = min(max(getattr(self, "_queue_pos", -1) + direction, 0), len(self.queue_items) - 1)
        self._queue_pos = pos
        it = self.queue_items[pos]
        for row, sp in enumerate(self.queue_spans[:2000]):
            if sp.camera == it.camera and sp.first <= it.frame <= sp.last:
                self.queue_table.selectRow(row)
                break
        self.current_camera = it.camera
        self.go(it.frame)
        self.queue_count.setText(f"{pos + 1} of {len(self.queue_items)} frames to look at")

    def _queue_jump(self, row: int, _col: int = 0) -> None:
        """Jump to the worst frame of the clicked span."""
        sp = self.queue_spans[row]
        self.current_camera = sp.camera
        self.go(sp.worst.frame)

    def next_camera(self) -> None:
        """Move the focus to the next camera's view."""
        if not self.views:
            return
        cams = list(self.views)
        self.current_camera = cams[(cams.index(self.current_camera) + 1) % len(cams)]
        self.window_.status(f"camera {self.current_camera}")

    def toggle_maximise(self, camera: str | None = None) -> None:
        """Show only one view (or all again)."""
        camera = camera if isinstance(camera, str) else self.current_camera
        solo = all(not v.isVisible() for c, v in self.views.items() if c != camera)
        for c, v in self.views.items():
            v.setVisible(solo or c == camera)

    def help_keys(self) -> list[tuple[str, str]]:
        """The keys listed in the F1 help (mouse gestures included)."""
        return list(SHORTCUTS)

    # -- state ----------------------------------------------------------------------------------
    def _state_key(self) -> str:
        s = self.session
        return f"tracking/{s.project.root.resolve()}/{s.take.name}/{s.subject}"

    def save_state(self) -> None:
        """Remember frame, camera, queue position and zoom for this take and subject."""
        if self.session is None:
            return
        st = self.window_.settings
        key = self._state_key()
        st.setValue(f"{key}/frame", self.frame)
        st.setValue(f"{key}/camera", self.current_camera)
        st.setValue(f"{key}/queue_row", getattr(self, "_queue_pos", -1))
        for cam, v in self.views.items():
            st.setValue(f"{key}/zoom/{cam}", v.view_range())
        st.sync()

    def _restore_state(self) -> None:
        st = self.window_.settings
        key = self._state_key()
        self.current_camera = st.value(f"{key}/camera", self.current_camera) or self.current_camera
        stream = self.session.streams.get(self.current_camera)
        seen = np.flatnonzero(np.isfinite(stream.landmarks).all(axis=(1, 2))) if stream is not None else []
        frame = int(st.value(f"{key}/frame", seen[0] if len(seen) else 0) or 0)
        row = int(st.value(f"{key}/queue_row", -1) or -1)
        self.go(frame)
        if 0 <= row < len(self.queue_items):
            self._queue_pos = row
        for cam, v in self.views.items():
            rng = st.value(f"{key}/zoom/{cam}")
            if rng:
                v.set_view_range([[float(x) for x in r] for r in rng])

    def hideEvent(self, event) -> None:  # noqa: N802 - Qt override
        self.save_state()
        super().hideEvent(event)


STATUS_NAMES_INV = {v: k for k, v in STATUS_NAMES.items()}
