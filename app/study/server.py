"""The study web server (aiohttp): the rater page, clips by opaque id, answers stored before they are acknowledged.

Routes (every URL the page uses is relative, so the study also works under a reverse proxy's sub-path):

    GET  /                      the rater page (static/index.html)
    GET  /static/{name}         the page's script and style sheet (a fixed list of names)
    GET  /clips/{id}.mp4        a clip, looked up by id in the manifest (nothing else on disk is reachable)
    POST /api/session           {"rater": code} -> the rater's clip order, how many are done, replays allowed
    POST /api/answer            {"rater", "clip", "answer", "ms_after_end", "replays", "watched_ms"}
    GET  /admin?token=T         raters, progress and live scores (403 without the token)
    GET  /api/admin?token=T     the same as JSON

No path from a request ever reaches the file system: clips and static files are looked up in tables, so
`/../`, encoded dots and absolute paths all end in 404. Bodies over MAX_BODY bytes get 413, malformed ones
400, a clip that is not the rater's current one 409; nothing is written for any of them. An answer is
appended to the rater's file and fsynced before the 200 goes out, so a stop (Ctrl+C) never loses an
acknowledged answer.
"""

from __future__ import annotations

import asyncio
import hmac
import html
import json
import math
import secrets
from collections.abc import Callable
from pathlib import Path

from aiohttp import web

from app.jobs.study import load_manifest, sha256
from app.study.responses import ResponseStore, normalise_rater, rater_order, read_all, trials
from geometry.errors import InputError
from learning.study_score import score_study

STUDY = web.AppKey("study", object)
STATIC = Path(__file__).with_name("static")
STATIC_FILES = {"app.js": "application/javascript", "style.css": "text/css"}
MAX_BODY = 4096
MAX_MS = 24 * 3600 * 1000.0
MAX_STARTED = 10_000           # rater codes remembered for the admin page before their first answer
HEADERS = {"X-Content-Type-Options": "nosniff", "Referrer-Policy": "no-referrer", "Cache-Control": "no-store",
           "Content-Security-Policy": "default-src 'self'; media-src 'self'; style-src 'self'; script-src 'self'"}


class Study:
    """A study folder opened for serving: manifest (checked against the clips' sha256), responses, token."""

    def __init__(self, folder: str | Path, responses: str | Path | None = None, token: str | None = None) -> None:
        self.folder = Path(folder)
        self.manifest = load_manifest(self.folder)
        self.clips: dict[str, Path] = {}
        for c in [*self.manifest["clips"], *([self.manifest["practice"]] if self.manifest.get("practice") else [])]:
            path = self.folder / "clips" / f"{c['id']}.mp4"
            if not path.is_file() or sha256(path) != c["sha256"]:
                raise InputError(f"clip {c['id']} is missing or changed since the study was built", path=str(path),
                                 hint="rebuild the study (`headpose study build`)")
            self.clips[f"{c['id']}.mp4"] = path
        self.ids = {c["id"] for c in self.manifest["clips"]}
        self.replays = int(self.manifest.get("settings", {}).get("replays", 1))
        self.store = ResponseStore(responses or self.folder / "responses")
        self.token = token or secrets.token_urlsafe(18)
        self.started: set[str] = set()           # raters seen this run (shown by the admin page before a first answer)

    def session(self, rater: str) -> dict:
        """What the page needs for this rater: order, answered count, replays, the practice clip."""
        order = rater_order(self.manifest, rater)
        done = len(self.store.answers(rater))
        if len(self.started) < MAX_STARTED:
            self.started.add(rater)
        prac = self.manifest.get("practice")
        return {"rater": rater, "order": order, "done": done, "total": len(order), "replays": self.replays,
                "practice": prac["id"] if prac else None}

    def scores(self) -> dict:
        """Live scores of every stored answer (a short bootstrap)."""
        answers = read_all(self.store.folder)
        n = len(self.manifest["clips"])
        out = score_study(trials(self.manifest, answers), self.manifest["conditions"], n, n_boot=200)
        names = sorted(set(answers) | self.started)
        out["progress"] = [{"rater": r, "done": len(answers.get(r, [])), "total": n} for r in names]
        return out


def _json(obj: dict, status: int = 200) -> web.Response:
    """A JSON response (NaN as null)."""
    from learning.evaluate import json_safe

    return web.json_response(json_safe(obj), status=status)


def _refuse(status: int, message: str) -> web.Response:
    """A 4xx with a one-line reason."""
    return _json({"error": message}, status)


