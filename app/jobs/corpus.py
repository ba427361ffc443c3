"""Corpus job: speech features for every take and subject, phones from TextGrids, curation of the
utterance table (speaker rows and the listener rows derived from them), splits, export to
<project>/exports/corpus.h5.

Inputs per take and subject: audio from the store (/takes/<take>/audio/<subject>) or the take's audio
file; phones from a TextGrid (stage setting corpus.textgrids {take: {subject: path}}, else
media/textgrids/<take>_<subject>.TextGrid); pose and PCA from reconstruction
(/takes/<take>/<subject>/pose, pca) — or, with pose_source="groundtruth", from a demo project's ground truth,
which the caller passes in (`truth`: app/demo loads it; this job never reads the truth itself).
A rig with one camera per subject (or a project not reconstructed yet) exports what exists: utterances, audio,
speech features and phones, without the pose and PCA streams, and says why in the report's `notes`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from app.jobs.base import JobContext
from app.jobs.stage import StageResult, StageSettings, read_record, save_record
from capture.project import Project
from capture.rates import THESIS_FPS
from geometry.errors import InputError

STAGE = "corpus"
CORPUS = Path("exports") / "corpus.h5"
ONE_CAMERA_NOTE = "no 3D pose: this rig has one camera per subject; reconstruction needs two calibrated views"
NOT_RECONSTRUCTED_NOTE = "no 3D pose: the project is not reconstructed yet (run headpose reconstruct)"


@dataclass
class Settings(StageSettings):
    """project.toml [stages.corpus]; `textgrids` is a per-take, per-subject table of TextGrid paths; `out`
    the corpus file (None: <project>/exports/corpus.h5)."""

    TABLE: ClassVar[str] = STAGE
    preset: str = "thesis"
    seed: int = 0
    test_fraction: float = 0.1
    val_fraction: float = 0.1
    pose_source: str = "store"
    roles: list[str] = field(default_factory=lambda: ["speaker", "listener"])
    max_gap_frames: int = 12
    min_piece_frames: int = 60
    textgrids: dict[str, dict[str, str]] = field(default_factory=dict)
    out: str | None = None


@dataclass
class Result(StageResult):
    """The exported corpus file, its counts and splits, and how curation went."""

    corpus: str = ""
    utterances: int = 0
    frames: int = 0
    splits: dict[str, Any] = field(default_factory=dict)
    feature_frames_match: float = 0.0
    phones_mapped_fraction: float = 0.0
    unmapped_phones: list[str] = field(default_factory=list)
    dropped_missing_pose: list[str] = field(default_factory=list)
    split_at_missing_pose: list[str] = field(default_factory=list)
    pose: bool = True
    notes: list[str] = field(default_factory=list)


DEFAULTS = {k: v for k, v in asdict(Settings()).items() if k not in ("extra", "textgrids", "out")}


def settings(project: Project, **overrides: Any) -> dict[str, Any]:
    """Stage settings as a dict: defaults < project.toml [stages.corpus] < explicit overrides (None ignored)."""
    return Settings.for_project(project, **overrides).to_dict()


def run(ctx: JobContext, project: Project, settings: Settings | None = None, *, truth: Any = None) -> Result:
    """The stage contract: build and export the corpus (to settings.out, default exports/corpus.h5); `truth`
    is a demo project's ground truth, passed in by the caller (app/demo/truth.py stage_inputs), or None."""
    st = settings if settings is not None else Settings.for_project(project)
    params = {k: v for k, v in st.to_dict().items() if k != "out"}
    return Result(**export_corpus(project, ctx, out=st.out, truth=truth, **params))


def load(project: Project) -> Result | None:
    """The last export (None when none was made, or its file is gone)."""
    res = read_record(project, "corpus", Result)
    return res if res is not None and Path(res.corpus).exists() else None


