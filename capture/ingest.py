"""Importing a shoot: probe and fingerprint media, register a take on one frame clock, detect moved files.

Media are referenced where they lie (default), copied, or hard/sym-linked into the project's media/.
Each file's size, duration, frame count, rate and a content fingerprint are recorded in project.toml,
so a moved or changed file is found on open (`check_media`) and can be relinked (`relink`).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import soundfile as sf

from capture.media import VideoReader, extract_audio, read_audio, resample, wav_truncation_warning
from capture.project import MediaRef, Project, Take
from capture.project_schema import check_name
from capture.sync import audio_offset, check_audible, timecode_offsets
from geometry.errors import InputError

CHUNK = 1 << 20
MIN_AUDIO_RATE_HZ = 8000  # below this a file is no speech recording (a 1 Hz WAV is refused)
SYNC_REFERENCE_S = 300.0  # the camera's scratch audio used for sync: its first 5 minutes
SYNC_MAX_LAG_S = 60.0


def fingerprint(path: Path) -> str:
    """sha256 of the size and of three 1 MiB samples (start, middle, end): fast on multi-GB camera files."""
    size = path.stat().st_size
    h = hashlib.sha256(str(size).encode())
    with open(path, "rb") as fh:
        for pos in sorted({0, max(0, size // 2 - CHUNK // 2), max(0, size - CHUNK)}):
            fh.seek(pos)
            h.update(fh.read(CHUNK))
    return h.hexdigest()[:32]


def probe_video(path: Path) -> dict:
    """Size, frame count, rate, resolution, start timecode and fingerprint of a video file (refuses VFR)."""
    with VideoReader(path) as r:
        if r.truncated:
            raise InputError(f"the video is truncated: {len(r)} of {r.declared_frames} frames are readable",
                             path=path, hint="copy the file again from the camera card")
        if not r.constant_rate:
            raise InputError("the video has a variable frame rate", path=path,
                             hint="re-encode it at the rig's constant rate (e.g. ffmpeg -vsync cfr)")
        info = {"kind": "video", "frames": len(r), "rate": str(r.fps), "width": r.width, "height": r.height,
                "duration_s": len(r) / float(r.fps), "timecode": r.start_timecode or ""}
    info.update(size=path.stat().st_size, hash=fingerprint(path))
    return info


def probe_audio(path: Path, expected_rate: int | None = None, channels: int = 1) -> dict:
    """Rate, channels, duration and fingerprint of an audio file; wrong channel count is refused."""
    try:
        meta = sf.info(str(path))
    except (sf.LibsndfileError, RuntimeError) as e:
        raise InputError(f"not a readable audio file ({e})", path=path) from None
    if meta.frames == 0:
        raise InputError("the audio file is empty", path=path)
    if meta.samplerate < MIN_AUDIO_RATE_HZ:
        raise InputError(f"the audio is sampled at {meta.samplerate} Hz, below {MIN_AUDIO_RATE_HZ} Hz; it is no "
                         "speech recording", path=path, hint="give the subject's lavalier WAV (16 kHz or more)")
    if meta.channels != channels:
        raise InputError(f"expected {channels} channel(s) per lavalier file, found {meta.channels}", path=path,
                         hint="split the file into one mono WAV per subject, or name the channel to use")
    info = {"kind": "audio", "rate": meta.samplerate, "channels": meta.channels, "frames": meta.frames,
            "duration_s": meta.frames / meta.samplerate, "size": path.stat().st_size, "hash": fingerprint(path)}
    if expected_rate and meta.samplerate != expected_rate:
        info["resampled_from"] = meta.samplerate
    return info


@dataclass
class ImportReport:
    """What an import found: per-stream offsets (frames), audio offsets (s) with confidence, warnings."""

    take: str
    video_offsets: dict[str, int]
    audio_offsets_s: dict[str, float]
    audio_confidence: dict[str, float]
    warnings: list[str]

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return dict(vars(self))


def import_take(project: Project, name: str, cameras: dict[str, str], audio: dict[str, str] | None = None, *,
                mode: str = "reference", scene: str = "", replace: bool = False) -> ImportReport:
    """Probe, place and register one take; the project is left as it was when anything is wrong.

    An existing take of the same name is replaced only with `replace` (its streams are then those given)."""
    audio = audio or {}
    rig = project.config.rig
    check_name("take", name)
    if name in project.config.takes and not replace:
        raise InputError(f"take {name!r} already exists", path=project.root / "project.toml",
                         hint="pass --replace to replace it (its cameras and audio become the ones given), "
                              "or choose another take name")
    if mode not in ("reference", "copy", "link"):
        raise InputError(f"unknown import mode {mode!r}", hint="use reference, copy or link")
    for cam in cameras:
        rig.camera(cam)
    subjects = {s.name for s in rig.subjects}
    for subj in audio:
        if subj not in subjects:
            raise InputError(f"audio given for unknown subject {subj!r}", hint=f"subjects are {sorted(subjects)}")
    vpaths = {k: Path(v).expanduser().resolve() for k, v in cameras.items()}
    apaths = {k: Path(v).expanduser().resolve() for k, v in audio.items()}
    for p in [*vpaths.values(), *apaths.values()]:
        if not p.exists():
            raise InputError("media file not found", path=p)
    vinfo = {cam: probe_video(vpaths[cam]) for cam in cameras}
    tracks = {subj: container_audio(p) for subj, p in apaths.items() if is_container(p)}
    ainfo = {subj: tracks[subj][1] if subj in tracks else probe_audio(apaths[subj], rig.audio_rate_hz)
             for subj in audio}
    warnings = _rate_warnings(vinfo, rig.frame_rate)
    warnings += [f"{subj}: {w}" for subj in audio if (w := wav_truncation_warning(apaths[subj]))]
    dests = _destinations(project, name, [*vpaths.values(), *apaths.values()], mode, replace)
    offsets, sync_warn = _video_offsets(vinfo, rig)
    warnings += sync_warn
    wav_paths = {k: v for k, v in apaths.items() if k not in tracks}
    aoff, aconf = _audio_offsets(vpaths, wav_paths, offsets, float(rig.frame_rate))
    for subj in tracks:
        aoff[subj], aconf[subj] = _container_offset(apaths[subj], vpaths, offsets, tracks[subj][0],
                                                    float(rig.frame_rate))
    frames = max(offsets[c] + vinfo[c]["frames"] for c in cameras)
    counts = {vinfo[c]["frames"] for c in cameras}
    if len(counts) > 1:
        warnings.append(f"streams have different frame counts {sorted(counts)}; the take spans {frames} frames")
    take = Take(name=name, frames=int(frames), scene=scene)
    placed: list[Path] = []  # files this import put in the project (removed again if it fails)
    try:
        for cam in cameras:
            rel = _place(project, vpaths[cam], dests.get(vpaths[cam]), mode, placed)
            take.cameras[cam] = MediaRef(path=rel, start_timecode=vinfo[cam]["timecode"] or None,
                                         offset_frames=int(offsets[cam]), info=vinfo[cam])
        for subj in audio:
            rel = _place(project, apaths[subj], dests.get(apaths[subj]), mode, placed)
            info = {**ainfo[subj], "offset_s": aoff.get(subj, 0.0), "sync_confidence": aconf.get(subj, 0.0)}
            take.audio[subj] = MediaRef(path=rel, info=info,
                                        offset_frames=int(round(aoff.get(subj, 0.0) * float(rig.frame_rate))))
        project.add_take(take, replace=replace)
    except BaseException:
        for p in placed:  # a failed import (a full disk, say) leaves no file behind, so a retry works
            p.unlink(missing_ok=True)
        raise
    if tracks:
        _store_tracks(project, name, {s: (tracks[s][0], aoff[s]) for s in tracks})
    return ImportReport(name, {c: int(o) for c, o in offsets.items()}, aoff, aconf, warnings)


def _rate_warnings(vinfo: dict[str, dict], rate) -> list[str]:
    """Warnings for streams whose frame rate differs from the rig's."""
    out = []
    for cam, info in vinfo.items():
        if abs(float(eval_rate(info["rate"])) - float(rate)) > 1e-3:
            out.append(f"{cam}: {float(eval_rate(info['rate'])):.3f} fps differs from the rig's {float(rate):.3f}")
    return out


