"""The study server against hostile requests: traversal, unknown clips, 10 MB bodies, missing rater codes, a
reused answer; each refused with its 4xx and the response files left byte for byte as they were. And a stop
with Ctrl+C keeps every acknowledged answer."""

from __future__ import annotations

import http.client
import json
import os
import signal
import subprocess
import sys
from pathlib import Path
from urllib.parse import urlparse

import pytest
from study_fixture import make_study

pytest.importorskip("aiohttp")

from app.jobs.study import load_manifest  # noqa: E402
from app.study.responses import rater_order  # noqa: E402
from app.study.server import Background, Study  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def study_folder(tmp_path_factory):
    return make_study(tmp_path_factory.mktemp("study") / "s", n_utts=2, seconds=0.4, size=(48, 56))


def _request(url: str, method: str, path: str, body=None, headers=None, chunked: bool = False):
    """(status, body bytes) of one raw request: the path goes out exactly as written (no normalisation)."""
    u = urlparse(url)
    c = http.client.HTTPConnection(u.hostname, u.port, timeout=20)
    try:
        c.putrequest(method, path, skip_accept_encoding=True)
        hdrs = {"Content-Type": "application/json", **(headers or {})}
        if body is not None and not chunked:
            hdrs["Content-Length"] = str(len(body))
        if chunked:
            hdrs["Transfer-Encoding"] = "chunked"
        for k, v in hdrs.items():
            c.putheader(k, v)
        c.endheaders()
        try:
            if chunked:
                for i in range(0, len(body), 1 << 16):
                    part = body[i:i + (1 << 16)]
                    c.send(f"{len(part):x}\r\n".encode() + part + b"\r\n")
                c.send(b"0\r\n\r\n")
            elif body is not None:
                c.send(body)
        except (BrokenPipeError, ConnectionResetError):
            pass                                         # the server answered before the body was sent
        r = c.getresponse()
        return r.status, r.read()
    finally:
        c.close()


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*"))}


def _post(url, path, obj):
    return _request(url, "POST", path, json.dumps(obj).encode())


def test_hostile_requests_get_4xx_and_write_nothing(study_folder, tmp_path):
    study = Study(study_folder, tmp_path / "responses")
    m = load_manifest(study_folder)
    order = rater_order(m, "eve")
    with Background(study) as url:
        st, body = _post(url, "/api/session", {"rater": "Eve"})
        assert st == 200 and json.loads(body)["order"] == order
        good = {"rater": "eve", "clip": order[0], "answer": "fake", "ms_after_end": 120, "replays": 0,
                "watched_ms": 450}
        assert _post(url, "/api/answer", good)[0] == 200
        before = _snapshot(tmp_path / "responses")
        assert list(before) == [".lock", "eve.jsonl"] and before["eve.jsonl"].count(b"\n") == 1
        # traversal and anything not in the clip / static tables: 404, and no manifest content leaks
        for path in ["/manifest.json", "/clips/../manifest.json", "/clips/..%2Fmanifest.json",
                     "/clips/%2e%2e%2fmanifest.json", "/clips/%2E%2E/manifest.json", "/static/..%2f..%2fserver.py",
                     "/static/%2e%2e/server.py", "/clips//etc/passwd", "/clips/%2Fetc%2Fpasswd",
                     f"/clips/{order[0]}.mp4/../../manifest.json", "/%2e%2e/%2e%2e/etc/passwd",
                     "/responses/eve.jsonl", f"/clips/{order[0]}", "/static/index.html"]:
            st, body = _request(url, "GET", path)
            assert st == 404, path
            assert b"condition" not in body and b"sha256" not in body
        assert _request(url, "GET", f"/clips/{order[0]}.mp4")[0] == 200
        page = _request(url, "GET", "/")[1] + _request(url, "GET", "/static/app.js")[1]
        assert all(c["condition"].encode() not in page for c in m["clips"] if c["condition"] != "real")
        big = b'{"rater": "eve", "clip": "' + b"a" * (10 << 20) + b'"}'
        refusals = [
            (_post(url, "/api/answer", {**good, "clip": "0123456789ab"}), 404),          # unknown clip
            (_request(url, "POST", "/api/answer", big), 413),                             # 10 MB, declared
            (_request(url, "POST", "/api/answer", big, chunked=True), 413),               # 10 MB, chunked
            (_request(url, "POST", "/api/session", big), 413),
            (_post(url, "/api/answer", {k: v for k, v in good.items() if k != "rater"}), 400),  # no rater code
            (_post(url, "/api/answer", {**good, "rater": "../../etc/x"}), 400),
            (_post(url, "/api/session", {}), 400),
            (_post(url, "/api/answer", good), 409),                                       # reused answer
            (_post(url, "/api/answer", {**good, "clip": order[2]}), 409),                 # not the current clip
            (_post(url, "/api/answer", {**good, "clip": order[1], "answer": "maybe"}), 400),
            (_post(url, "/api/answer", {**good, "clip": order[1], "replays": 99}), 400),
            (_post(url, "/api/answer", {**good, "clip": order[1], "ms_after_end": float("nan")}), 400),
            (_post(url, "/api/answer", {**good, "clip": order[1], "extra": 1}), 400),
            (_request(url, "POST", "/api/answer", b"{not json"), 400),
            (_request(url, "POST", "/api/answer", b"[1, 2]"), 400),
            (_request(url, "GET", "/admin"), 403),
            (_request(url, "GET", "/api/admin?token=wrong"), 403),
        ]
        for (st, body), want in refusals:
            assert st == want, (st, want, body[:120])
        assert _snapshot(tmp_path / "responses") == before
        st, body = _request(url, "GET", f"/api/admin?token={study.token}")
        assert st == 200 and json.loads(body)["progress"] == [{"rater": "eve", "done": 1, "total": 4}]


