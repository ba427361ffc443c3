"""What the Tracking panel draws while stepping (offscreen, real widgets): each view's picture is the right
frame, its dots sit on the landmarks in their provenance colour, the cursor and counter follow; the read-ahead
decoder gives the same frames as a plain reader."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("PySide6")
from PySide6.QtCore import QPointF, Qt  # noqa: E402
from test_tracking_panel import open_tracking_panel  # noqa: E402
from tracking_fixture import RATE, make_tracked_project  # noqa: E402

from app.gui.widgets.frame_prefetch import FramePrefetch  # noqa: E402
from app.gui.widgets.stream_view import SOURCE_COLOURS  # noqa: E402
from capture.media import VideoReader, write_video  # noqa: E402
from capture.store import STATUS  # noqa: E402


@pytest.fixture
def tracked(tmp_path):
    """The tracked project with coloured frames (B, G, R all different, changing per frame): a channel mix-up
    on the way to the screen shows."""
    project = make_tracked_project(tmp_path / "tracked", frames=60)
    for ref in project.config.takes["T01"].cameras.values():
        path = project.resolve(ref.path)
        with VideoReader(path) as r:
            frames = [r.frame(i) for i in range(len(r))]
        tinted = [np.clip(f.astype(int) * [0.3, 0.6, 1.0] + [4 * i % 120, 40, 20], 0, 255).astype(np.uint8)
                  for i, f in enumerate(frames)]
        write_video(path, tinted, RATE, codec="ffv1")
    return project


def screen_rgb(view, xy) -> np.ndarray:
    """The colour the view's canvas shows at image point xy (rendered by Qt, read back from the widget)."""
    vp = view.canvas.viewport()
    img = vp.grab().toImage()
    p = view.canvas.mapFromScene(view.box.mapViewToScene(QPointF(*xy)))
    c = img.pixelColor(p.x(), p.y())
    return np.array([c.red(), c.green(), c.blue()])


def loneliest_point(xy: np.ndarray) -> int:
    """The landmark farthest from all others (its dot is not covered by a neighbour's)."""
    d = np.linalg.norm(xy[:, None] - xy[None], axis=2)
    d[np.arange(len(xy)), np.arange(len(xy))] = np.inf
    return int(np.argmax(d.min(axis=1)))


def test_keyboard_steps_draw_the_frame_the_landmarks_and_the_cursor(qtbot, tracked):
    w, p = open_tracking_panel(qtbot, tracked.root)
    p.go(5)
    p.setFocus()
    for _ in range(3):
        qtbot.keyClick(p, Qt.Key.Key_Right)
    qtbot.wait(20)
    assert p.frame == 8 and "frame 8 / 59" in p.frame_label.text()
    for cam, view in p.views.items():
        with VideoReader(tracked.resolve(tracked.config.takes["T01"].cameras[cam].path)) as r:
            truth = r.frame(8)  # BGR from an independent reader
        np.testing.assert_array_equal(view.image.image[..., :3], truth)
        lm = p.session.streams[cam].landmarks[8]
        np.testing.assert_allclose(view.landmarks.pos_xy, lm)
        assert p.timelines[cam].cursor.value() == 8
        i = loneliest_point(lm)
        np.testing.assert_allclose(screen_rgb(view, lm[i]), SOURCE_COLOURS[STATUS["tracked"]], atol=12)
        # away from the face the canvas shows the frame's own pixel (drawn without colour conversion)
        np.testing.assert_allclose(screen_rgb(view, (3.5, 3.5)), truth[3, 3, ::-1], atol=3)


def test_an_edited_point_is_drawn_in_the_corrected_colour(qtbot, tracked):
    w, p = open_tracking_panel(qtbot, tracked.root)
    p.go(12)
    view = p.views["A_left"]
    lm = p.session.streams["A_left"].landmarks[12]
    i = loneliest_point(lm)
    p.on_points_moved("A_left", [i], (lm[i] + [2.0, 1.0])[None])
    qtbot.waitUntil(lambda: "saved" in p.saved_label.text(), timeout=5000)
    qtbot.wait(20)
    new = p.session.streams["A_left"].landmarks[12, i]
    np.testing.assert_allclose(screen_rgb(view, new), SOURCE_COLOURS[STATUS["corrected"]], atol=12)
    j = (i + 20) % 68  # an untouched neighbour keeps the tracked colour
    assert view.landmarks.pos_xy[j].tolist() == lm[j].tolist()


def test_read_ahead_gives_the_same_frames_as_a_plain_reader(tracked):
    take = tracked.config.takes["T01"]
    paths = {cam: tracked.resolve(ref.path) for cam, ref in take.cameras.items() if cam.startswith("A_")}
    src = FramePrefetch({cam: VideoReader(path, pixel_format="bgra") for cam, path in paths.items()})
    plain = {cam: VideoReader(path) for cam, path in paths.items()}
    try:
        # forward steps with the next frame read ahead, a mispredicted read-ahead, a jump back, a big jump
        order = [0, 1, 2, 3, 2, 1, 30, 31, 59, 10]
        for f in order:
            got = src.get({cam: f for cam in paths})
            for cam, img in got.items():
                np.testing.assert_array_equal(img[..., :3], plain[cam].frame(f), err_msg=f"{cam} frame {f}")
            src.prefetch({cam: f + 1 for cam in paths})
        src.prefetch({cam: 45 for cam in paths})  # in flight when the source is closed
    finally:
        src.close()
        for r in plain.values():
            r.close()
    assert src.readers == {}
