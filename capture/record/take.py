"""A finished (or interrupted) recording becomes an ordinary take: probed, fingerprinted, placed on one clock.

Each stream's offset on the take clock comes from its first capture timestamp against the take's start t0;
its sync residual is how far its capture timestamps stray from its nominal grid (index / rate) after that
offset (median and worst, ms). A camera that stopped early keeps its frames; the frames it misses up to
the take's end, and any frames its device dropped, are listed as gaps.
"""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from capture.ingest import fingerprint, probe_audio
from capture.media import VideoReader
from capture.project import MediaRef, Project, Take
from capture.record.recorder import MANIFEST
from capture.record.sinks import read_times
from geometry.errors import InputError


def probe_recorded_video(path: Path) -> dict[str, Any]:
    """Frames, rate, size and fingerprint of a recorded Matroska file (frames missing from the grid allowed)."""
    with VideoReader(path) as r:
        info = {"kind": "video", "frames": len(r), "rate": str(r.fps), "width": r.width, "height": r.height,
                "duration_s": len(r) / float(r.fps), "timecode": ""}
    info.update(size=path.stat().st_size, hash=fingerprint(path))
    return info


def residual_ms(times: np.ndarray, t0: float, offset_s: float, rate: float) -> dict[str, float]:
    """Median and worst |capture time - (t0 + offset + index / rate)| in ms (capture-clock sync residual)."""
    if not len(times):
        return {"median_ms": 0.0, "max_ms": 0.0}
    err = np.abs(times[:, 2] - (t0 + offset_s + times[:, 0] / rate)) * 1000.0
    return {"median_ms": float(np.median(err)), "max_ms": float(err.max())}


def measured_rate(times: np.ndarray) -> float:
    """Units per second from the capture timestamps (index span over capture-time span)."""
    if len(times) < 2 or times[-1, 2] <= times[0, 2]:
        return 0.0
    return float((times[-1, 0] - times[0, 0]) / (times[-1, 2] - times[0, 2]))


def clap_check(take: Take, project: Project, sync: dict[str, Any]) -> None:
    """Add to each stream's sync report the take-clock time of the clap found in it (`clap_s`) and its
    distance from the first microphone's (else first camera's) clap (`clap_residual_ms`)."""
    from capture.record.clap import audio_clap_s, video_clap_frame

    fps = float(project.config.rig.frame_rate)
    found: dict[str, float] = {}
    for subj, ref in take.audio.items():
        t = audio_clap_s(project.resolve(ref.path))
        if t is not None:
            found[subj] = ref.info["offset_s"] + t
    for cam, ref in take.cameras.items():
        k = video_clap_frame(project.resolve(ref.path), fps)
        if k is not None:
            found[cam] = (ref.offset_frames + k) / fps
    if not found:
        return
    first = next(iter(found.values()))
    for name, t in found.items():
        sync[name].update(clap_s=t, clap_residual_ms=(t - first) * 1000.0)


def register(project: Project, take_name: str, folder: Path, *, replace: bool = False,
             scene: str = "", clap: bool = True) -> tuple[Take, dict[str, Any]]:
    """Register the recording in `folder` as take `take_name`; (the take, per-stream sync report, checked
    by a clap where one is found with `clap`)."""
    man = json.loads((folder / MANIFEST).read_text(encoding="utf-8"))
    fps = Fraction(man["fps"])
    t0 = float(man["t0_monotonic_s"])
    rig = project.config.rig
    stop = man.get("stop_monotonic_s")
    sync: dict[str, Any] = {}
    take = Take(name=take_name, scene=scene)
    ends = []
    for cam in man["cameras"]:
        path = folder / f"{cam}.mkv"
        if not path.exists():
            raise InputError(f"camera {cam} recorded nothing", path=path)
        times = read_times(folder / f"{cam}.times.csv")
        info = probe_recorded_video(path)
        first = float(times[0, 2]) if len(times) else t0
        offset = int(round((first - t0) * float(fps)))
        summ = man.get("summaries", {}).get(cam, {})
        gaps = [list(map(int, g)) for g in summ.get("gaps", [])]
        info.update(gaps=[[a + offset, b + offset] for a, b in gaps], dropped=int(summ.get("dropped", 0)),
                    capture_times=project.relative(folder / f"{cam}.times.csv"),
                    ended_early=summ.get("ended_early", "") or summ.get("error", ""))
        take.cameras[cam] = MediaRef(path=project.relative(path), offset_frames=offset, info=info)
        sync[cam] = {"offset_frames": offset, "measured_rate": measured_rate(times),
                     **residual_ms(times, t0, offset / float(fps), float(fps)),
                     "source": "capture timestamps"}
        ends.append(offset + info["frames"])
    for subj in man["audio"]:
        path = folder / f"{subj}.wav"
        if not path.exists():
            raise InputError(f"microphone {subj} recorded nothing", path=path)
        times = read_times(folder / f"{subj}.times.csv")
        info = probe_audio(path, rig.audio_rate_hz)
        offset_s = float(times[0, 2] - t0) if len(times) else 0.0
        info.update(offset_s=offset_s, sync_confidence=1.0, sync="capture timestamps",
                    capture_times=project.relative(folder / f"{subj}.times.csv"))
        take.audio[subj] = MediaRef(path=project.relative(path), offset_frames=int(round(offset_s * float(fps))),
                                    info=info)
        sync[subj] = {"offset_s": offset_s, "measured_rate": measured_rate(times),
                      **residual_ms(times, t0, offset_s, float(info["rate"])),
                      "source": "capture timestamps"}
    span = int(round((float(stop) - t0) * float(fps))) if stop else 0
    take.frames = max([span, *ends]) if ends else span
    for ref in take.cameras.values():
        end = ref.offset_frames + ref.info["frames"]
        if end < take.frames:
            ref.info["gaps"].append([end, take.frames])
    if clap:
        clap_check(take, project, sync)
    project.add_take(take, replace=replace)
    return take, sync


def recover_manifest(folder: Path) -> None:
    """After a kill: complete recording.json from the timestamp logs (the stop = the last unit captured)."""
    path = folder / MANIFEST
    man = json.loads(path.read_text(encoding="utf-8"))
    if man.get("stop_monotonic_s"):
        return
    fps = float(Fraction(man["fps"]))
    last = []
    for cam in man["cameras"]:
        t = read_times(folder / f"{cam}.times.csv")
        if len(t):
            last.append(man["t0_monotonic_s"] + (t[-1, 0] + 1) / fps)
    man["stop_monotonic_s"] = min(last) if last else None
    man["recovered"] = True
    path.write_text(json.dumps(man, indent=1), encoding="utf-8")
