"""Generate a complete synthetic project: rig, media, TextGrids, utterance table and ground truth.

`generate(out, size, seed, motion, ctx)` writes a real project (project.toml, store.h5, media/) plus
groundtruth/ (groundtruth.h5 and the TextGrids), deterministic from the seed: every random draw comes from
child generators of np.random.SeedSequence(seed), so the same seed gives byte-identical ground truth.
Clips are rendered two at a time (processes, or threads beside other threads); each clip's frames depend
only on its own inputs.
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from capture import media, timecode
from capture.processes import die_with_parent
from capture.project import MediaRef, Project, Take
from capture.rates import as_fraction, rate_label
from capture.rig import Board, dyadic_rig
from capture.synthetic import calibration_footage as cf
from capture.synthetic import speech
from capture.synthetic.face import DEFORM_NAMES, Face, make_face
from capture.synthetic.render import FaceRenderer, add_noise, curtain, noise_bank
from capture.synthetic.rig import Size, make_cameras, seats, size_spec
from capture.synthetic.session import TakeTruth, build_take
from capture.textgrid import write_textgrid
from capture.utterances import write_table

GT_SCHEMA = 1
MIC_RATE_HZ = 44100
TAKE_TIMECODE = "01:00:00;00"
CALIB_TIMECODE = "00:50:00;00"
# Lossless FFV1 of noisy frames costs ~45 MB per tiny clip (GBs for the demo); H.264 at CRF 18 is ~50x smaller.
VIDEO_CODEC = "h264"
# x264's ultrafast preset: encoding was ~45 % of the demo's rendering time at veryfast and is ~2.5x faster here;
# the clips are ~4x larger (~200 MB for the demo) and, at the same CRF, no less faithful to the rendered frames.
VIDEO_PRESET = "ultrafast"


class _Quiet:
    """A ctx stand-in when none is given."""

    def report(self, fraction: float, message: str = "") -> None:
        """Ignore progress."""


def generate(out: str | os.PathLike, size: str = "demo", seed: int = 0, motion: str | os.PathLike | None = None,
             ctx: Any = None, *, render: bool = True) -> Project:
    """Write the synthetic project under `out` and return it opened (render=False skips the media files)."""
    spec = size_spec(size)
    ctx = ctx or _Quiet()
    if motion is not None:  # refuse a bad motion file before anything is written
        from capture.synthetic.external import load_motion

        load_motion(motion)
    seq = np.random.SeedSequence(int(seed))
    r_rig, r_face, r_take, r_cal, r_render = (np.random.default_rng(s) for s in seq.spawn(5))
    rig = dyadic_rig(spec.width, spec.height)
    fps = float(rig.frame_rate)
    project = Project.create(out, rig, name=f"demo-{size}", board=Board())
    # the demo lenses are long (~12 deg across the 360 px width): k2 and p1, p2 move a corner by < 0.03 px
    # there, too little to estimate, so solve k1 only, as one would for such lenses; free, they trade off
    # against the principal point and the focal length (and so the stereo baseline)
    # Long clips (600 frames) are detected every 2nd frame: the board moves little between neighbouring frames,
    # 300 candidates per camera still give the solver its 80 spread views, and detection (the stage's cost) halves.
    stride = 2 if spec.calibration_frames >= 300 else 1
    project.config.stages["calibrate"] = {"dist_terms": 1, "max_views": 80, "stride": stride}
    cams = make_cameras(rig, spec, r_rig)
    seat = seats(rig)
    cam_subject = {c.name: c.subject for c in rig.cameras}
    faces = {s.name: make_face(s.name, r_face) for s in rig.subjects}
    ctx.report(0.02, "building takes")
    if motion is not None:
        from capture.synthetic.external import external_take

        takes = [external_take(motion, faces, cams, cam_subject, seat, fps, r_take)]  # replaces faces["A"]
        _write_motion_markup(project, motion)
    else:
        takes = _takes(spec, r_take, faces, cams, cam_subject, seat, fps, list(cams))
    calib = _calibration(spec, r_cal, rig, cams, seat, project.config.board)
    ctx.report(0.1, "writing ground truth")
    gt_dir = project.root / "groundtruth"
    gt_dir.mkdir(exist_ok=True)
    write_groundtruth(gt_dir / "groundtruth.h5", spec, seed, cams, seat, faces, takes, calib, fps,
                      motion is not None)
    rows = [r for t in takes for r in t.rows]
    with project.store.transaction() as f:
        write_table(f, rows)
    for t in takes:
        _register(project, t, cams, fps, r_take)
    _register_calibration(project, calib, fps)
    if render:
        _render_all(project, spec, takes, calib, cams, faces, seat, cam_subject, fps, r_render, ctx)
    project.save_config()
    ctx.report(1.0, "demo project ready")
    return project


# -- takes ---------------------------------------------------------------------------------------------------
def _write_motion_markup(project: Project, motion: str | os.PathLike) -> None:
    """The project's markup.toml from the motion file's point data (none for a plain 68-point file)."""
    from capture.markup_io import MARKUP_FILE, write_markup
    from capture.synthetic.external import load_motion, markup_from_motion

    markup = markup_from_motion(load_motion(motion))
    if markup is not None:
        write_markup(project.root / MARKUP_FILE, markup)


def _voices(rng: np.random.Generator) -> dict[str, speech.Voice]:
    """Subject A: lower, faster voice; subject B: higher voice."""
    return {"A": speech.Voice(rng.uniform(105, 125), 1.0, rng.uniform(1.0, 1.1)),
            "B": speech.Voice(rng.uniform(185, 215), 1.15, rng.uniform(0.9, 1.0))}


def _takes(spec: Size, rng: np.random.Generator, faces: dict, cams: dict, cam_subject: dict, seat: dict,
           fps: float, cam_names: list[str]) -> list[TakeTruth]:
    """Vignettes: the last demo take repeats the first one's sentences (repeated transcripts)."""
    voices = _voices(rng)
    out = []
    texts_first: list[str] = []
    for i in range(spec.takes):
        if i == 2 and texts_first:
            texts = texts_first
        else:
            texts = [speech.sentence(rng, int(rng.integers(spec.words[0], spec.words[1] + 1)))
                     for _ in range(spec.utterances)]
        texts_first = texts_first or texts
        offsets = {c: int(rng.integers(0, 12)) for c in cam_names}
        offsets[cam_names[int(rng.integers(len(cam_names)))]] = 0  # the take clock starts with one camera
        single = spec.takes == 1
        out.append(build_take(rng, f"T{i + 1:02d}", i, faces, cams, cam_subject, seat, voices, texts, fps,
                              chatter=single or i == 1, occlude="A" if (single or i != 1) else None,
                              leave="B" if (single or i == 1) else None, offsets=offsets,
                              short=single))
    return out


