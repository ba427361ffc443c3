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

from dataclasses import dataclass, field, replace
from fractions import Fraction
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from app.jobs.base import JobContext
from app.jobs.stage import StageResult, StageSettings, read_record, save_record
from capture.project import Project
from capture.rates import THESIS_FPS
from geometry.errors import InputError
from geometry.smoothing import true_runs

STAGE = "corpus"
CORPUS = Path("exports") / "corpus.h5"
ONE_CAMERA_NOTE = "no 3D pose: this rig has one camera per subject; reconstruction needs two calibrated views"
NOT_RECONSTRUCTED_NOTE = "no 3D pose: the project is not reconstructed yet (run headpose reconstruct)"
UTTERANCE_DEFINITION = ("utterance: one speech span of one subject exported to the corpus (corpus.utterances); "
                        "the review scores the held-out (test) speaker utterances among them")
SPLIT_ORDER = ("train", "val", "test")


@dataclass
class Settings(StageSettings):
    """project.toml [stages.corpus]; `textgrids` is a per-take, per-subject table of TextGrid paths; `out`
    the corpus file (None: <project>/exports/corpus.h5); `pose_source`: "store" (reconstruction),
    "groundtruth" (a demo's truth) or "auto" (the store when complete, else the truth where given)."""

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
    pose_method: str | None = None  # how the store's pose was made (stereo, monocular, stereo+monocular)
    notes: list[str] = field(default_factory=list)


def run(ctx: JobContext, project: Project, settings: Settings | None = None, *, truth: Any = None) -> Result:
    """The stage contract: speech features, phones and motion for every utterance, curated, split, exported
    through the learning layer's writer (to settings.out, default exports/corpus.h5); `truth` is a demo
    project's ground truth, passed in by the caller (app/demo/truth.py stage_inputs), or None."""
    from learning.corpus import assign_splits, export, info

    st = settings if settings is not None else Settings.for_project(project)
    if st.pose_source == "auto":
        st = replace(st, pose_source=auto_pose_source(project, truth))
    plan, rep = plan_items(project, st, truth)  # statistics only: which pieces, so the splits come first
    splits = assign_splits([r["id"] for pieces in plan.values() for r, *_ in pieces], int(st.seed),
                           st.test_fraction, st.val_fraction)
    out = corpus_out(project, st.out)
    provenance = {"stage": STAGE, "project": str(project.root), "pose_source": st.pose_source,
                  "preset": st.preset, "seed": int(st.seed), "max_gap_frames": int(st.max_gap_frames),
                  "dropped_missing_pose": rep["dropped"], "split_at_missing_pose": sorted(set(rep["split_up"])),
                  **({} if rep["no_pose"] is None else {"no_pose": rep["no_pose"]}),
                  "test_fraction": st.test_fraction, "val_fraction": st.val_fraction}
    from app.jobs.reconstruct_mono import pose_method  # stereo / monocular / stereo+monocular

    method = None
    if rep["no_pose"] is None and st.pose_source != "groundtruth":
        method = provenance["pose_method"] = pose_method(project, {(take, r["subject"]) for take, pieces in plan.items()
                                                                   for r, *_ in pieces})
    written = [0]

    def counted(items: Any) -> Any:
        """The items as they pass into the file, counted."""
        for it in items:
            written[0] += 1
            yield it

    from capture.outputs import atomic_output

    with atomic_output(out) as tmp:  # utterance by utterance; a full disk or an error leaves no partial corpus
        export(tmp, counted(iter_items(project, ctx.sub(0.0, 0.95), st, truth, plan, rep, splits)),
               seed=int(st.seed), provenance=provenance, fps=project.config.rig.fps)
    report = finish_report(ctx, rep)
    ctx.report(1.0, "corpus written")
    summary = info(out)
    return save_record(project, STAGE, Result(corpus=str(out), utterances=written[0], frames=summary["frames"],
                                              splits=summary["splits"], pose_method=method, **report))


def auto_pose_source(project: Project, truth: Any = None) -> str:
    """pose_source "auto": "store" when every take and subject has reconstructed pose, else "groundtruth"
    where the caller passed a demo's truth, else "store" (a speech-only corpus, with a note)."""
    have = all(project.store.exists(f"/takes/{t}/{s.name}/pose") for t in project.config.takes
               for s in project.config.rig.subjects)
    return "store" if have or truth is None else "groundtruth"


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


def corpus_out(project: Project, out: str | Path | None, what: str = "the corpus file") -> Path:
    """The corpus file to write: `out`, else exports/corpus.h5 (checked to lie inside the project, through any
    symlink); never a managed project path (store, media, journal, project.toml)."""
    from capture.outputs import final_name, inside, refuse_managed

    if out and not Path(out).expanduser().is_absolute():  # a project setting: relative to the project
        out = Path(project.root).absolute() / out
    path = final_name(out) if out else inside(project.root, CORPUS, what)
    refuse_managed(path, what)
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