def test_ctrl_c_keeps_every_acknowledged_answer(study_folder, tmp_path):
    resp = tmp_path / "r"
    proc = subprocess.Popen([sys.executable, "-m", "app.cli", "study", "serve", str(study_folder), "--port", "0",
                             "--responses", str(resp)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        line = proc.stdout.readline()
        assert line.startswith("rater page: http://127.0.0.1:"), line + proc.stderr.read()
        url = line.split(": ", 1)[1].strip()
        admin = proc.stdout.readline()
        assert "/admin?token=" in admin
        order = rater_order(load_manifest(study_folder), "p1")
        for i, clip in enumerate(order):
            st, _ = _post(url, "/api/answer", {"rater": "p1", "clip": clip, "answer": "real" if i % 2 else "fake",
                                               "ms_after_end": 10, "replays": 0, "watched_ms": 400})
            assert st == 200
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "stopped" in out and "Traceback" not in err
    lines = [json.loads(x) for x in (resp / "p1.jsonl").read_text().splitlines()]
    assert [x["clip"] for x in lines] == order


def test_concurrent_raters_lose_nothing(study_folder, tmp_path):
    import threading

    study = Study(study_folder, tmp_path / "responses")
    m = load_manifest(study_folder)
    raters = [f"c{i}" for i in range(6)]
    results: dict[str, list[int]] = {r: [] for r in raters}
    with Background(study) as url:
        def rate(r: str) -> None:
            for clip in rater_order(m, r):
                body = {"rater": r, "clip": clip, "answer": "real", "ms_after_end": 5, "replays": 0,
                        "watched_ms": 400}
                results[r].append(_post(url, "/api/answer", body)[0])

        twice = {"rater": "dup", "clip": rater_order(m, "dup")[0], "answer": "fake", "ms_after_end": 5,
                 "replays": 0, "watched_ms": 400}
        dup: list[int] = []
        threads = [threading.Thread(target=rate, args=(r,)) for r in raters]
        threads += [threading.Thread(target=lambda: dup.append(_post(url, "/api/answer", twice)[0])) for _ in range(2)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
    assert all(codes == [200] * len(m["clips"]) for codes in results.values())
    assert sorted(dup) == [200, 409]                      # the same answer sent twice at once is stored once
    for r in raters:
        lines = [json.loads(x) for x in (tmp_path / "responses" / f"{r}.jsonl").read_text().splitlines()]
        assert [x["clip"] for x in lines] == rater_order(m, r) and [x["index"] for x in lines] == [0, 1, 2, 3]
    assert len((tmp_path / "responses" / "dup.jsonl").read_text().splitlines()) == 1


def test_two_servers_never_share_a_responses_folder(study_folder, tmp_path):
    from geometry.errors import InputError

    with Background(Study(study_folder, tmp_path / "r")):
        with pytest.raises(InputError, match="another study server"):
            Study(study_folder, tmp_path / "r").store.hold()
    with Background(Study(study_folder, tmp_path / "r")):     # released on stop
        pass


def test_score_prints_the_table_layout_and_writes_the_report(study_folder, tmp_path, capsys):
    from app.cli import main
    from app.study.responses import ResponseStore

    m = load_manifest(study_folder)
    cond = {c["id"]: c["condition"] for c in m["clips"]}
    store = ResponseStore(tmp_path / "r")
    for r in ("a1", "a2", "a3"):
        order = rater_order(m, r)
        for i, clip in enumerate(order):
            ans = "fake" if cond[clip] != "real" or (r == "a1" and i == 0) else "real"
            store.append(r, {"rater": r, "clip": clip, "answer": ans, "ms_after_end": 9.0, "replays": 0,
                             "watched_ms": 300.0 if r == "a3" else 900.0}, order)
    report = tmp_path / "rep" / "report.html"
    report.parent.mkdir()
    assert main(["study", "score", str(study_folder), "--responses", str(tmp_path / "r"), "--out", str(report),
                 "--bootstrap", "100"]) == 0
    text = capsys.readouterr().out
    rows = [line.split()[0:2] for line in text.splitlines() if line.startswith(("Correct", "False", "Hit", "Miss"))]
    assert [r[0] for r in rows] == ["Correct", "False", "Hit", "Miss"]
    assert "hits 6  misses 0  false alarms 1  correct rejects 5" in text
    assert "a3: 4 answers" in text and "faster than the clip" in text
    html = report.read_text()
    assert "data:image/png;base64," in html and "Tables 6.11 and 6.12" in html
    assert main(["study", "score", str(study_folder), "--responses", str(tmp_path / "r"), "--out", str(report)]) == 1
    assert "already exists" in capsys.readouterr().err
