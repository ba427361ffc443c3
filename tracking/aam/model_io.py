"""Save and load AAMs as HDF5 (no pickle): arrays as datasets, settings and provenance as JSON attributes.

Only the learnt quantities are stored (mean shape, shape modes and variances, triangles, per-level mean
appearance images and modes); the fitting precomputations are rebuilt on load, so a file cannot smuggle in
inconsistent matrices. A file from a newer format version, or not an AAM at all, is refused clearly.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import h5py
import numpy as np

from capture.store import new_h5
from geometry.errors import InputError
from tracking.aam.model import AAM, CascadeStage, LevelAppearance, StartCorrection
from tracking.markup import Markup

FORMAT = "headpose-aam"
FORMAT_VERSION = 2  # 2: learnt cascade stages (version 1 files load without them)


def save(model: AAM, path: str | os.PathLike) -> Path:
    """Write `model` to an HDF5 file atomically (temp file + rename)."""
    path = Path(path)
    with new_h5(path) as f:
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        f.attrs["markup"] = json.dumps(model.markup.to_dict())
        f.attrs["features"] = model.features
        f.attrs["ref_width_px"] = model.ref_width_px
        f.attrs["canvas_hw"] = np.asarray(model.canvas_hw, np.int64)
        f.attrs["parameters"] = json.dumps(model.parameters)
        f.attrs["provenance"] = json.dumps(model.provenance)
        f.attrs["error_stats"] = json.dumps(model.error_stats)
        f.create_dataset("triangles", data=model.triangles)
        f.create_dataset("mean_shape", data=model.mean_shape).attrs["units"] = "level-0 canvas px"
        f.create_dataset("shape_modes", data=model.shape_modes)
        f.create_dataset("shape_var", data=model.shape_var).attrs["units"] = "px^2"
        f.create_dataset("box_to_shape", data=model.box_to_shape)
        for i, lv in enumerate(model.levels):
            g = f.create_group(f"levels/{i}")
            g.create_dataset("mean_image", data=lv.mean_image, compression="gzip")
            g.create_dataset("modes", data=lv.modes, compression="gzip")
            g.create_dataset("variances", data=lv.variances)
        for i, st in enumerate(model.cascade):
            g = f.create_group(f"cascade/{i}")
            g.attrs["level"] = st.level
            g.create_dataset("R", data=st.R)
            g.create_dataset("bias", data=st.bias)
        if model.start_correction is not None:  # optional: files without it load as before
            c = model.start_correction
            g = f.create_group("start_correction")
            g.attrs["faces"], g.attrs["source"] = int(c.faces), c.source
            g.create_dataset("canvas_px", data=c.canvas_px).attrs["units"] = "level-0 canvas px"
    return path


def load(path: str | os.PathLike) -> AAM:
    """Read an AAM written by `save` (refuses other files with a clear message)."""
    path = Path(path)
    if not path.exists():
        raise InputError("model file not found", path=path, hint="build one with `headpose aam build`")
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise InputError("not an AAM model file", path=path, hint="build one with `headpose aam build`")
            version = int(f.attrs.get("format_version", 0))
            if version > FORMAT_VERSION:
                raise InputError(f"written by a newer version (model format {version})", path=path,
                                 hint="upgrade headpose-workstation")
            n_levels = len(f["levels"])
            levels = [LevelAppearance(f[f"levels/{i}/mean_image"][()], f[f"levels/{i}/modes"][()],
                                      f[f"levels/{i}/variances"][()]) for i in range(n_levels)]
            return AAM(markup=Markup.from_dict(json.loads(f.attrs["markup"])),
                       triangles=f["triangles"][()], mean_shape=f["mean_shape"][()],
                       shape_modes=f["shape_modes"][()], shape_var=f["shape_var"][()],
                       canvas_hw=tuple(int(v) for v in f.attrs["canvas_hw"]), levels=levels,
                       features=str(f.attrs["features"]), ref_width_px=float(f.attrs["ref_width_px"]),
                       box_to_shape=f["box_to_shape"][()],
                       error_stats=json.loads(f.attrs.get("error_stats", "{}")),
                       provenance=json.loads(f.attrs.get("provenance", "{}")),
                       parameters=json.loads(f.attrs.get("parameters", "{}")),
                       cascade=_cascade(f, levels, path),
                       start_correction=_start_correction(f, len(f["mean_shape"]), path))
    except OSError as e:
        raise InputError(f"model file is damaged or not HDF5 ({e})", path=path) from None
    except KeyError as e:
        raise InputError(f"model file lacks {e}", path=path, hint="rebuild the model") from None


def _cascade(f: h5py.File, levels: list[LevelAppearance], path: Path) -> list[CascadeStage]:
    """The stored cascade stages, each checked against its level's size (a mismatch is refused)."""
    stages = []
    for i in range(len(f["cascade"]) if "cascade" in f else 0):
        g = f[f"cascade/{i}"]
        lv, R, bias = int(g.attrs["level"]), g["R"][()], g["bias"][()]
        if not 0 <= lv < len(levels) or R.ndim != 2 or R.shape[0] != len(bias):
            raise InputError(f"model file has an inconsistent cascade stage {i}", path=path, hint="rebuild the model")
        stages.append(CascadeStage(lv, R.astype(np.float32), bias.astype(np.float32)))
    return stages


def _start_correction(f: h5py.File, n_points: int, path: Path) -> StartCorrection | None:
    """The stored start correction, if any, checked against the point count (a mismatch is refused)."""
    if "start_correction" not in f:
        return None
    g = f["start_correction"]
    canvas_px = g["canvas_px"][()].astype(float)
    if canvas_px.shape != (n_points, 2) or not np.isfinite(canvas_px).all():
        raise InputError("model file has an inconsistent start correction", path=path, hint="rebuild the model")
    return StartCorrection(canvas_px, int(g.attrs.get("faces", 0)), str(g.attrs.get("source", "")))
