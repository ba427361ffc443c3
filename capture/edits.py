"""Manual edits that go through the journal, and how each is applied to the store.

Landmarks live at /takes/<take>/<camera>/landmarks (frames x points x 2, px, NaN where absent),
per-frame status at .../status (uint8, capture.store.STATUS) and per-point provenance at
.../point_source (frames x points, uint8, same codes).
"""

from __future__ import annotations

from typing import Any

import h5py
import numpy as np

from capture.journal import applier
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


@applier("set_points")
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


@applier("set_status")
def apply_set_status(f: h5py.File, args: dict[str, Any]) -> None:
    """Set the status of frames [start, stop) of a stream (e.g. occluded, excluded by hand)."""
    g = f[stream_group(args["take"], args["camera"])]
    st = g["status"][...]
    st[int(args["start"]):int(args["stop"])] = STATUS[args["status"]]
    g["status"][...] = st
