"""No hidden process-wide state: pool workers set their own OpenCV threads once, journals own their edit kinds."""

from __future__ import annotations

import cv2
import pytest

from geometry.errors import InputError


def _opencv_threads(task: dict) -> int:
    """Task run in a pool worker: the OpenCV thread count that worker runs with."""
    return cv2.getNumThreads()


def test_tracking_pool_workers_set_opencv_threads_in_their_initializer():
    from app.jobs.track import stream_worker_init
    from tracking.executor import make_executor

    before = cv2.getNumThreads()
    seen: list[int] = []
    ex = make_executor(2, initializer=stream_worker_init)
    ex.run(_opencv_threads, [{"i": 0}, {"i": 1}], lambda task, result, err: seen.append(err or result))
    assert seen == [1, 1]
    assert cv2.getNumThreads() == before  # the submitting process (the GUI's, say) is left as it was


def test_journal_accepts_exactly_the_appliers_it_was_given(tmp_path):
    from capture import edits
    from capture.journal import Appliers, Journal, register_appliers

    assert set(register_appliers().single) == set(edits.APPLIERS) | {"set_utterance"}
    only_status = Journal(tmp_path / "a", Appliers({"set_status": edits.APPLIERS["set_status"]}))
    with pytest.raises(InputError, match="unknown edit kind 'set_points'"):
        only_status.append("set_points", take="T01")  # importing capture.edits registered nothing globally
    assert only_status.append("set_status", take="T01") == 1
    only_status.close()