# -- calibration ---------------------------------------------------------------------------------------------
def _calibration(spec: Size, rng: np.random.Generator, rig, cams: dict, seat: dict, board: Board) -> dict:
    """Board trajectory per subject and per-camera truth (corners, in-view, faults, glare)."""
    out = {}
    for s in rig.subjects:
        R, t = cf.rig_trajectory(rng, spec.calibration_frames, spec.calibration_keys, *seat[s.name], board,
                                 [cams[c] for c in s.cameras])
        clip = cf.BoardClip(R, t, {}, {}, {}, {})
        for c in s.cameras:
            uv, inview = cf.corners_px(cams[c], board, R, t)
            speed = np.r_[0, np.linalg.norm(np.diff(uv.mean(1), axis=0), axis=1)]
            faults = cf.choose_faults(rng, len(R), speed)
            faults[~inview] |= cf.FAULTS["out_of_view"]
            centre = uv.mean(1)
            rad = np.where(faults & cf.FAULTS["glare"], 2.2 * board.square_mm * cams[c].K[0, 0]
                           / np.maximum(cams[c].depth(t), 1), 0)
            glare = np.column_stack([centre + rng.normal(0, 3, centre.shape), rad])
            clip.corners[c], clip.in_view[c], clip.faults[c], clip.glare[c] = uv, inview, faults, glare
        out[s.name] = clip
    return out


# -- ground truth file -----------------------------------------------------------------------------------------
def _ds(g: h5py.Group, name: str, data: Any, units: str = "") -> None:
    """A dataset with a units attribute (no timestamps, so files are byte-reproducible)."""
    d = g.create_dataset(name, data=data, track_times=False)
    if units:
        d.attrs["units"] = units


def _json_ds(g: h5py.Group, name: str, obj: Any) -> None:
    """A JSON-text scalar dataset."""
    g.create_dataset(name, data=json.dumps(obj), dtype=h5py.string_dtype(), track_times=False)


