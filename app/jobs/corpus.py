"""Corpus job: speech features for every take and subject, phones from TextGrids, curation of the
utterance table (speaker rows and the listener rows derived from them), splits, export to
<project>/exports/corpus.h5.

Inputs per take and subject: audio from the store (/takes/<take>/audio/<subject>) or the take's audio
file; phones from a TextGrid (stage setting corpus.textgrids {take: {subject: path}}, else
media/textgrids/<take>_<subject>.TextGrid); pose and PCA from reconstruction
(/takes/<take>/<subject>/pose, pca) — or, with pose_source="groundtruth", from a demo project's ground truth.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from app.jobs.base import JobContext
from app.jobs.settings import layered
from capture.project import Project
from geometry.errors import InputError

STAGE = "corpus"
DEFAULTS = {"preset": "thesis", "seed": 0, "test_fraction": 0.1, "val_fraction": 0.1,
            "pose_source": "store", "roles": ["speaker", "listener"], "max_gap_frames": 12,
            "min_piece_frames": 60}


def settings(project: Project, **overrides: Any) -> dict[str, Any]:
    """Stage settings: defaults < project.toml [stages.corpus] < explicit overrides (None ignored)."""
    return layered(DEFAULTS, project.config.stages.get(STAGE, {}), overrides)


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


def write_groundtruth_textgrids(project: Project, gt: Any, st: dict[str, Any]) -> int:
    """Demo projects: write the generator's word/phone alignment as TextGrids (if absent) to import."""
    from capture.textgrid import write_textgrid

    n = 0
    for take in gt.takes:
        for subject, phones in gt.phones.get(take, {}).items():
            p = textgrid_path(project, take, subject, st)
            if p.exists():
                continue
            dur = gt.frames[take] * 1001 / 60000
            write_textgrid(p, {"words": gt.words[take].get(subject, []), "phones": phones}, dur)
            n += 1
    return n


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