def eval_rate(text: str) -> float:
    """Parse a rate written as 'N/D' or 'N'."""
    num, _, den = str(text).partition("/")
    return float(num) / float(den or 1)


def _video_offsets(vinfo: dict[str, dict], rig) -> tuple[dict[str, int], list[str]]:
    """Per-camera start offsets from timecodes; cameras without one start at 0 (with a warning)."""
    with_tc = {c: i["timecode"] for c, i in vinfo.items() if i["timecode"]}
    offsets = {c: 0 for c in vinfo}
    warnings = []
    if with_tc:
        offsets.update(timecode_offsets(with_tc, rig.frame_rate))
    missing = sorted(set(vinfo) - set(with_tc))
    if missing:
        warnings.append(f"no timecode in {missing}: placed at the take's start; sync them by audio or nudge them")
    return offsets, warnings


def _audio_offsets(vpaths: dict[str, Path], apaths: dict[str, Path], video_offsets: dict[str, int],
                   fps: float) -> tuple[dict[str, float], dict[str, float]]:
    """Offset (s, on the take clock) of each lavalier file, by cross-correlating with a camera's scratch audio."""
    offsets, conf = {}, {}
    scratch = _scratch_audio(vpaths) if apaths else None
    for subj in apaths:
        if scratch is None:
            offsets[subj], conf[subj] = 0.0, 0.0
            continue
        cam, ref = scratch
        check_audible(ref, str(vpaths[cam]))
        max_lag_s = min(SYNC_MAX_LAG_S, len(ref) / 16000)
        sig = read_head(apaths[subj], len(ref) / 16000 + max_lag_s)  # bounded: never the whole recording
        check_audible(sig, str(apaths[subj]))
        res = audio_offset(ref, sig, 16000, max_lag_s=max_lag_s)
        offsets[subj] = float(res.lag_s + video_offsets[cam] / fps)
        conf[subj] = float(res.confidence)
    return offsets, conf


