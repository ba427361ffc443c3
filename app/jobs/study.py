"""Build a served real-vs-fake study folder: the clips of N held-out utterances, truth and each run's prediction.

For every chosen utterance, one clip of its ground-truth motion (condition "real") and one per run (condition =
the run's name) are rendered with the point-model animation (capture/animation.py). All clips of one utterance
share the camera (framed on every condition's motion together), the size, the length, the shape, the colour
and the very same audio samples, so only the motion differs; panels carry no title that could give the answer.
Each clip is stored as clips/<opaque id>.mp4; manifest.json (condition, utterance, speaker, duration, sha256)
stays on the server side and is never served (app/study/server.py serves clips by id only).

    STUDY/manifest.json        what each clip is (private to the experimenter)
    STUDY/clips/<id>.mp4       H.264 + AAC clips, named by random ids
    STUDY/responses/<rater>.jsonl   written by `headpose study serve`
"""

from __future__ import annotations

import hashlib
import json
import re
import secrets
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import UTC, datetime
from fractions import Fraction
from pathlib import Path

import numpy as np

from app.jobs.base import JobContext
from geometry.errors import InputError

SCHEMA = "headpose-study-folder/1"
MANIFEST = "manifest.json"
MAX_CLIPS = 200            # utterances per study (each gives 1 + runs clips)
MAX_RUNS = 8
MAX_SECONDS = 60.0
MAX_REPLAYS = 10
CLIP_COLOUR = (40, 90, 200)


@dataclass
class Settings:
    """What `headpose study build` renders."""

    corpus: str
    runs: list[str]
    out: str
    split: str = "test"
    clips: int = 6
    seconds: float = 4.0
    seed: int = 0
    replays: int = 1                     # replays a rater may ask for after the first playing
    size: tuple[int, int] = (360, 400)   # width, height in pixels
    mesh: str | None = None


@dataclass
class Result:
    """The written study: folder, clip count per condition, and the manifest path."""

    folder: str
    manifest: str
    conditions: dict[str, int] = field(default_factory=dict)
    utterances: list[str] = field(default_factory=list)
    seconds: float = 0.0
    windows: list[tuple[str, float]] = field(default_factory=list)   # (utterance, start_s) of every clip set

    def to_json(self) -> dict:
        """Plain JSON."""
        return {"folder": self.folder, "manifest": self.manifest, "conditions": self.conditions,
                "utterances": self.utterances, "seconds": self.seconds,
                "windows": [[u, s] for u, s in self.windows]}


@dataclass
class Utterance:
    """One utterance's motions to render: truth and predictions (T x 6 deg/mm), its audio and who spoke."""

    uid: str
    speaker: str
    motions: dict[str, np.ndarray]
    audio: np.ndarray | None
    audio_rate_hz: int
    start_frame: int = 0                 # where this window starts in the utterance (frames, seconds)
    start_s: float = 0.0


def _check(settings: Settings) -> None:
    """Refuse counts outside their bounds before any work (bounded work, docs/safety.md)."""
    if not 1 <= settings.clips <= MAX_CLIPS:
        raise InputError(f"--clips {settings.clips} is outside 1..{MAX_CLIPS}", hint="ask for fewer clips")
    if not 0 < settings.seconds <= MAX_SECONDS:
        raise InputError(f"--seconds {settings.seconds:g} is outside (0, {MAX_SECONDS:g}]",
                         hint="study clips are a few seconds long")
    if not 1 <= len(settings.runs) <= MAX_RUNS:
        raise InputError(f"give 1 to {MAX_RUNS} runs (--run RUN_DIR)", hint="each run is one fake condition")
    if not 0 <= settings.replays <= MAX_REPLAYS:
        raise InputError(f"--replays {settings.replays} is outside 0..{MAX_REPLAYS}", hint="0 means play once")


def condition_names(runs: list[str]) -> list[str]:
    """A distinct condition name per run folder (its folder name; a repeat gets -2, -3, ...); never 'real'."""
    names: list[str] = []
    for r in runs:
        base = Path(r).resolve().name or "run"
        base = "run-real" if base == "real" else base
        name, k = base, 2
        while name in names:
            name, k = f"{base}-{k}", k + 1
        names.append(name)
    return names


