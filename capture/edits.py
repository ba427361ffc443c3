"""Manual edits that go through the journal, and how each is applied to the store.

Landmarks live at /takes/<take>/<camera>/landmarks (frames x points x 2, px, NaN where absent),
per-frame status at .../status (uint8, capture.store.STATUS) and per-point provenance at
.../point_source (frames x points, uint8, same codes).
"""

from __future__ import annotations

import json
from typing import Any

import h5py
import numpy as np

from capture.store import STATUS
from geometry.errors import InputError


def stream_group(take: str, camera: str) -> str:
    """HDF5 path of one camera stream of a take."""
    return f"takes/{take}/{camera}"


def ensure_stream(f: h5py.File, take: str, camera: str, frames: int, points: int) -> h5py.Group:
    """Create the landmark/status/provenance datasets of a stream if they are missing."""
    g = f.require_group(stream_group(take, camera))
    if "landmarks" not in g:
        ds = g.create_dataset("landmarks", data=np.full((frames, points, 2), np.nan, np.float32))
        ds.attrs["units"] = "px"
    if "status" not in g:
        g.create_dataset("status", data=np.zeros(frames, np.uint8)).attrs["codes"] = str(STATUS)
    if "point_source" not in g:
        g.create_dataset("point_source", data=np.zeros((frames, points), np.uint8))
    return g


def apply_set_points(f: h5py.File, args: dict[str, Any]) -> None:
    """Move landmarks `points` of one frame to `xy` (px) and mark them with `source` (default corrected)."""
    g = f.get(stream_group(args["take"], args["camera"]))
    if g is None or "landmarks" not in g:
        n_frames = int(args.get("frames", args["frame"] + 1))
        g = ensure_stream(f, args["take"], args["camera"], n_frames, int(args["n_points"]))
    lm = g["landmarks"]
    frame = int(args["frame"])
    if frame >= lm.shape[0]:
        raise InputError(f"edit of frame {frame} is outside the stream ({lm.shape[0]} frames)")
    idx = np.asarray(args["points"], int)
    xy = np.asarray(args["xy"], np.float32).reshape(-1, 2)
    row = lm[frame]
    row[idx] = xy
    lm[frame] = row
    code = STATUS[args.get("source", "corrected")]
    src = g["point_source"][frame]
    src[idx] = code
    g["point_source"][frame] = src
    g["status"][frame] = code


def apply_set_points_run(f: h5py.File, runs: list[dict[str, Any]]) -> None:
    """A run of set_points edits: per stream, the touched frames are read once, edited in order, written once."""
    streams: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for args in runs:
        streams.setdefault((args["take"], args["camera"]), []).append(args)
    for edits in streams.values():
        first = edits[0]
        g = f.get(stream_group(first["take"], first["camera"]))
        if g is None or "landmarks" not in g:
            n_frames = int(first.get("frames", first["frame"] + 1))
            g = ensure_stream(f, first["take"], first["camera"], n_frames, int(first["n_points"]))
        n = g["landmarks"].shape[0]
        frames = sorted({int(a["frame"]) for a in edits})
        if frames[-1] >= n:
            raise InputError(f"edit of frame {frames[-1]} is outside the stream ({n} frames)")
        row = {fr: i for i, fr in enumerate(frames)}
        lm, src, status = g["landmarks"][frames], g["point_source"][frames], g["status"][frames]
        for a in edits:
            i, idx, code = row[int(a["frame"])], np.asarray(a["points"], int), STATUS[a.get("source", "corrected")]
            lm[i, idx] = np.asarray(a["xy"], np.float32).reshape(-1, 2)
            src[i, idx] = code
            status[i] = code
        g["landmarks"][frames], g["point_source"][frames], g["status"][frames] = lm, src, status


def apply_set_status(f: h5py.File, args: dict[str, Any]) -> None:
    """Set the status of frames [start, stop) of a stream (e.g. occluded, excluded by hand)."""
    g = f[stream_group(args["take"], args["camera"])]
    st = g["status"][...]
    st[int(args["start"]):int(args["stop"])] = STATUS[args["status"]]
    g["status"][...] = st


def _annotation_group(f: h5py.File, camera: str, n_points: int) -> h5py.Group:
    """/annotations/<camera> with resizable `keys` ("take:frame") and `landmarks` (N x P x 2 px)."""
    g = f.require_group(f"annotations/{camera}")
    if "keys" not in g:
        g.create_dataset("keys", shape=(0,), maxshape=(None,), dtype=h5py.string_dtype())
        ds = g.create_dataset("landmarks", shape=(0, n_points, 2), maxshape=(None, n_points, 2), dtype=np.float32)
        ds.attrs["units"] = "px"
    return g


def annotation_key(take: str, frame: int) -> str:
    """The key of one annotated frame in /annotations/<camera>/keys."""
    return f"{take}:{int(frame)}"


