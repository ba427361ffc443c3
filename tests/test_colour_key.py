"""One meaning per colour: the timeline's own marks (cursor, spans, edges, audio) use no status colour, and
bad frames one good frame apart are one span in the Tracking panel's queue."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

pytest.importorskip("PySide6")
from app.gui.widgets import timeline as T  # noqa: E402
from app.gui.widgets.stream_view import SOURCE_COLOURS  # noqa: E402
from tracking.review_queue import QueueItem, spans  # noqa: E402


def _dist(a, b) -> float:
    return float(np.linalg.norm(np.subtract(a[:3], b[:3], dtype=float)))


def test_timeline_colours_are_no_status_colour_and_differ_from_each_other():
    marks = {"cursor": T.CURSOR_RGB, "utterance": T.UTTERANCE_RGBA, "excluded": T.EXCLUDED_RGBA,
             "edge": T.EDGE_RGB, "audio": T.AUDIO_RGBA}
    for name, rgb in marks.items():
        for code, status in SOURCE_COLOURS.items():
            assert _dist(rgb, status) > 40, (name, code)
    for (a, x), (b, y) in itertools.combinations(marks.items(), 2):
        assert _dist(x, y) > 30, (a, b)


def test_alternating_bad_frames_are_one_span():
    items = [QueueItem(camera="A_left", frame=f, score=1.0 + f / 1000, reasons=["fit"]) for f in range(409, 426, 2)]
    assert len(spans(items, max_gap=1)) == 9          # the queue as it was: nine one-frame spans
    merged = spans(items, max_gap=2)
    assert len(merged) == 1 and (merged[0].first, merged[0].last, merged[0].count) == (409, 425, 9)


def test_a_camera_without_footage_says_why_and_when():
    from app.gui.widgets.frame_viewer import no_footage_text

    assert no_footage_text(-12, 300, 40) == "not recording yet: footage from frame 40"
    assert no_footage_text(300, 300, 40) == "not recording: footage ended at frame 339"


def test_animation_mesh_has_no_triangle_across_a_gap():
    from scipy.spatial import Delaunay

    from capture.animation import LONG_EDGE_FACTOR, triangulation
    from capture.mean_face import mean_face_68

    xy = mean_face_68()[:, :2]
    full = Delaunay(xy).simplices

    def sides(tris):
        return np.stack([np.linalg.norm(xy[tris[:, i]] - xy[tris[:, (i + 1) % 3]], axis=1) for i in range(3)], 1)

    median = float(np.median(sides(full)))
    assert sides(full).max() > 5 * median                 # the plain Delaunay mesh bridges gaps of the face
    tris = triangulation(xy)
    assert 0 < len(tris) < len(full) and sides(tris).max() < sides(full).max()
    assert set(np.unique(tris)) == set(range(68))          # every landmark is still drawn
    too_long = sides(tris).max(axis=1) > LONG_EDGE_FACTOR * median
    for t in tris[too_long]:                              # a long one kept only where a corner needs it
        assert any((tris[~too_long] == c).sum() == 0 for c in t)