def is_container(path: Path) -> bool:
    """Whether an --audio file is a video container (its audio track is then the subject's voice)."""
    return path.suffix.lower() in VIDEO_EXTENSIONS


def container_audio(path: Path, rate_hz: int = 16000) -> tuple[np.ndarray, dict]:
    """The first audio track of a video file, down-mixed to mono at 16 kHz (PyAV), and its probe info."""
    data, rate = extract_audio(path)
    mono = resample(data.mean(axis=1), rate, rate_hz).astype(np.float32)
    info = {"kind": "audio", "container": True, "rate": int(rate), "channels": int(data.shape[1]),
            "frames": int(data.shape[0]), "duration_s": data.shape[0] / rate, "size": path.stat().st_size,
            "hash": fingerprint(path)}
    if rate != rate_hz:
        info["resampled_from"] = int(rate)
    return mono, info


def _container_offset(path: Path, vpaths: dict[str, Path], video_offsets: dict[str, int], track: np.ndarray,
                      fps: float) -> tuple[float, float]:
    """Take-clock start (s) of a container's audio: its camera's start when it is that camera's file, else by
    cross-correlation with the first camera's scratch audio; (offset_s, confidence)."""
    for cam, vp in vpaths.items():
        if vp == path:
            return video_offsets[cam] / fps, 1.0
    scratch = _scratch_audio(vpaths)
    if scratch is None:
        return 0.0, 0.0
    cam, ref = scratch
    check_audible(ref, str(vpaths[cam]))
    max_lag_s = min(SYNC_MAX_LAG_S, len(ref) / 16000)
    head = track[: int((len(ref) / 16000 + max_lag_s) * 16000)]
    check_audible(head, str(path))
    res = audio_offset(ref, head, 16000, max_lag_s=max_lag_s)
    return float(res.lag_s + video_offsets[cam] / fps), float(res.confidence)


def _scratch_audio(vpaths: dict[str, Path]) -> tuple[str, np.ndarray] | None:
    """(camera, 16 kHz mono scratch audio) of the first camera file with an audio track, else None."""
    for cam, vp in vpaths.items():
        try:
            data, rate = extract_audio(vp)
        except InputError:
            continue
        head = data[: int(SYNC_REFERENCE_S * rate)]  # the first minutes are enough to find the offset
        return cam, resample(head.mean(axis=1), rate, 16000)
    return None