def apply_add_annotation(f: h5py.File, args: dict[str, Any]) -> None:
    """Add (or replace) a hand-labelled training frame of a camera stream."""
    xy = np.asarray(args["xy"], np.float32).reshape(-1, 2)
    g = _annotation_group(f, args["camera"], xy.shape[0])
    keys = [k.decode() if isinstance(k, bytes) else k for k in g["keys"][...]]
    key = annotation_key(args["take"], args["frame"])
    kinds = _kinds(g, len(keys))
    if key in keys:
        g["landmarks"][keys.index(key)] = xy
        kinds[keys.index(key)] = args.get("kind", "manual")
        g.attrs["kinds"] = json.dumps(kinds)
        return
    n = len(keys)
    g["keys"].resize((n + 1,))
    g["landmarks"].resize((n + 1,) + g["landmarks"].shape[1:])
    g["keys"][n] = key
    g["landmarks"][n] = xy
    g.attrs["kinds"] = json.dumps(kinds + [args.get("kind", "manual")])


def _kinds(g: h5py.Group, n: int) -> list[str]:
    """Per-key annotation kinds (manual, auto, accepted, corrected) of an annotation group; manual if unset."""
    kinds = json.loads(g.attrs.get("kinds", "[]"))
    return (kinds + ["manual"] * n)[:n]


def apply_remove_annotation(f: h5py.File, args: dict[str, Any]) -> None:
    """Drop a frame from a camera stream's annotation set (no-op when absent)."""
    path = f"annotations/{args['camera']}"
    if path not in f:
        return
    g = f[path]
    keys = [k.decode() if isinstance(k, bytes) else k for k in g["keys"][...]]
    key = annotation_key(args["take"], args["frame"])
    if key not in keys:
        return
    keep = [i for i, k in enumerate(keys) if k != key]
    kinds = _kinds(g, len(keys))
    g.attrs["kinds"] = json.dumps([kinds[i] for i in keep])
    lm = g["landmarks"][...][keep]
    g["keys"].resize((len(keep),))
    g["landmarks"].resize((len(keep),) + lm.shape[1:])
    g["keys"][...] = [keys[i] for i in keep]
    g["landmarks"][...] = lm


def apply_set_exclusion(f: h5py.File, args: dict[str, Any]) -> None:
    """Mark frames [start, stop) of a take excluded (or clear exclusions overlapping it when excluded=False)."""
    g = f.require_group(f"takes/{args['take']}")
    spans = [tuple(s) for s in g["exclusions"][...].tolist()] if "exclusions" in g else []
    reasons = json.loads(g["exclusions"].attrs.get("reasons", "[]")) if "exclusions" in g else []
    start, stop = int(args["start"]), int(args["stop"])
    if args.get("excluded", True):
        spans.append((start, stop))
        reasons.append(args.get("reason", ""))
    else:
        kept = [(s, r) for s, r in zip(spans, reasons) if s[1] <= start or s[0] >= stop]
        spans, reasons = [s for s, _ in kept], [r for _, r in kept]
    if "exclusions" in g:
        del g["exclusions"]
    ds = g.create_dataset("exclusions", data=np.asarray(spans, np.int64).reshape(-1, 2))
    ds.attrs["units"] = "frames [start, stop)"
    ds.attrs["reasons"] = json.dumps(reasons)


def read_annotations(f: h5py.File, camera: str) -> tuple[list[str], np.ndarray]:
    """(keys "take:frame", landmarks N x P x 2) of a camera stream's annotation set (empty when none)."""
    path = f"annotations/{camera}"
    if path not in f or "keys" not in f[path]:
        return [], np.zeros((0, 0, 2), np.float32)
    g = f[path]
    keys = [k.decode() if isinstance(k, bytes) else k for k in g["keys"][...]]
    return keys, g["landmarks"][...]


def read_annotation_kinds(f: h5py.File, camera: str) -> list[str]:
    """The kind of each key of read_annotations (manual, auto, accepted or corrected; manual when unrecorded)."""
    path = f"annotations/{camera}"
    if path not in f or "keys" not in f[path]:
        return []
    return _kinds(f[path], len(f[path]["keys"]))


CALIB_EXCLUDED = "calibration_excluded"   # /calibration_excluded/<camera>: common frames left out of the solve


def apply_set_calibration_excluded(f: h5py.File, args: dict[str, Any]) -> None:
    """Set the whole list of one camera's calibration views left out by hand (common-clock frames)."""
    g = f.require_group(CALIB_EXCLUDED)
    if args["camera"] in g:
        del g[args["camera"]]
    ds = g.create_dataset(args["camera"], data=np.asarray(sorted({int(x) for x in args["frames"]}), np.int64))
    ds.attrs["units"] = "frames (common clock)"


def calibration_excluded(store: Any, configured: dict[str, list[int]] | None = None) -> dict[str, list[int]]:
    """{camera: frames} left out of the calibration: the journalled lists, over project.toml's (per camera)."""
    out = {c: sorted(int(x) for x in v) for c, v in (configured or {}).items()}
    for cam in store.keys(CALIB_EXCLUDED):
        out[cam] = [int(x) for x in store.array(f"{CALIB_EXCLUDED}/{cam}")]
    return {c: v for c, v in out.items() if v}


# the journal's edit kinds of this module (capture.journal.register_appliers lists them)
APPLIERS = {"set_points": apply_set_points, "set_status": apply_set_status, "add_annotation": apply_add_annotation,
            "remove_annotation": apply_remove_annotation, "set_exclusion": apply_set_exclusion,
            "set_calibration_excluded": apply_set_calibration_excluded}
BATCH_APPLIERS = {"set_points": apply_set_points_run}