def collect(settings: Settings, ctx: JobContext | None = None) -> tuple[list[Utterance], Utterance | None, str]:
    """The chosen utterances with truth and every run's prediction (cut to the clip length), a practice
    utterance (truth only, from outside the chosen ones) and the corpus frame rate."""
    from capture.rates import parse_rate
    from learning.corpus_reader import Corpus
    from learning.evaluate import _pose_columns
    from learning.predict import load_run, predict_corpus
    from learning.train import data_filter, selections
    from learning.windows import read_streams

    ctx = ctx or JobContext()
    runs = [load_run(r) for r in settings.runs]
    names = condition_names(settings.runs)
    with Corpus(settings.corpus) as c:
        fps_text = c.fps
        fps = float(parse_rate(c.fps))
        n_frames = int(round(settings.seconds * fps))
        role, subject = data_filter(dict(runs[0].config), c)
        long_enough = {s: [u for u in _select(c, s, role, subject) if c.utterances[u].frames >= n_frames]
                       for s in ("train", "val", "test")}
        pool = long_enough[settings.split]
        rng = np.random.default_rng(settings.seed)
        frames = {u: c.utterances[u].frames for u in pool}
        windows = choose_windows(frames, settings.clips, n_frames, rng)
        if windows is None:
            other = ", ".join(f"{s} {len(v)}" for s, v in long_enough.items() if s != settings.split)
            fit = sum(f // n_frames for f in frames.values())
            raise InputError(f"split '{settings.split}' has {len(pool)} utterances of at least "
                             f"{settings.seconds:g} s for this run ({other}), room for {fit} non-overlapping "
                             f"{settings.seconds:g} s windows, {settings.clips} asked", path=settings.corpus,
                             hint="ask for fewer --clips, shorter --seconds or another --split")
        chosen = sorted({u for u, _ in windows})
        others = [u for s in ("train", "val", settings.split) for u in long_enough[s]
                  if u not in chosen and c.has(u, "audio")]
        practice_uid = others[0] if others else None
        _, targets = selections(runs[0].config)
        cols = _pose_columns(runs[0])
        audio_ok = all(c.has(u, "audio") for u in chosen)
        if not audio_ok:
            raise InputError("the corpus holds no audio for these utterances", path=settings.corpus,
                             hint="rebuild the corpus with its audio (study clips play the speech)")
        rate = c.audio_rate_hz
        speakers = {u: c.utterances[u].subject for u in chosen}
        truths = {u: _pose6(read_streams(c, u, targets)[:, cols]) for u in chosen}
        audio = {u: c.array(u, "audio").reshape(-1) for u in [*chosen, *([practice_uid] if practice_uid else [])]}
        practice = None
        if practice_uid is not None:
            practice = Utterance(practice_uid, c.utterances[practice_uid].subject,
                                 {"real": _pose6(read_streams(c, practice_uid, targets)[:, cols][:n_frames])},
                                 audio[practice_uid], rate)
    preds: dict[str, dict[str, np.ndarray]] = {u: {} for u in chosen}
    for k, (run, name) in enumerate(zip(runs, names, strict=True)):
        ctx.report(0.3 * k / len(runs), f"predicting with {name}")
        out = predict_corpus(run, settings.corpus, settings.split, seed=settings.seed, uids=chosen)
        rc = _pose_columns(run)
        for u in chosen:
            p = np.asarray(out[u]["pred"], float)
            p = p[0] if p.ndim == 3 else p                       # a CVAE: its first sample
            preds[u][name] = _pose6(p[:, rc])
    utts = []
    for u, start in windows:
        a0 = int(round(start / fps * rate))
        n_audio = int(round(n_frames / fps * rate))
        motions = {"real": truths[u][start:start + n_frames],
                   **{k: m[start:start + n_frames] for k, m in preds[u].items()}}
        utts.append(Utterance(u, speakers[u], motions, audio[u][a0:a0 + n_audio], rate, start, start / fps))
    return utts, practice, fps_text


def choose_windows(frames: dict[str, int], clips: int, n_frames: int, rng: np.random.Generator
                   ) -> list[tuple[str, int]] | None:
    """`clips` (utterance, start frame) windows of `n_frames`: one per utterance (its start) when there are
    enough utterances, else several non-overlapping ones per utterance, spread evenly across them; None when
    even that cannot give `clips`."""
    pool = sorted(u for u, f in frames.items() if f >= n_frames)
    if len(pool) >= clips:
        return [(u, 0) for u in sorted(rng.choice(pool, size=clips, replace=False).tolist())]
    room = {u: frames[u] // n_frames for u in pool}
    if sum(room.values()) < clips:
        return None
    count = dict.fromkeys(pool, 0)
    order = [pool[i] for i in rng.permutation(len(pool))]
    while sum(count.values()) < clips:                   # round robin: counts differ by at most one where room allows
        for u in order:
            if count[u] < room[u] and sum(count.values()) < clips:
                count[u] += 1
    out = []
    for u in pool:
        slack = frames[u] - count[u] * n_frames          # frames left over, spread at random between the windows
        picks = np.sort(rng.choice(slack + count[u], size=count[u], replace=False))
        out += [(u, int(v - i + i * n_frames)) for i, v in enumerate(picks)]
    return out


def _select(corpus, split: str, role: str | None, subject: str | None) -> list[str]:
    """The split's utterances for this role and subject; none when the split is missing or has none."""
    try:
        return corpus.select(split, role=role, subject=subject)
    except InputError:
        return []


def _pose6(a: np.ndarray) -> np.ndarray:
    """A frames x 6 pose (rotation deg, translation mm; zero translation when only rotation is given)."""
    a = np.asarray(a, float)
    out = np.zeros((len(a), 6))
    out[:, : min(a.shape[1], 6)] = a[:, :6]
    return out


def _frames(motion: np.ndarray, verts: np.ndarray, cam, edges: np.ndarray, size: tuple[int, int]
            ) -> Iterator[np.ndarray]:
    """The clip's frames: one untitled panel, every condition drawn the same way."""
    from capture.animation import draw_frame, posed_points

    uv = cam.project(posed_points(verts, motion))
    for i in range(len(motion)):
        yield draw_frame([uv[i]], [""], [CLIP_COLOUR], edges, size)


def render_utterance(u: Utterance, folder: Path, rate: Fraction, size: tuple[int, int],
                     mesh: tuple[np.ndarray, np.ndarray | None]) -> list[dict]:
    """Render every condition of one utterance with one camera and the same audio; manifest rows."""
    from capture.animation import front_camera, mesh_edges, posed_points, triangulation
    from capture.media import write_video

    verts, tris = mesh
    ref = verts if verts.ndim == 2 else verts.mean(axis=0)
    w, h = size[0] + size[0] % 2, size[1] + size[1] % 2
    n = min(len(m) for m in u.motions.values())
    truth = u.motions["real"][:n]
    cam_ref = posed_points(ref, truth.mean(axis=0, keepdims=True))[0]
    extent = np.concatenate([posed_points(verts, m[:n]).reshape(-1, 3) for m in u.motions.values()])
    cam = front_camera(cam_ref, w, h, extent_points=extent)
    edges = mesh_edges(np.asarray(tris if tris is not None else triangulation(cam.project(cam_ref)), int))
    audio = None
    if u.audio is not None:
        audio = (np.asarray(u.audio, float)[: int(round(n / float(rate) * u.audio_rate_hz))], int(u.audio_rate_hz))
    rows = []
    for cond, motion in u.motions.items():
        cid = secrets.token_hex(6)
        path = folder / "clips" / f"{cid}.mp4"
        frames = write_video(path, _frames(motion[:n], verts, cam, edges, (w, h)), rate, codec="h264", audio=audio)
        rows.append({"id": cid, "file": f"clips/{cid}.mp4", "condition": cond, "utterance": u.uid,
                     "speaker": u.speaker, "start_frame": int(u.start_frame),
                     "start_s": round(float(u.start_s), 6), "frames": frames, "duration_s": frames / float(rate),
                     "width": w, "height": h, "sha256": sha256(path)})
    return rows


def probe_clip(path: str | Path) -> dict:
    """What a rendered clip holds: video frames, size and codec, and the audio codec, rate and the sha256 of its
    packets (identical audio streams have identical packet hashes)."""
    import av

    with av.open(str(path)) as f:
        v = f.streams.video[0]
        a = f.streams.audio[0] if f.streams.audio else None
        info = {"video_codec": v.codec_context.name, "width": v.codec_context.width, "height": v.codec_context.height,
                "frames": 0, "audio_codec": a.codec_context.name if a else None,
                "audio_rate_hz": a.codec_context.sample_rate if a else None}
        h = hashlib.sha256()
        for pkt in f.demux():
            if pkt.size == 0:
                continue
            if pkt.stream.type == "video":
                info["frames"] += 1
            elif pkt.stream.type == "audio":
                h.update(bytes(pkt))
        info["audio_sha256"] = h.hexdigest() if a else None
    return info


def check_pairs(folder: Path, clips: list[dict]) -> None:
    """Refuse a study whose clips of one window (utterance, start) differ in anything but motion (frames, size,
    audio)."""
    seen: dict[str, tuple] = {}
    for c in clips:
        p = probe_clip(folder / c["file"])
        key = (p["frames"], p["width"], p["height"], p["audio_codec"], p["audio_sha256"])
        if seen.setdefault(f"{c['utterance']}@{c.get('start_s', 0)}", key) != key:
            raise InputError(f"clips of {c['utterance']} at {c.get('start_s', 0)} s differ in length, size or audio",
                             path=str(folder),
                             hint="rebuild the study; this is a bug if it happens again")


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def write_study(folder: str | Path, utterances: list[Utterance], practice: Utterance | None, fps: str, *,
                seed: int = 0, replays: int = 1, size: tuple[int, int] = (360, 400), mesh: str | None = None,
                provenance: dict | None = None, ctx: JobContext | None = None) -> Path:
    """Render the clips of these utterances (and the practice one) into `folder` and write its manifest."""
    from app.jobs.animate import read_mesh
    from capture.rates import as_fraction, parse_rate

    ctx = ctx or JobContext()
    folder = Path(folder)
    try:
        rate = parse_rate(fps)
    except InputError:
        rate = as_fraction(fps)
    shape = read_mesh(mesh)
    (folder / "clips").mkdir(parents=True, exist_ok=True)
    clips: list[dict] = []
    for i, u in enumerate(utterances):
        ctx.report(0.3 + 0.65 * i / max(len(utterances), 1), f"rendering {u.uid}")
        clips += render_utterance(u, folder, rate, size, shape)
    check_pairs(folder, clips)
    prac = render_utterance(practice, folder, rate, size, shape)[0] if practice is not None else None
    conditions = list(dict.fromkeys(c["condition"] for c in clips))
    manifest = {"schema": SCHEMA, "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
                "seed": int(seed), "fps": str(fps), "settings": {"replays": int(replays)},
                "conditions": conditions, "clips": clips, "practice": prac, "provenance": provenance or {}}
    tmp = folder / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1), encoding="utf-8")
    tmp.replace(folder / MANIFEST)
    ctx.report(1.0, "study written")
    return folder / MANIFEST


