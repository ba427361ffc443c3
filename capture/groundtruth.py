"""Ground truth of a synthetic project (<project>/groundtruth/groundtruth.h5): reading it.

`load(root)` gives a GroundTruth with nested dicts: per take and camera (landmarks2d, visible, occluded,
in_frame, recorded), per take and subject (shape3d_world, shape3d_head, pose, deformation, ...), per
subject (reference_shape, seat), cameras, utterances and phones. The scorers against it live in app/demo
(the only place, with the tests, that scores against the truth). Layout: docs/store.md, "Demo rig".
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from geometry.camera import Camera
from geometry.errors import InputError

GT_FILE = Path("groundtruth") / "groundtruth.h5"
AXES = ("nod", "yaw", "roll", "tx", "ty", "tz")


@dataclass
class GroundTruth:
    """Everything the generator knows about a synthetic project (see module doc)."""

    root: Path
    attrs: dict[str, Any]
    cameras: dict[str, Camera]
    seats: dict[str, tuple[np.ndarray, np.ndarray]]
    reference_shape: dict[str, np.ndarray]
    takes: list[str]
    frames: dict[str, int]
    landmarks2d: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    visible: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    occluded: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    in_frame: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    recorded: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    offsets: dict[str, dict[str, int]] = field(default_factory=dict)
    shape3d_world: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    shape3d_head: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    pose: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    deformation: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    deform_params: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    f0_hz: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    energy: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    backchannels: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    audio: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    phones: dict[str, dict[str, list[tuple[float, float, str]]]] = field(default_factory=dict)
    words: dict[str, dict[str, list[tuple[float, float, str]]]] = field(default_factory=dict)
    utterances: list[dict[str, Any]] = field(default_factory=list)
    calibration: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)

    @property
    def subjects(self) -> list[str]:
        """Subject names."""
        return sorted(self.reference_shape)


def _intervals(ds: h5py.Dataset) -> list[tuple[float, float, str]]:
    """Decode an interval list stored as JSON text."""
    raw = ds[()]
    return [tuple(x) for x in json.loads(raw.decode() if isinstance(raw, bytes) else raw)]


def load(project_root: str | os.PathLike) -> GroundTruth:
    """Read <project_root>/groundtruth/groundtruth.h5 (InputError when the project has none)."""
    from capture.utterances import read_group

    root = Path(project_root)
    path = root / GT_FILE
    if not path.exists():
        raise InputError("this project has no ground truth (only generated demo projects do)", path=path,
                         hint="make one with `headpose demo`")
    with h5py.File(path, "r") as f:
        cams = {}
        for name, g in f["cameras"].items():
            cams[name] = Camera(name, g["K"][()], g["dist"][()], g["R"][()], g["t"][()],
                                int(g.attrs["width"]), int(g.attrs["height"]))
        seats = {s: (g["R"][()], g["t"][()]) for s, g in f["seats"].items()}
        ref = {s: g["reference_shape"][()] for s, g in f["subjects"].items()}
        takes = sorted(f["takes"])
        gt = GroundTruth(root, {k: _plain(v) for k, v in f.attrs.items()}, cams, seats, ref, takes,
                         {t: int(f["takes"][t].attrs["frames"]) for t in takes})
        per_cam = ("landmarks2d", "visible", "occluded", "in_frame", "recorded")
        per_subj = ("shape3d_world", "shape3d_head", "pose", "deformation", "deform_params", "f0_hz", "energy",
                    "backchannels", "audio")
        for t in takes:
            gtake = f["takes"][t]
            for k in per_cam + per_subj + ("phones", "words"):
                getattr(gt, k)[t] = {}
            gt.offsets[t] = {}
            for name, g in gtake.items():
                if name in cams:
                    for k in per_cam:
                        getattr(gt, k)[t][name] = g[k][()]
                    gt.offsets[t][name] = int(g.attrs["offset_frames"])
                elif name in ref:
                    for k in per_subj:
                        getattr(gt, k)[t][name] = g[k][()]
                    gt.phones[t][name] = _intervals(g["phones"])
                    gt.words[t][name] = _intervals(g["words"])
        gt.utterances = read_group(f["utterances"]) if "utterances" in f else []
        if "calibration" in f:
            gt.calibration = {k: {n: d[()] for n, d in g.items()} for k, g in f["calibration"].items()}
    return gt


def _plain(v: Any) -> Any:
    """HDF5 attribute -> Python value."""
    if isinstance(v, bytes):
        return v.decode()
    return v.item() if isinstance(v, np.generic) else v