async def _body(request: web.Request) -> dict | web.Response:
    """The POST body as a JSON object, or the 4xx refusing it (size checked before anything is read)."""
    if request.content_length is not None and request.content_length > MAX_BODY:
        return _refuse(413, f"body over {MAX_BODY} bytes")
    try:
        raw = await request.read()
    except web.HTTPRequestEntityTooLarge:
        return _refuse(413, f"body over {MAX_BODY} bytes")
    try:
        obj = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        return _refuse(400, "the body is not JSON")
    return obj if isinstance(obj, dict) else _refuse(400, "the body is not a JSON object")


def _ms(v: object) -> float | None:
    """A duration in ms from the page: a finite number in [0, MAX_MS], else None."""
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or not 0 <= v <= MAX_MS:
        return None
    return float(v)


def make_app(study: Study) -> web.Application:
    """The aiohttp application serving one study."""
    app = web.Application(client_max_size=MAX_BODY, middlewares=[_headers])
    app[STUDY] = study
    app.router.add_get("/", index)
    app.router.add_get("/static/{name}", static)
    app.router.add_get("/clips/{name}", clip)
    app.router.add_post("/api/session", session)
    app.router.add_post("/api/answer", answer)
    app.router.add_get("/admin", admin)
    app.router.add_get("/api/admin", admin_json)
    return app


@web.middleware
async def _headers(request: web.Request, handler: Callable) -> web.StreamResponse:
    """Security headers on every response (errors included)."""
    try:
        resp = await handler(request)
    except web.HTTPException as e:
        resp = e
    for k, v in HEADERS.items():
        resp.headers.setdefault(k, v)
    if isinstance(resp, web.HTTPException):
        raise resp
    return resp


async def index(request: web.Request) -> web.StreamResponse:
    """The rater page."""
    return web.FileResponse(STATIC / "index.html", headers={"Content-Type": "text/html; charset=utf-8"})


async def static(request: web.Request) -> web.StreamResponse:
    """One of the page's own files, by name from a fixed table."""
    name = request.match_info["name"]
    if name not in STATIC_FILES:
        raise web.HTTPNotFound()
    return web.FileResponse(STATIC / name, headers={"Content-Type": STATIC_FILES[name]})


async def clip(request: web.Request) -> web.StreamResponse:
    """A clip by its id (Range requests supported, so the video element can seek)."""
    path = request.app[STUDY].clips.get(request.match_info["name"])
    if path is None:
        raise web.HTTPNotFound()
    return web.FileResponse(path, headers={"Content-Type": "video/mp4"})


async def session(request: web.Request) -> web.Response:
    """Start or resume a rater: their order and progress."""
    body = await _body(request)
    if isinstance(body, web.Response):
        return body
    rater = normalise_rater(body.get("rater"))
    if rater is None:
        return _refuse(400, "a rater code is 1-40 letters, digits, '-' or '_'")
    return _json(request.app[STUDY].session(rater))


async def answer(request: web.Request) -> web.Response:
    """Validate one answer, store it (fsynced), then acknowledge it."""
    study: Study = request.app[STUDY]
    body = await _body(request)
    if isinstance(body, web.Response):
        return body
    extra = set(body) - {"rater", "clip", "answer", "ms_after_end", "replays", "watched_ms"}
    if extra:
        return _refuse(400, f"unknown fields {sorted(extra)}")
    rater = normalise_rater(body.get("rater"))
    if rater is None:
        return _refuse(400, "a rater code is 1-40 letters, digits, '-' or '_'")
    cid = body.get("clip")
    if not isinstance(cid, str) or cid not in study.ids:
        return _refuse(404, "no such clip in this study")
    if body.get("answer") not in ("real", "fake"):
        return _refuse(400, "answer is 'real' or 'fake'")
    ms_after, watched = _ms(body.get("ms_after_end")), _ms(body.get("watched_ms"))
    replays = body.get("replays")
    if ms_after is None or watched is None:
        return _refuse(400, "ms_after_end and watched_ms are milliseconds (0 to 24 h)")
    if isinstance(replays, bool) or not isinstance(replays, int) or not 0 <= replays <= study.replays:
        return _refuse(400, f"replays is a whole number from 0 to {study.replays}")
    record = {"rater": rater, "clip": cid, "answer": body["answer"], "ms_after_end": ms_after, "replays": replays,
              "watched_ms": watched}
    done, refusal = study.store.append(rater, record, rater_order(study.manifest, rater))
    if refusal:
        return _refuse(409, refusal)
    return _json({"ok": True, "done": done, "total": len(study.ids)})


def _authorised(request: web.Request) -> bool:
    """Whether the request carries the admin token (compared in constant time)."""
    given = request.query.get("token", "")
    return hmac.compare_digest(given.encode(), request.app[STUDY].token.encode())