def write_groundtruth(path: Path, spec: Size, seed: int, cams: dict, seat: dict, faces: dict[str, Face],
                      takes: list[TakeTruth], calib: dict, fps: float, external: bool) -> None:
    """Write groundtruth.h5 (layout in docs/store.md, "Demo rig")."""
    with h5py.File(path, "w", track_order=True) as f:
        f.attrs.update({"schema_version": GT_SCHEMA, "seed": int(seed), "size": spec.name,
                        "fps": rate_label(as_fraction(fps)),
                        "external_motion": bool(external), "deform_names": json.dumps(DEFORM_NAMES),
                        "pose_axes": "nod yaw roll (deg, R = Z.Y.X of geometry.rotations); tx ty tz (mm)",
                        "calibration_faults": json.dumps(cf.FAULTS)})
        g = f.create_group("cameras", track_order=True)
        for name, c in cams.items():
            h = g.create_group(name)
            for k, u in (("K", "px"), ("dist", ""), ("R", ""), ("t", "mm")):
                _ds(h, k, getattr(c, k), u)
            h.attrs.update({"width": c.width, "height": c.height})
        g = f.create_group("seats")
        for s, (R, t) in seat.items():
            h = g.create_group(s)
            _ds(h, "R", R)
            _ds(h, "t", t, "mm")
        g = f.create_group("subjects")
        for s, face in faces.items():
            h = g.create_group(s)
            _ds(h, "reference_shape", face.reference, "mm (head frame)")
            _ds(h, "mesh_vertices", face.vertices, "mm (head frame)")
            _ds(h, "triangles", face.triangles)
            _ds(h, "deform_basis", face.basis, "mm per unit parameter")
        g = f.create_group("takes")
        for t in takes:
            _write_take(g.create_group(t.name), t, faces)
        write_table(f, [r for t in takes for r in t.rows])
        g = f.create_group("calibration")
        for s, clip in calib.items():
            h = g.create_group(s)
            _ds(h, "board_R", clip.R)
            _ds(h, "board_t", clip.t, "mm")
            for c in clip.corners:
                k = g.create_group(c)
                _ds(k, "corners", clip.corners[c].astype(np.float64), "px")
                _ds(k, "in_view", clip.in_view[c])
                _ds(k, "faults", clip.faults[c], "bit flags: calibration_faults")
                _ds(k, "glare", clip.glare[c], "px (x, y, radius)")


def _write_take(g: h5py.Group, t: TakeTruth, faces: dict[str, Face]) -> None:
    """One take's groups: per subject and per camera."""
    g.attrs.update({"frames": t.frames, "occlusion": json.dumps(t.occlusion), "leave": json.dumps(t.leave)})
    for s, st in t.subjects.items():
        h = g.create_group(s)
        lm_head = st.verts_head[:, : faces[s].n_landmarks]
        _ds(h, "pose", st.pose, "deg (nod, yaw, roll), mm (tx, ty, tz); seat frame")
        _ds(h, "shape3d_head", lm_head, "mm (head frame)")
        _ds(h, "shape3d_world", st.verts_world[:, : faces[s].n_landmarks], "mm (world)")
        _ds(h, "deformation", lm_head - faces[s].reference, "mm (head frame, shape minus reference)")
        _ds(h, "deform_params", st.params, "unit amounts of deform_names")
        _ds(h, "f0_hz", st.f0, "Hz (0 unvoiced)")
        _ds(h, "energy", st.energy, "RMS")
        _ds(h, "backchannels", np.asarray(st.backchannels, np.int64), "frame")
        _ds(h, "hand", st.hand, "0..1")
        _ds(h, "lean", st.lean, "0..1")
        _ds(h, "audio", st.audio, "16 kHz clean voice, take clock")
        _json_ds(h, "phones", st.phones)
        _json_ds(h, "words", st.words)
    for c, ct in t.cameras.items():
        h = g.create_group(c)
        lm = ct.uv[:, : ct.n_landmarks].copy()
        lm[~ct.visible] = np.nan
        _ds(h, "landmarks2d", lm, "px (NaN when not visible)")
        _ds(h, "projected2d", ct.uv[:, : ct.n_landmarks], "px (every landmark, visible or not)")
        _ds(h, "visible", ct.visible)
        _ds(h, "occluded", ct.occluded)
        _ds(h, "in_frame", ct.in_frame)
        _ds(h, "recorded", ct.recorded)
        h.attrs["offset_frames"] = ct.offset_frames