def corpus_file(project: Project) -> Path:
    """The project's corpus for the stages after this one: the last export, else exports/corpus.h5
    (InputError when there is none yet)."""
    res = load(project)
    path = Path(res.corpus) if res is not None else project.root / CORPUS
    if not path.exists():
        raise InputError("no corpus yet", path=str(path), hint="run the Corpus stage first")
    return path


def take_audio(project: Project, take: str, subject: str, gt: Any = None) -> np.ndarray:
    """16 kHz mono audio of one subject in one take (store, then media file, then ground truth)."""
    from learning.features.io import load_audio

    a = project.store.array(f"/takes/{take}/audio/{subject}")
    if a is not None:
        return np.asarray(a, np.float32)
    ref = project.config.takes[take].audio.get(subject)
    if ref is not None:
        loaded = load_audio(project.resolve(ref.path))
        return on_take_clock(loaded.samples, ref.start_s(project.config.rig.frame_rate), loaded.rate_hz)
    if gt is not None and subject in gt.audio.get(take, {}):
        return np.asarray(gt.audio[take][subject], np.float32)
    raise InputError(f"take {take} has no audio for subject {subject}", path=project.root,
                     hint="add the lavalier file to the take (headpose ingest)")


def on_take_clock(samples: np.ndarray, offset_s: float, rate_hz: int) -> np.ndarray:
    """Audio re-based so sample 0 is take time 0: a lead-in (offset < 0) is cut, a late start padded with silence."""
    skip = int(round(-offset_s * rate_hz))
    if skip >= 0:
        return np.ascontiguousarray(samples[skip:])
    return np.concatenate([np.zeros(-skip, samples.dtype), samples])


def textgrid_path(project: Project, take: str, subject: str, st: dict[str, Any]) -> Path:
    """Where the take/subject's TextGrid is expected."""
    explicit = st.get("textgrids", {}).get(take, {}).get(subject)
    if explicit:
        return project.resolve(explicit)
    return project.root / "media" / "textgrids" / f"{take}_{subject}.TextGrid"


def take_phones(project: Project, take: str, subject: str, n_frames: int, st: dict[str, Any]
                ) -> tuple[np.ndarray, float, list[str]]:
    """One-hot phones (frames × 71), fraction of phone intervals mapped, unmapped labels."""
    from capture.textgrid import read_textgrid
    from learning.features.phones import map_intervals, one_hot

    p = textgrid_path(project, take, subject, st)
    if not p.exists():
        return one_hot([], n_frames), 0.0, []
    tg = read_textgrid(p)
    if tg.phones is None:
        raise InputError("the TextGrid has no phones tier", path=p, hint="align it: headpose align AUDIO TEXT")
    mapped, unmapped = map_intervals(tg.phones, tg.words or [], path=str(p))
    speech = [lab for *_, lab in tg.phones if lab.strip()]
    bad = sum(lab in unmapped for lab in speech)
    frac = 1.0 - bad / max(len(speech), 1)
    return one_hot(mapped, n_frames), frac, unmapped


def take_features(audio: np.ndarray, n_frames: int, preset_name: str, fps: Fraction = THESIS_FPS
                  ) -> dict[str, np.ndarray]:
    """LogfBank, MFCC, energy and F0 with exactly n_frames rows (exact clock of the rig's frame rate)."""
    from dataclasses import replace

    from learning.features import audio as A
    from learning.features.extract import EXTRACTORS, extract

    cfg = A.at_rate(replace(A.preset(preset_name), clock="exact"), fps)
    A.check_signal(audio)
    return {kind: extract(kind, audio, cfg, n_frames) for kind in EXTRACTORS}


