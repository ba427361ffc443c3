"""The scripted session on the Capture page, driven offscreen with lavfi devices: lines become utterances."""

from __future__ import annotations

import csv
import json
import os
from pathlib import Path

import pytest

pytest.importorskip("PySide6")
from conftest import activate  # noqa: E402
from PySide6.QtCore import Qt  # noqa: E402
from test_capture import rig_project  # noqa: E402

from capture.record.script import read_log  # noqa: E402
from capture.utterances import read_table  # noqa: E402

LINES = [("V1", "S1", "Did you lock the door?", "neutral"), ("V1", "S2", "I thought you did.", "neutral"),
         ("V2", "S1", "Then who has the key?", "angry"), ("V2", "S2", "Nobody, it seems.", "angry"),
         ("V3", "S1", "We wait here, then.", "calm"), ("V3", "S2", "Until morning.", "calm")]


def _screenshots(window, page, qtbot, tmp_path) -> None:
    """The Capture page mid-session (live preview, meters) and the prompter: into HEADPOSE_SCREENSHOTS
    (scripts/screenshots.sh sets it to docs/screenshots), else a temporary folder."""
    OUT = Path(os.environ.get("HEADPOSE_SCREENSHOTS") or tmp_path)
    OUT.mkdir(parents=True, exist_ok=True)
    window.resize(1400, 900)
    qtbot.waitUntil(lambda: page.previews["cam1"].pixmap() is not None and not page.previews["cam1"].pixmap().isNull(),
                    timeout=10000)
    assert window.grab().save(str(OUT / "capture-session-1400x900.png"))
    page.prompter.resize(960, 540)
    page.prompter.show()
    qtbot.wait(50)
    assert page.prompter.grab().save(str(OUT / "prompter-960x540.png"))
    page.prompter.set_mirrored(True)
    assert page.prompter.grab().save(str(OUT / "prompter-mirrored-960x540.png"))
    page.prompter.set_mirrored(False)
    activate(qtbot, window)
    page.setFocus()


def test_session_lines_become_utterances_and_retake_replaces_one(window, qtbot, tmp_path):
    from capture.project import Project

    root = tmp_path / "P"
    rig_project(root)
    script = tmp_path / "script.csv"
    with open(script, "w", newline="") as fh:
        csv.writer(fh).writerows([("vignette", "speaker", "text", "style"), *LINES])
    assert window.open_project(root)
    page = window.panels["Capture"]
    window.tabs.setCurrentWidget(page)
    page.script_edit.setText(str(script))
    page.take_edit.setText("T01")
    for cam, src in (("cam1", "testsrc2"), ("cam2", "smptebars"), ("cam3", "testsrc")):
        page.set_device(cam, f"lavfi:{src}=size=160x120:rate=30")
    page.start_session()
    qtbot.waitUntil(lambda: page.session is not None, timeout=60000)
    activate(qtbot, window)
    page.setFocus()
    presses = ["next", "next", "retake", "next", "next", "next", "next"]   # line 3 read twice
    for i, what in enumerate(presses):
        qtbot.wait(250)
        if i == 2:
            _screenshots(window, page, qtbot, tmp_path)
        if what == "retake":
            qtbot.keyClick(page.prompter, Qt.Key.Key_R)        # from the speaker's window (a remote)
        elif i % 2:
            qtbot.keyClick(page, Qt.Key.Key_Space)             # the operator's key
        else:
            page.next_button.click()
    qtbot.waitUntil(lambda: page.result is not None, timeout=60000)
    assert page.result.utterances == 6 and page.result.lines_read == 6
    rows = sorted(read_table(Project.open(root, replay=False).store), key=lambda r: r["start_s"])
    assert [(r["subject"], r["transcript"], r["style"], r["scene"]) for r in rows] == \
           [(s, t, y, v) for v, s, t, y in LINES]
    events = read_log(root / "media" / "T01" / "prompts.jsonl")
    starts = {}
    for e in events:                         # each line's last start and its end, straight from the log
        if e["event"] == "start":
            starts[e["line"]] = e["t_s"]
    ends = {e["line"]: e["t_s"] for e in events if e["event"] == "end"}
    for i, r in enumerate(rows):
        assert abs(r["start_frame"] / 30 - starts[i]) <= 1 / 30 and abs(r["end_frame"] / 30 - ends[i]) <= 1 / 30
    first_try = [e["t_s"] for e in events if e["line"] == 2 and e["event"] == "start"]
    assert len(first_try) == 2 and rows[2]["start_s"] == first_try[1] > first_try[0]   # the retake replaced it
    assert [e["event"] for e in events if e["line"] != 2] == ["start", "end"] * 5      # the others untouched
    clips = sorted((root / "media" / "T01" / "lines").glob("*.wav"))
    assert [c.with_suffix(".lab").read_text().strip() for c in clips] == [t for _, _, t, _ in LINES]
    info = json.loads((root / "stages" / "record.json").read_text())
    assert all(info["cameras"][c]["dropped"] == 0 for c in ("cam1", "cam2", "cam3"))
    assert set(info["audio"]) == {"S1", "S2"}


def test_recording_without_a_script_until_stop(window, qtbot, tmp_path):
    from capture.project import Project

    root = tmp_path / "P"
    rig_project(root)
    assert window.open_project(root)
    page = window.panels["Capture"]
    for name in ("cam1", "cam2", "cam3", "S2"):
        page.set_device(name, "")
    page.start_session()
    qtbot.waitUntil(lambda: page.session is not None, timeout=60000)
    assert "without a script" in page.line_label.text()
    page.action("next")                      # no lines: keys do nothing, the take goes on
    qtbot.wait(600)
    assert page.session is not None
    page.stop_button.click()
    qtbot.waitUntil(lambda: page.result is not None, timeout=60000)
    take = Project.open(root, replay=False).take("T01")
    assert sorted(take.audio) == ["S1"] and not take.cameras and page.result.utterances == 0
    assert take.audio["S1"].info["duration_s"] >= 0.5