def take_features(audio: np.ndarray, n_frames: int, preset_name: str, fps: Fraction = Fraction(60000, 1001)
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
        raise InputError(f"take {take}: no pose/pca for subject {subject}; run headpose reconstruct first",
                         path=project.store.path, hint="or export with --pose-source groundtruth (demo)")
    return np.asarray(pose, np.float32), np.asarray(pca, np.float32)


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


def build_items(project: Project, ctx: JobContext, st: dict[str, Any]) -> tuple[list, dict[str, Any]]:
    """Curated CorpusItems and a report (frames match, phones mapped)."""
    from learning.corpus import CorpusItem

    gt = _groundtruth(project)
    if gt is not None:
        write_groundtruth_textgrids(project, gt, st)
    rows = [r for r in utterance_rows(project, gt) if r["role"] in st["roles"]]
    takes = sorted({r["take"] for r in rows})
    feats: dict[tuple[str, str], dict[str, np.ndarray]] = {}
    audio: dict[tuple[str, str], np.ndarray] = {}
    match, mapped, unmapped = [], [], set()
    subjects = [s.name for s in project.config.rig.subjects]
    for i, take in enumerate(takes):
        ctx.report(i / max(len(takes), 1), f"features {take}")
        n = int(project.config.takes[take].frames)
        for s in subjects:
            x = take_audio(project, take, s, gt)
            f = take_features(x, n, st["preset"], project.config.rig.frame_rate)
            oh, frac, bad = take_phones(project, take, s, n, st)
            f["phones"] = oh
            feats[(take, s)], audio[(take, s)] = f, x
            match.append(all(len(v) == n for v in f.values()))
            mapped.append(frac)
            unmapped.update(bad)
    motion = {}
    items = []
    dropped: list[str] = []
    split_up: list[str] = []
    for r in rows:
        key = (r["take"], r["subject"])
        if key not in motion:
            motion[key] = take_motion(project, r["take"], r["subject"], st, gt)
        pose, pca = motion[key]
        voice = r.get("voice") or r["subject"]
        a, b = int(r["start_frame"]), int(r["end_frame"])
        n = int(project.config.takes[r["take"]].frames)
        a, b = max(0, a), min(n, b, len(pose))
        if b - a < 2:
            continue
        gap = int(st["max_gap_frames"])
        pieces = valid_pieces(pose[a:b], pca[a:b], gap, int(st["min_piece_frames"]))
        if not pieces:  # no stretch of it was reconstructed: never hand NaN downstream
            dropped.append(r["id"] + "-" + r["subject"])
            continue
        x = audio[(r["take"], voice)]
        for k, (pa, pb) in enumerate(pieces):
            fa, fb = a + pa, a + pb
            streams = {name: v[fa:fb] for name, v in feats[(r["take"], voice)].items()}
            streams["pose"], _ = fill_short_gaps(pose[fa:fb], gap)
            streams["pca"], _ = fill_short_gaps(pca[fa:fb], gap)
            s0, s1 = (int(round(t * 16000 * 1001 / 60000)) for t in (fa, fb))
            suffix = "" if len(pieces) == 1 and (pa, pb) == (0, b - a) else f"-p{k + 1}"
            if suffix:
                split_up.append(r["id"] + "-" + r["subject"])
            items.append(CorpusItem(f"{r['id']}-{r['subject']}-{r['role']}{suffix}", r["id"], r["subject"],
                                    r["role"], voice, r["take"], fa, fb, r.get("transcript", ""), streams, x[s0:s1]))
    report = {"feature_frames_match": float(np.mean(match)) if match else 0.0,
              "phones_mapped_fraction": float(np.mean(mapped)) if mapped else 0.0,
              "unmapped_phones": sorted(unmapped), "dropped_missing_pose": dropped,
              "split_at_missing_pose": sorted(set(split_up))}
    if dropped:
        ctx.event(stage=STAGE, dropped_missing_pose=dropped)
    return items, report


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


def _groundtruth(project: Project) -> Any:
    """The demo ground truth if the project has one, else None."""
    from capture import groundtruth

    if not (project.root / groundtruth.GT_FILE).exists():
        return None
    return groundtruth.load(project.root)


def run(project: Project, ctx: JobContext, *, out: str | Path | None = None, **overrides: Any) -> dict[str, Any]:
    """Build and export the corpus; returns a JSON-ready report."""
    from learning.corpus import assign_splits, export, info

    st = settings(project, **overrides)
    items, report = build_items(project, ctx.sub(0.0, 0.8), st)
    splits = assign_splits([it.group for it in items], int(st["seed"]), st["test_fraction"],
                           st["val_fraction"])
    for it in items:
        it.split = splits[it.group]
    ctx.report(0.85, "writing corpus")
    out = Path(out) if out else project.root / "exports" / "corpus.h5"
    provenance = {"stage": STAGE, "project": str(project.root), "pose_source": st["pose_source"],
                  "preset": st["preset"], "seed": int(st["seed"]), "max_gap_frames": int(st["max_gap_frames"]),
                  "dropped_missing_pose": report["dropped_missing_pose"],
                  "split_at_missing_pose": report["split_at_missing_pose"],
                  "test_fraction": st["test_fraction"], "val_fraction": st["val_fraction"]}
    export(out, items, seed=int(st["seed"]), provenance=provenance, fps=project.config.rig.fps)
    ctx.report(1.0, "corpus written")
    summary = info(out)
    return {"corpus": str(out), "utterances": len(items), "frames": summary["frames"],
            "splits": summary["splits"], **report}


def demo_step(project: Project, ctx: JobContext, state: dict[str, Any]) -> dict[str, float]:
    """Demo: export the demo corpus (pose from reconstruction when present, else ground truth)."""
    has_pose = all(project.store.exists(f"/takes/{t}/{s.name}/pose") for t in project.config.takes
                   for s in project.config.rig.subjects)
    # a demo-sized corpus (a few dozen utterances): hold out a quarter for testing, so the pooled scores and
    # the permutation test rest on several held-out speaker utterances rather than one or two
    small = len(project.config.takes) < 10
    res = run(project, ctx, pose_source="store" if has_pose else "groundtruth", seed=state.get("seed", 0),
              test_fraction=0.25 if small else None, val_fraction=0.15 if small else None)
    state["corpus"] = res["corpus"]
    return {"utterances": float(res["utterances"]), "frames": float(res["frames"]),
            "utterances_dropped_missing_pose": float(len(res["dropped_missing_pose"])),
            "utterances_split_at_missing_pose": float(len(res["split_at_missing_pose"])),
            "feature_frames_match": res["feature_frames_match"],
            "phones_mapped_fraction": res["phones_mapped_fraction"]}