def build(ctx: JobContext, settings: Settings) -> Result:
    """`headpose study build`: choose utterances, predict them with every run, render and write the folder."""
    _check(settings)
    out = Path(settings.out)
    if out.exists() and any(out.iterdir()):
        raise InputError("the study folder is not empty", path=str(out),
                         hint="choose a new folder: a study's clips and responses are never overwritten")
    utts, practice, fps = collect(settings, ctx)
    prov = {"corpus": str(Path(settings.corpus).resolve()), "runs": dict(zip(condition_names(settings.runs),
            [str(Path(r).resolve()) for r in settings.runs], strict=True)), "split": settings.split,
            "seconds": settings.seconds, "clips": settings.clips}
    path = write_study(out, utts, practice, fps, seed=settings.seed, replays=settings.replays, size=settings.size,
                       mesh=settings.mesh, provenance=prov, ctx=ctx)
    m = load_manifest(out)
    per: dict[str, int] = {}
    for c in m["clips"]:
        per[c["condition"]] = per.get(c["condition"], 0) + 1
    return Result(str(out), str(path), per, list(dict.fromkeys(u.uid for u in utts)), float(settings.seconds),
                  [(u.uid, round(float(u.start_s), 6)) for u in utts])


def load_manifest(folder: str | Path) -> dict:
    """The manifest of a study folder, checked (one clear line when it is not one)."""
    folder = Path(folder)
    path = folder / MANIFEST
    if not path.is_file():
        raise InputError("not a study folder (no manifest.json)", path=str(folder),
                         hint="build one with `headpose study build --corpus C.h5 --run RUN --out STUDY/`")
    try:
        m = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as e:
        raise InputError(f"the study manifest cannot be read ({e.__class__.__name__})", path=str(path),
                         hint="rebuild the study") from None
    if m.get("schema") != SCHEMA or not isinstance(m.get("clips"), list) or not m["clips"]:
        raise InputError("not a study manifest of this version", path=str(path), hint="rebuild the study")
    for c in [*m["clips"], *([m["practice"]] if m.get("practice") else [])]:
        if not isinstance(c, dict) or not re.fullmatch(r"[0-9a-f]{12}", str(c.get("id", ""))) \
                or not {"condition", "utterance", "duration_s", "sha256"} <= set(c):
            raise InputError("the manifest lists a clip without a valid id or its fields", path=str(path),
                             hint="rebuild the study; the manifest was edited or damaged")
    return m