def take_motion(project: Project, take: str, subject: str, st: dict[str, Any], gt: Any
                ) -> tuple[np.ndarray, np.ndarray]:
    """(pose frames × 6, pca frames × K) from reconstruction or ground truth."""
    if st["pose_source"] == "groundtruth":
        if gt is None:
            raise InputError("pose_source groundtruth needs a demo project", path=project.root)
        pose = np.asarray(gt.pose[take][subject], np.float32)
        pca = np.asarray(gt.deform_params[take].get(subject, np.zeros((len(pose), 8))), np.float32)
        return pose, pca.reshape(len(pca), -1)
    pose = project.store.array(f"/takes/{take}/{subject}/pose")
    pca = project.store.array(f"/takes/{take}/{subject}/pca")
    if pose is None or pca is None:
        one_camera = len(project.config.rig.camera_names(subject)) < 2
        why = "has one camera (reconstruction needs two calibrated views)" if one_camera else \
            "has no pose/pca; run headpose reconstruct first"
        raise InputError(f"take {take}: subject {subject} {why}, while other takes or subjects have pose",
                         path=project.store.path, hint="a corpus has pose for all its utterances or for none")
    return np.asarray(pose, np.float32), np.asarray(pca, np.float32)


def missing_pose_note(project: Project, keys: set[tuple[str, str]], st: dict[str, Any]) -> str | None:
    """Why the corpus carries no 3D pose, or None when every (take, subject) has pose and PCA (or ground truth).

    None of them reconstructed: one camera per subject (or not reconstructed yet) -> a speech-only corpus;
    some of them: take_motion refuses the rest, so a corpus never mixes utterances with and without pose.
    """
    if st["pose_source"] == "groundtruth":
        return None
    has = [project.store.exists(f"/takes/{t}/{s}/pose") and project.store.exists(f"/takes/{t}/{s}/pca")
           for t, s in keys]
    if any(has) or not keys:
        return None
    rig = project.config.rig
    if all(len(rig.camera_names(s)) < 2 for _, s in keys):
        return ONE_CAMERA_NOTE
    return NOT_RECONSTRUCTED_NOTE


def utterance_rows(project: Project, gt: Any) -> list[dict[str, Any]]:
    """Speaker rows of the table plus derived listener rows (table from the store, else ground truth)."""
    from capture.utterances import listener_rows, read_table

    rows = read_table(project.store) or (gt.utterances if gt is not None else [])
    if not rows:
        raise InputError("the project has no utterances", path=project.store.path,
                         hint="annotate utterances (in/out points) or import TextGrids first")
    subjects = [s.name for s in project.config.rig.subjects]
    speakers = [r for r in rows if r.get("role") == "speaker" and not r.get("excluded")
                and not r.get("neutral")]
    listeners = [r for r in rows if r.get("role") == "listener" and not r.get("excluded")]
    if not listeners:
        listeners = listener_rows(speakers, subjects)
    return speakers + listeners


def build_items(project: Project, ctx: JobContext, st: dict[str, Any], gt: Any = None) -> tuple[list, dict[str, Any]]:
    """Curated CorpusItems and a report (frames match, phones mapped); `gt`: a demo's ground truth, or None.
    (All in memory: the export streams them with plan_items + iter_items instead.)"""
    plan, report = plan_items(project, st, gt)
    items = list(iter_items(project, ctx, st, gt, plan, report))
    return items, finish_report(ctx, report)