def read_head(path: Path, seconds: float, rate_hz: int = 16000) -> np.ndarray:
    """The first `seconds` of a mono audio file at `rate_hz`, read in blocks (bounded memory, whatever the
    file's length)."""
    try:
        meta = sf.info(str(path))
    except (sf.LibsndfileError, RuntimeError):
        return read_audio(path, rate_hz)[0][: int(seconds * rate_hz)]
    n = min(meta.frames, int(np.ceil(seconds * meta.samplerate)))
    data, rate = sf.read(str(path), frames=n, dtype="float32", always_2d=True)
    return np.asarray(resample(data.mean(axis=1), rate, rate_hz), np.float32)


def _store_tracks(project: Project, take: str, tracks: dict[str, tuple[np.ndarray, float]],
                  rate_hz: int = 16000) -> None:
    """Write decoded container audio on the take clock to /takes/<take>/audio/<subject> (read by the corpus)."""
    with project.store.transaction() as f:
        for subj, (samples, offset_s) in tracks.items():
            skip = int(round(-offset_s * rate_hz))
            x = samples[skip:] if skip >= 0 else np.concatenate([np.zeros(-skip, np.float32), samples])
            key = f"takes/{take}/audio/{subj}"
            if key in f:
                del f[key]
            ds = f.create_dataset(key, data=np.ascontiguousarray(x, np.float32))
            ds.attrs.update(rate_hz=rate_hz, source="video container audio track, on the take clock")


def _destinations(project: Project, take: str, sources: list[Path], mode: str, replace: bool) -> dict[Path, Path]:
    """Where copy/link puts each file (media/TAKE/NAME, checked to lie inside the project); an existing
    different file there is refused unless `replace`. Checked before anything is written."""
    if mode == "reference":
        return {}
    dests = {src: project.inside(Path("media") / take / src.name) for src in sources}
    if len(set(dests.values())) != len(dests):
        raise InputError("two imported files have the same name", hint="rename one, or import by reference")
    for src, dest in dests.items():
        if dest.exists() and not same_file(src, dest) and not same_content(src, dest) and not replace:
            raise InputError("a different file of this name is already in the project", path=dest,
                             hint="pass --replace to replace it, or rename the file")
    return dests


def same_file(a: Path, b: Path) -> bool:
    """Whether two paths name one file (same resolved path, or the same inode through a link)."""
    try:
        return a.resolve() == b.resolve() or os.path.samefile(a, b)
    except OSError:
        return False


def same_content(a: Path, b: Path) -> bool:
    """Whether two files have the same size and fingerprint (a copy an earlier import already placed)."""
    try:
        return a.stat().st_size == b.stat().st_size and fingerprint(a) == fingerprint(b)
    except OSError:
        return False


def _place(project: Project, src: Path, dest: Path | None, mode: str, placed: list[Path] | None = None) -> str:
    """Reference, copy or link a media file (into a unique temp name, renamed over `dest`); returns the
    path stored in project.toml. A new file is added to `placed`; a full disk is one line naming the file."""
    if mode == "reference" or dest is None:
        return project.relative(src)
    dest.parent.mkdir(parents=True, exist_ok=True)
    if same_file(src, dest) or (dest.exists() and same_content(src, dest)):
        return project.relative(dest)
    existed = dest.exists() or dest.is_symlink()
    fd, tmp_name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        tmp.unlink()
        if mode == "copy":
            shutil.copy2(src, tmp)
        else:
            try:
                os.link(src, tmp)
            except OSError:
                tmp.symlink_to(src)
        os.replace(tmp, dest)
        if not existed and placed is not None:
            placed.append(dest)
    except OSError as e:
        from capture.outputs import disk_full, is_disk_full

        if is_disk_full(e):
            raise disk_full(dest, needed=src.stat().st_size) from None
        raise
    finally:
        if tmp.is_symlink() or tmp.exists():
            tmp.unlink()
    return project.relative(dest)


def check_media(project: Project) -> list[dict]:
    """Every referenced media file that is missing or has changed since import, with what to do."""
    problems = []
    for take in project.config.takes.values():
        for kind, refs in (("camera", take.cameras), ("audio", take.audio)):
            for key, ref in refs.items():
                p = project.resolve(ref.path)
                if not p.exists():
                    problems.append({"take": take.name, kind: key, "path": str(p), "problem": "missing",
                                     "hint": f"headpose relink {project.root} --take {take.name} "
                                             f"--stream {key} NEW_PATH (or --search FOLDER)"})
                elif ref.info.get("hash") and (p.stat().st_size != ref.info.get("size")
                                               or fingerprint(p) != ref.info["hash"]):
                    problems.append({"take": take.name, kind: key, "path": str(p), "problem": "changed",
                                     "hint": "the file differs from the one imported; relink the right file"})
    return problems