# -- project registration --------------------------------------------------------------------------------------
def _register(project: Project, t: TakeTruth, cams: dict, fps: float, rng: np.random.Generator) -> None:
    """Add the take's media references (timecodes per stream) and write its TextGrids."""
    rate = project.config.rig.frame_rate
    base = timecode.to_frames(TAKE_TIMECODE, rate) + t.index * 60 * 60
    take = Take(name=t.name, frames=t.frames, scene=f"V{t.index + 1:02d}")
    for c, ct in t.cameras.items():
        n = t.frames - ct.offset_frames
        take.cameras[c] = MediaRef(path=f"media/{t.name}/{c}.mkv", offset_frames=ct.offset_frames,
                                   start_timecode=timecode.from_frames(base + ct.offset_frames, rate),
                                   info={"frames": n, "width": cams[c].width, "height": cams[c].height})
    for s, st in t.subjects.items():
        lead_s = float(rng.uniform(0.2, 0.6))
        take.audio[s] = MediaRef(path=f"media/{t.name}/{s}.wav", offset_frames=-int(round(lead_s * fps)),
                                 info={"truth_offset_s": -lead_s, "rate": MIC_RATE_HZ})
        dur = t.frames / fps
        tiers = {"words": st.words, "phones": st.phones}
        write_textgrid(project.root / "groundtruth" / f"{t.name}_{s}.TextGrid", tiers, dur)
        shifted = {k: [(a + lead_s, b + lead_s, lab) for a, b, lab in v] for k, v in tiers.items()}
        write_textgrid(project.root / "media" / t.name / f"{s}.TextGrid", shifted, dur + lead_s)
    project.config.takes[t.name] = take


def _register_calibration(project: Project, calib: dict, fps: float) -> None:
    """Reference each camera's calibration clip."""
    rate = project.config.rig.frame_rate
    for s, clip in calib.items():
        for c in clip.corners:
            project.config.calibration_media[c] = MediaRef(
                path=f"media/calibration/{c}.mkv", start_timecode=CALIB_TIMECODE,
                info={"frames": len(clip.R), "subject": s, "rate": str(rate)})


# -- rendering -------------------------------------------------------------------------------------------------
def _render_all(project: Project, spec: Size, takes: list[TakeTruth], calib: dict, cams: dict, faces: dict,
                seat: dict, cam_subject: dict, fps: float, rng: np.random.Generator, ctx: Any) -> None:
    """Write every camera's take videos, calibration clips, and every subject's lavalier WAV.

    Clips render in two forked processes where this process runs one thread (the renderer's Python loops hold
    the GIL: threads gave ~1.3 cores of 2), else in two threads (beside the GUI's threads fork is unsafe).
    Each clip's noise comes from its own seed, so the frames are the same either way."""
    seeds = {c: int(rng.integers(2 ** 31)) for c in cams}
    for t in takes:
        _write_audio(project, t)
    jobs = [(c, t.index) for t in takes for c in cams] + [(c, None) for c in cams]
    _RENDER.update(project=project, spec=spec, takes={t.index: t for t in takes}, calib=calib, cams=cams,
                   faces=faces, seat=seat, cam_subject=cam_subject, fps=fps, seeds=seeds, jobs=jobs)
    import multiprocessing as mp
    import threading
    from concurrent.futures import ProcessPoolExecutor

    fork = "fork" in mp.get_all_start_methods() and threading.active_count() == 1
    pool = (ProcessPoolExecutor(2, mp_context=mp.get_context("fork"), initializer=die_with_parent,
                                initargs=(os.getpid(),)) if fork else ThreadPoolExecutor(max_workers=2))
    try:
        with pool:
            futures = [pool.submit(_render_job, k) for k in range(len(jobs))]
            for done, fut in enumerate(futures, 1):
                fut.result()
                ctx.report(0.1 + 0.9 * done / len(jobs), f"rendered {done}/{len(jobs)} clips")
    finally:
        _RENDER.clear()


_RENDER: dict[str, Any] = {}  # what _render_job reads: set by _render_all, inherited by its forked workers