def plan_items(project: Project, st: dict[str, Any], gt: Any = None) -> tuple[dict[str, list], dict[str, Any]]:
    """First pass, statistics only (no audio): per take, the utterance pieces the corpus will hold,
    (row, voice, first frame, end frame, uid suffix), from the pose where it was reconstructed."""
    rows = [r for r in utterance_rows(project, gt) if r["role"] in st["roles"]]
    no_pose = missing_pose_note(project, {(r["take"], r["subject"]) for r in rows}, st)
    report: dict[str, Any] = {"match": [], "mapped": [], "unmapped": set(), "dropped": [], "split_up": [],
                              "no_pose": no_pose}
    plan: dict[str, list] = {t: [] for t in sorted({r["take"] for r in rows})}
    for take in plan:
        motion: dict[str, tuple[np.ndarray, np.ndarray]] = {}  # this take's only
        n = int(project.config.takes[take].frames)
        for r in (r for r in rows if r["take"] == take):
            if no_pose is None and r["subject"] not in motion:
                motion[r["subject"]] = take_motion(project, take, r["subject"], st, gt)
            pose, pca = motion.get(r["subject"], (None, None))
            a, b = int(r["start_frame"]), int(r["end_frame"])
            a, b = max(0, a), min(n, b, n if pose is None else len(pose))
            if b - a < 2:
                continue
            pieces = [(0, b - a)] if pose is None else valid_pieces(pose[a:b], pca[a:b], int(st["max_gap_frames"]),
                                                                    int(st["min_piece_frames"]))
            if not pieces:  # no stretch of it was reconstructed: never hand NaN downstream
                report["dropped"].append(r["id"] + "-" + r["subject"])
                continue
            for k, (pa, pb) in enumerate(pieces):
                suffix = "" if len(pieces) == 1 and (pa, pb) == (0, b - a) else f"-p{k + 1}"
                if suffix:
                    report["split_up"].append(r["id"] + "-" + r["subject"])
                plan[take].append((r, r.get("voice") or r["subject"], a + pa, a + pb, suffix))
    return plan, report


def iter_items(project: Project, ctx: JobContext, st: dict[str, Any], gt: Any, plan: dict[str, list],
               report: dict[str, Any], splits: dict[str, str] | None = None):
    """Second pass: the planned CorpusItems take by take (that take's audio, features and pose only are held),
    each with its split from `splits` (group -> split) when given; fills the report's per-take counts."""
    from learning.corpus import CorpusItem
    from learning.features.audio import SAMPLE_RATE_HZ

    subjects = [s.name for s in project.config.rig.subjects]
    fps = project.config.rig.frame_rate
    gap = int(st["max_gap_frames"])
    for i, (take, pieces) in enumerate(plan.items()):
        ctx.report(i / max(len(plan), 1), f"features {take}")
        n = int(project.config.takes[take].frames)
        feats: dict[str, dict[str, np.ndarray]] = {}
        audio: dict[str, np.ndarray] = {}
        for s in subjects:
            x = take_audio(project, take, s, gt)
            f = take_features(x, n, st["preset"], fps)
            oh, frac, bad = take_phones(project, take, s, n, st)
            f["phones"] = oh
            feats[s], audio[s] = f, x
            report["match"].append(all(len(v) == n for v in f.values()))
            report["mapped"].append(frac)
            report["unmapped"].update(bad)
        motion: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for r, voice, fa, fb, suffix in pieces:
            streams = {name: v[fa:fb] for name, v in feats[voice].items()}
            if report["no_pose"] is None:
                if r["subject"] not in motion:
                    motion[r["subject"]] = take_motion(project, take, r["subject"], st, gt)
                pose, pca = motion[r["subject"]]
                streams["pose"], _ = fill_short_gaps(pose[fa:fb], gap)
                streams["pca"], _ = fill_short_gaps(pca[fa:fb], gap)
            s0, s1 = (int(round(t * SAMPLE_RATE_HZ / fps)) for t in (fa, fb))
            yield CorpusItem(f"{r['id']}-{r['subject']}-{r['role']}{suffix}", r["id"], r["subject"], r["role"],
                             voice, take, fa, fb, r.get("transcript", ""), streams, audio[voice][s0:s1],
                             split=(splits or {}).get(r["id"], ""))


def finish_report(ctx: JobContext, rep: dict[str, Any]) -> dict[str, Any]:
    """The export report from the passes' counts (and the job events for what was left out)."""
    no_pose = rep["no_pose"]
    report = {"feature_frames_match": float(np.mean(rep["match"])) if rep["match"] else 0.0,
              "phones_mapped_fraction": float(np.mean(rep["mapped"])) if rep["mapped"] else 0.0,
              "unmapped_phones": sorted(rep["unmapped"]), "dropped_missing_pose": rep["dropped"],
              "split_at_missing_pose": sorted(set(rep["split_up"])), "pose": no_pose is None,
              "notes": [] if no_pose is None else [no_pose]}
    if no_pose is not None:
        ctx.event(stage=STAGE, note=no_pose)
    if rep["dropped"]:
        ctx.event(stage=STAGE, dropped_missing_pose=rep["dropped"])
    return report