def relink(project: Project, take_name: str, stream: str, new_path: str | os.PathLike, *,
           force: bool = False) -> MediaRef:
    """Point a take's stream (camera or subject) at a moved file; its fingerprint must match unless forced."""
    take = project.take(take_name)
    refs = take.cameras if stream in take.cameras else take.audio if stream in take.audio else None
    if refs is None:
        raise InputError(f"take {take_name} has no stream {stream!r}",
                         hint=f"streams are {sorted(take.cameras) + sorted(take.audio)}")
    new = Path(new_path).expanduser().resolve()
    if not new.is_file():
        raise InputError("file not found", path=new)
    ref = refs[stream]
    probed = None
    if force and refs is take.cameras:  # a changed file is accepted, but it must still be a readable video
        probed = probe_video(new)
    elif force:
        probed = probe_audio(new, project.config.rig.audio_rate_hz)
    if ref.info.get("hash") and fingerprint(new) != ref.info["hash"] and not force:
        raise InputError("this file's content differs from the one imported", path=new,
                         hint="pick the original file, or relink with --force to accept a changed file")
    ref.path = project.relative(new)
    if probed is not None:  # the new file's rate, frames and duration replace the old file's
        ref.info.pop("resampled_from", None)
        ref.info.update(probed)
        if refs is take.cameras:
            take.frames = max(int(r.offset_frames) + int(r.info.get("frames", 0)) for r in take.cameras.values())
    project.save_config()
    return ref


def search_and_relink(project: Project, folder: str | os.PathLike) -> list[dict]:
    """Relink every missing file to a file of the same name and fingerprint found under `folder`."""
    folder = Path(folder)
    fixed = []
    for prob in check_media(project):
        if prob["problem"] != "missing":
            continue
        stream = prob.get("camera") or prob.get("audio")
        for cand in folder.rglob(Path(prob["path"]).name):
            try:
                relink(project, prob["take"], stream, cand)
            except InputError:
                continue
            fixed.append({**prob, "new_path": str(cand)})
            break
    return fixed


AUDIO_EXTENSIONS = {".wav", ".flac", ".bwf", ".aif", ".aiff"}
VIDEO_EXTENSIONS = {".mov", ".mp4", ".mxf", ".avi", ".mkv", ".m4v", ".mts", ".mpg", ".mpeg", ".webm"}


def _tokens(name: str) -> set[str]:
    """Lower-case word tokens of a file name (split on separators and letter/digit boundaries)."""
    import re

    stem = Path(name).stem.lower()
    return {t for t in re.split(r"[^a-z0-9]+|(?<=[a-z])(?=[0-9])|(?<=[0-9])(?=[a-z])", stem) if t}


def assign_files(paths: list[str], rig) -> tuple[dict[str, str], dict[str, str], list[str]]:
    """Match dropped files to cameras and subjects by name: (cameras, audio, unassigned).

    A video matches a camera whose full name (e.g. A_left -> tokens a, left) is contained in its tokens;
    an audio file matches a subject whose name is one of its tokens. Ambiguous files stay unassigned.
    """
    cameras: dict[str, str] = {}
    audio: dict[str, str] = {}
    left: list[str] = []
    for p in paths:
        tok = _tokens(p)
        ext = Path(p).suffix.lower()
        if ext in AUDIO_EXTENSIONS:
            hits = [s.name for s in rig.subjects if s.name.lower() in tok and s.name not in audio]
            target, names = audio, hits
        elif ext in VIDEO_EXTENSIONS:
            hits = [c.name for c in rig.cameras if _tokens(c.name) <= tok and c.name not in cameras]
            if not hits:  # e.g. "subjectA_cam_L.mov": subject + position initial
                hits = [c.name for c in rig.cameras if c.subject.lower() in tok
                        and (c.position.lower() in tok or c.position[0].lower() in tok) and c.name not in cameras]
            target, names = cameras, hits
        else:
            left.append(p)
            continue
        if len(names) == 1:
            target[names[0]] = p
        else:
            left.append(p)
    return cameras, audio, left