def textgrid_path(project: Project, take: str, subject: str, st: Settings) -> Path:
    """Where the take/subject's TextGrid is expected."""
    explicit = st.textgrids.get(take, {}).get(subject)
    if explicit:
        return project.resolve(explicit)
    return project.root / "media" / "textgrids" / f"{take}_{subject}.TextGrid"


def take_phones(project: Project, take: str, subject: str, n_frames: int, st: Settings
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


def take_motion(project: Project, take: str, subject: str, st: Settings, gt: Any
                ) -> tuple[np.ndarray, np.ndarray]:
    """(pose frames × 6, pca frames × K) from reconstruction or ground truth."""
    if st.pose_source == "groundtruth":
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


def missing_pose_note(project: Project, keys: set[tuple[str, str]], st: Settings) -> str | None:
    """Why the corpus carries no 3D pose, or None when every (take, subject) has pose and PCA (or ground truth).

    None of them reconstructed: one camera per subject (or not reconstructed yet) -> a speech-only corpus;
    some of them: take_motion refuses the rest, so a corpus never mixes utterances with and without pose.
    """
    if st.pose_source == "groundtruth":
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


def build_items(project: Project, ctx: JobContext, st: Settings, gt: Any = None) -> tuple[list, dict[str, Any]]:
    """Curated CorpusItems and a report (frames match, phones mapped); `gt`: a demo's ground truth, or None.
    (All in memory: the export streams them with plan_items + iter_items instead.)"""
    plan, report = plan_items(project, st, gt)
    items = list(iter_items(project, ctx, st, gt, plan, report))
    return items, finish_report(ctx, report)


def plan_items(project: Project, st: Settings, gt: Any = None) -> tuple[dict[str, list], dict[str, Any]]:
    """First pass, statistics only (no audio): per take, the utterance pieces the corpus will hold,
    (row, voice, first frame, end frame, uid suffix), from the pose where it was reconstructed."""
    rows = [r for r in utterance_rows(project, gt) if r["role"] in st.roles]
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
            pieces = [(0, b - a)] if pose is None else valid_pieces(pose[a:b], pca[a:b], int(st.max_gap_frames),
                                                                    int(st.min_piece_frames))
            if not pieces:  # no stretch of it was reconstructed: never hand NaN downstream
                report["dropped"].append(r["id"] + "-" + r["subject"])
                continue
            for k, (pa, pb) in enumerate(pieces):
                suffix = "" if len(pieces) == 1 and (pa, pb) == (0, b - a) else f"-p{k + 1}"
                if suffix:
                    report["split_up"].append(r["id"] + "-" + r["subject"])
                plan[take].append((r, r.get("voice") or r["subject"], a + pa, a + pb, suffix))
    return plan, report


def iter_items(project: Project, ctx: JobContext, st: Settings, gt: Any, plan: dict[str, list],
               report: dict[str, Any], splits: dict[str, str] | None = None):
    """Second pass: the planned CorpusItems take by take (that take's audio, features and pose only are held),
    each with its split from `splits` (group -> split) when given; fills the report's per-take counts."""
    from learning.corpus import CorpusItem
    from learning.features.audio import SAMPLE_RATE_HZ

    subjects = [s.name for s in project.config.rig.subjects]
    fps = project.config.rig.frame_rate
    gap = int(st.max_gap_frames)
    total, done = max(sum(len(p) for p in plan.values()), 1), 0  # progress: utterance pieces written
    for take, pieces in plan.items():
        ctx.report(done / total, f"features {take}")
        n = int(project.config.takes[take].frames)
        feats: dict[str, dict[str, np.ndarray]] = {}
        audio: dict[str, np.ndarray] = {}
        for s in subjects:
            x = take_audio(project, take, s, gt)
            f = take_features(x, n, st.preset, fps)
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
            done += 1
            ctx.report(done / total, f"{take}: {done} of {total} utterances")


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
    long_gaps = [(a, b) for a, b in true_runs(bad) if b - a > max_gap or a == 0 or b == len(bad)]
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
    runs = true_runs(bad)
    if max(b - a for a, b in runs) > max_gap or runs[0][0] == 0 or runs[-1][1] == len(x):
        return x, False
    good = np.flatnonzero(~bad)
    t = np.arange(len(x))
    for c in range(x.shape[1]):
        x[bad, c] = np.interp(t[bad], good, x[good, c])
    return x, True


# -- read models: what the Corpus panel draws -------------------------------------------------------------

def default_out(project: Project) -> Path:
    """Where an export goes unless told otherwise: the last export's file, else <project>/exports/corpus.h5."""
    res = load(project)
    return Path(res.corpus) if res is not None else project.root / CORPUS


def take_phone_intervals(project: Project, take: str, subject: str, corpus: str | Path | None = None
                         ) -> list[tuple[float, float, str]]:
    """Phone intervals (start_s, end_s, label) of a take's voice: its TextGrid, else the exported `corpus`."""
    from capture.textgrid import read_textgrid

    path = textgrid_path(project, take, subject, Settings.for_project(project))
    ivs: list[tuple] = []
    if path.exists():
        ivs = list(read_textgrid(path).phones or [])
    elif corpus is not None and Path(corpus).exists():
        ivs = corpus_phones(str(corpus), take, subject, float(project.config.rig.frame_rate))
    return [(float(a), float(b), str(lab)) for a, b, lab in ivs]


MAX_SCATTER = 20000  # pose frames per (subject, role) kept for the Corpus panel's scatter plots


def onehot_intervals(onehot: np.ndarray, start_frame: int, labels: list[str], fps: float) -> list[tuple]:
    """(start_s, end_s, label) runs of a frames × labels one-hot array starting at take frame `start_frame`."""
    if len(onehot) == 0:
        return []
    idx = np.asarray(onehot).argmax(1)
    cuts = np.flatnonzero(np.diff(idx)) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [len(idx)]])
    return [((start_frame + a) / fps, (start_frame + b) / fps, labels[idx[a]]) for a, b in zip(starts, ends)]