async def admin_json(request: web.Request) -> web.Response:
    """Live scores as JSON (token required)."""
    if not _authorised(request):
        return _refuse(403, "admin token required")
    return _json(request.app[STUDY].scores())


async def admin(request: web.Request) -> web.Response:
    """The admin page: raters, progress, live scores (token required; refreshes itself every 5 s)."""
    if not _authorised(request):
        return web.Response(status=403, text="403: admin token required\n")
    s = request.app[STUDY].scores()
    per = {r["rater"]: r for r in s["raters"]}
    rows = "".join(
        f"<tr><td>{html.escape(p['rater'])}</td><td><progress max='{p['total']}' value='{p['done']}'></progress>"
        f" {p['done']}/{p['total']}</td><td>{_rater_d(per.get(p['rater']))}</td>"
        f"<td>{html.escape(', '.join(per.get(p['rater'], {}).get('flags', [])))}</td></tr>"
        for p in s["progress"])
    cond = "".join(
        f"<tr><td>{html.escape(c)}</td>{_cells(v)}</tr>" for c, v in s["conditions"].items())
    page = (ADMIN_PAGE.replace("{raters}", rows or "<tr><td colspan=4>no raters yet</td></tr>")
            .replace("{conditions}", cond).replace("{n}", str(s["n_answers"])))
    return web.Response(text=page, content_type="text/html")


def _rater_d(r: dict | None) -> str:
    """A rater's d′ per condition, as text for a cell."""
    if not r:
        return "–"
    return html.escape(", ".join(f"{c} {d:.2f}" if d is not None else f"{c} –" for c, d in r["d_prime"].items()))


def _cells(v: dict) -> str:
    """Table cells of one condition's live score."""
    c = v["counts"]
    d = v.get("d_prime")
    ci = (v.get("ci95") or {}).get("raters")
    fmt = f"{d:.2f}" if d is not None else "–"
    cis = f"[{ci[0]:.2f}, {ci[1]:.2f}]" if ci else "–"
    return (f"<td>{c['hits']}</td><td>{c['misses']}</td><td>{c['false_alarms']}</td><td>{c['correct_rejects']}</td>"
            f"<td>{fmt}</td><td>{cis}</td>")


ADMIN_PAGE = """<!doctype html><html lang="en"><head><meta charset="utf-8"><title>Study admin</title>
<meta http-equiv="refresh" content="5"><link rel="stylesheet" href="static/style.css"></head>
<body class="admin"><h1>Study admin</h1><p>{n} answers stored. This page refreshes every 5 s.</p>
<h2>Raters</h2><table><tr><th>rater</th><th>progress</th><th>d′</th><th>flags</th></tr>{raters}</table>
<h2>Live scores (fake condition against real)</h2>
<table><tr><th>condition</th><th>hits</th><th>misses</th><th>false alarms</th><th>correct rejects</th><th>d′</th>
<th>95 % CI (raters)</th></tr>{conditions}</table></body></html>"""


async def _serve(app: web.Application, host: str, port: int, ready: Callable[[list], None],
                 stop: asyncio.Event | None = None) -> None:
    """Run the app until cancelled (Ctrl+C) or `stop` is set, then shut down gracefully."""
    runner = web.AppRunner(app, handle_signals=False, access_log=None, shutdown_timeout=5.0)
    store = app[STUDY].store
    store.hold()
    await runner.setup()
    try:
        site = web.TCPSite(runner, host, port)
        await site.start()
        ready(runner.addresses)
        await (stop or asyncio.Event()).wait()
    finally:
        await runner.cleanup()
        store.release()


def serve(study: Study, host: str, port: int, ready: Callable[[list], None]) -> None:
    """Serve in this thread until Ctrl+C; every acknowledged answer is already on disk when it returns."""
    try:
        asyncio.run(_serve(make_app(study), host, port, ready))
    except KeyboardInterrupt:
        pass


class Background:
    """The server on a thread (tests, screenshots): `with Background(study) as url: ...`."""

    def __init__(self, study: Study, host: str = "127.0.0.1", port: int = 0) -> None:
        import threading

        self.study, self.host, self.port = study, host, port
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self.url = ""

    def _run(self) -> None:
        """The thread: its own event loop."""
        loop = asyncio.new_event_loop()
        self._loop = loop
        self._stop = asyncio.Event()

        def ready(addrs: list) -> None:
            self.url = f"http://{self.host}:{addrs[0][1]}/"
            self._ready.set()

        loop.run_until_complete(_serve(make_app(self.study), self.host, self.port, ready, self._stop))
        loop.close()

    def __enter__(self) -> str:
        self._thread.start()
        if not self._ready.wait(30):
            raise RuntimeError("the study server did not start")
        return self.url

    def __exit__(self, *exc: object) -> None:
        self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(30)