def valid_pieces(pose: np.ndarray, pca: np.ndarray, max_gap: int, min_frames: int) -> list[tuple[int, int]]:
    """[start, stop) stretches of an utterance whose pose and PCA are complete once gaps of <= max_gap frames
    are filled, at least min_frames long: longer gaps cut the utterance rather than being made up."""
    bad = ~(np.isfinite(pose).all(axis=1) & np.isfinite(pca).all(axis=1))
    if not bad.any():
        return [(0, len(bad))]  # complete: kept whole, however short
    edges = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    long_gaps = [(a, b) for a, b in zip(starts, stops) if b - a > max_gap or a == 0 or b == len(bad)]
    pieces, cursor = [], 0
    for a, b in long_gaps + [(len(bad), len(bad))]:
        if a - cursor >= min_frames:
            pieces.append((cursor, a))
        cursor = b
    return pieces


def fill_short_gaps(x: np.ndarray, max_gap: int) -> tuple[np.ndarray, bool]:
    """Linearly fill NaN runs of at most `max_gap` frames (per column); False when a longer gap or NaN end remains."""
    x = np.array(x, np.float32, copy=True)
    bad = ~np.isfinite(x).all(axis=1) if x.ndim == 2 else ~np.isfinite(x)
    if not bad.any():
        return x, True
    if bad.all():
        return x, False
    edges = np.diff(np.concatenate([[0], bad.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    if (stops - starts).max() > max_gap or starts[0] == 0 or stops[-1] == len(x):
        return x, False
    good = np.flatnonzero(~bad)
    t = np.arange(len(x))
    for c in range(x.shape[1]):
        x[bad, c] = np.interp(t[bad], good, x[good, c])
    return x, True


def export_corpus(project: Project, ctx: JobContext, *, out: str | Path | None = None, truth: Any = None,
                  **overrides: Any) -> dict[str, Any]:
    """Build and export the corpus; saves the stage's record; returns a JSON-ready report (`truth`: a demo's
    ground truth, or None)."""
    from learning.corpus import assign_splits, export, info

    st = settings(project, **overrides)
    plan, rep = plan_items(project, st, truth)  # statistics only: which pieces, so the splits come first
    splits = assign_splits([r["id"] for pieces in plan.values() for r, *_ in pieces], int(st["seed"]),
                           st["test_fraction"], st["val_fraction"])
    out = Path(out) if out else project.root / CORPUS
    provenance = {"stage": STAGE, "project": str(project.root), "pose_source": st["pose_source"],
                  "preset": st["preset"], "seed": int(st["seed"]), "max_gap_frames": int(st["max_gap_frames"]),
                  "dropped_missing_pose": rep["dropped"], "split_at_missing_pose": sorted(set(rep["split_up"])),
                  **({} if rep["no_pose"] is None else {"no_pose": rep["no_pose"]}),
                  "test_fraction": st["test_fraction"], "val_fraction": st["val_fraction"]}
    n_items = [0]

    def counted(items):
        for it in items:
            n_items[0] += 1
            yield it
    # utterance by utterance into the file: one take's features in memory at a time
    export(out, counted(iter_items(project, ctx.sub(0.0, 0.95), st, truth, plan, rep, splits)),
           seed=int(st["seed"]), provenance=provenance, fps=project.config.rig.fps)
    report = finish_report(ctx, rep)
    ctx.report(1.0, "corpus written")
    summary = info(out)
    res = {"corpus": str(out), "utterances": n_items[0], "frames": summary["frames"],
           "splits": summary["splits"], **report}
    save_record(project, "corpus", Result(**res))
    return res