def split_counts_text(counts: dict[str, int], noun: str = "utterances") -> str:
    """Counts per split as a line to read, e.g. "train 30 · val 6 · test 5 utterances" (train, val, test
    first, then any other split by name; an empty or "-" split name reads "no split")."""
    order = [s for s in SPLIT_ORDER if s in counts] + sorted(s for s in counts if s not in SPLIT_ORDER)
    if not order:
        return f"no {noun}"
    return " · ".join(f"{s if s and s != '-' else 'no split'} {int(counts[s])}" for s in order) + f" {noun}"


def load_corpus_view(path: Path) -> dict[str, Any]:
    """An exported corpus for the panel, read lazily through learning.corpus_reader: at open only its utterance
    index (UtteranceInfo by uid) and phone labels; arrays are read when shown (corpus_distribution, phones)."""
    from learning.corpus_reader import Corpus

    with Corpus(path) as c:
        return {"path": str(path), "utterances": c.utterances, "labels": c.phone_labels()}


def corpus_distribution(path: Path, utterances: dict[str, Any]) -> dict[str, Any]:
    """Per (subject, role): pose statistics over every frame and a thinned pose sample for the plots, streamed
    one utterance at a time (memory flat in the size of the corpus)."""
    from learning.corpus_reader import Corpus

    groups: dict[tuple[str, str], list[str]] = {}
    for uid, u in utterances.items():
        groups.setdefault((u.subject, u.role), []).append(uid)
    with Corpus(path) as c:
        stats = {k: c.summarise("pose", uids, MAX_SCATTER) for k, uids in sorted(groups.items())}
    stats = {k: v for k, v in stats.items() if v.frames}
    return {"pose": {k: v.sample for k, v in stats.items()}, "pose_stats": stats}


def corpus_phones(path: str, take: str, voice: str, fps: float) -> list[tuple]:
    """Phone intervals of one take and voice from an exported corpus (its speaker utterances' one-hots; only
    those utterances' phones are read)."""
    from learning.corpus_reader import Corpus

    out = []
    with Corpus(path) as c:
        labels = c.phone_labels()
        for uid, u in c.utterances.items():
            if u.take == take and u.voice == voice and u.role == "speaker" and c.has(uid, "phones"):
                out += onehot_intervals(c.array(uid, "phones"), u.start_frame, labels, fps)
    return sorted(out)


def correlations(ctx: JobContext, path: str, role: str) -> dict[str, Any]:
    """A job: thesis Tables 4.1-4.3 per subject for the corpus utterances of `role` (the Corpus panel's
    Correlation tab)."""
    from learning.corpus_reader import Corpus
    from learning.correlation import correlation_report

    with Corpus(path) as c:
        by_subject: dict[str, list] = {}
        items = [(uid, u) for uid, u in c.utterances.items() if u.role == role]
        for i, (uid, u) in enumerate(items):
            ctx.report(0.8 * i / max(len(items), 1), f"reading {uid}")
            by_subject.setdefault(u.subject, []).append(
                {k: c.array(uid, k) for k in ("pose", "energy", "f0", "logfbank", "mfcc")})
    out = {}
    for i, (s, us) in enumerate(sorted(by_subject.items())):
        ctx.report(0.8 + 0.2 * i / max(len(by_subject), 1), f"correlating {s}")
        out[s] = correlation_report(us)
    return out