def _render_job(k: int) -> None:
    """Render and encode clip `k` of _RENDER["jobs"]: a camera's take, or (take None) its calibration clip."""
    r = _RENDER
    project, spec, cams, cam_subject = r["project"], r["spec"], r["cams"], r["cam_subject"]
    c, ti = r["jobs"][k]
    g = np.random.default_rng([r["seeds"][c], 0 if ti is None else ti + 1])
    bg = curtain(spec.width, spec.height, np.random.default_rng(r["seeds"][c]))
    if ti is None:
        clip = r["calib"][cam_subject[c]]
        frames = _calib_frames(cams[c], project.config.board, bg, clip, c, g)
        path, tc = project.resolve(project.config.calibration_media[c].path), CALIB_TIMECODE
        audio = None
    else:
        t = r["takes"][ti]
        s = cam_subject[c]
        frames = _take_frames(cams[c], r["faces"][s], r["seat"][s], bg, t, c, g)
        ref = project.config.takes[t.name].cameras[c]
        path, tc = project.resolve(ref.path), ref.start_timecode
        audio = (_scratch_audio(t, t.cameras[c].offset_frames, r["fps"]), speech.RATE_HZ)
    media.write_video(path, frames, project.config.rig.frame_rate, codec=VIDEO_CODEC, preset=VIDEO_PRESET,
                      start_timecode=tc, audio=audio)


def _take_frames(cam, face: Face, seat: tuple, bg: np.ndarray, t: TakeTruth, name: str, rng):
    """Frames of one camera over one take (from its offset on)."""
    ren = FaceRenderer(face, cam, *seat)
    st = t.subjects[face.subject]
    ct = t.cameras[name]
    bank = noise_bank(cam.width, cam.height, rng)
    for f in range(ct.offset_frames, t.frames):
        img = bg.copy()
        hand = st.hand_world[f] if st.hand_world is not None and st.hand[f] > 0 else None
        ren.draw(img, st.verts_world[f], st.normals_world[f], st.head_R[f], st.head_t[f], ct.visible[f], hand)
        yield add_noise(img, bank, f)


def _calib_frames(cam, board: Board, bg: np.ndarray, clip: cf.BoardClip, name: str, rng):
    """Frames of one camera's calibration clip, faults applied."""
    ren = cf.BoardRenderer(cam, board, bg)
    bank = noise_bank(cam.width, cam.height, rng)
    corners = clip.corners[name]
    for f in range(len(clip.R)):
        img = ren.render(clip.R[f], clip.t[f])
        motion_px = corners[f].mean(0) - corners[max(f - 1, 0)].mean(0)
        img = cf.apply_faults(img, int(clip.faults[name][f]), motion_px, clip.glare[name][f], rng)
        yield add_noise(img, bank, f)


def _scratch_audio(t: TakeTruth, offset_frames: int, fps: float) -> np.ndarray:
    """A camera's scratch track: both voices as the room hears them, from the camera's first frame on."""
    room = sum(0.5 * st.audio.astype(np.float64) for st in t.subjects.values())
    start = int(round(offset_frames / fps * speech.RATE_HZ))
    stop = int(round(t.frames / fps * speech.RATE_HZ))
    track = np.zeros(max(stop - start, 1))
    seg = room[start:stop]
    track[: len(seg)] = seg
    return (track + np.random.default_rng([t.index, offset_frames]).normal(0, 0.003, track.shape)).astype(np.float32)


def _write_audio(project: Project, t: TakeTruth) -> None:
    """Lavalier WAVs at 44.1 kHz: own voice dominant, a little of the other, room noise, a lead-in."""
    subjects = sorted(t.subjects)
    g = np.random.default_rng([t.index, 77])
    for s in subjects:
        ref = project.config.takes[t.name].audio[s]
        lead = -float(ref.info["truth_offset_s"])
        mix = t.subjects[s].audio.astype(np.float64).copy()
        for o in subjects:
            if o != s:
                mix += 0.12 * t.subjects[o].audio
        mix = np.concatenate([np.zeros(int(round(lead * speech.RATE_HZ))), mix])
        mic = media.resample(mix.astype(np.float32), speech.RATE_HZ, MIC_RATE_HZ)
        mic = mic + g.normal(0, 0.002, mic.shape).astype(np.float32)
        media.write_wav(project.resolve(ref.path), mic, MIC_RATE_HZ)
