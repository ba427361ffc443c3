"""Calibrated cameras and stereo pairs in store.h5 (/calibration), with every past solve kept.

Layout (docs/store.md, "Calibration"): /calibration/<camera>/{K, dist, R, t} with attrs width, height,
rms_px, views_used; /calibration/<camera>/views/{name, rms_px, used, reason, corners} (per candidate view);
/calibration/pairs/<a>-<b>/{R, T, E, F} with attr rms_px. Each save also copies the solve into
/calibration/history/<id>/ so an earlier calibration stays readable; /calibration attr `current` names
the live one and takes reconstructed later record that id.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from typing import Any

import h5py
import numpy as np

from capture.store import Store, write_array
from geometry.camera import Camera
from geometry.errors import InputError

STAGE = "calibration"
RESERVED = ("pairs", "history")


@dataclass
class PairCalibration:
    """Stereo relation of cameras a -> b: x_b = R x_a + T (mm), essential E and fundamental F."""

    a: str
    b: str
    R: np.ndarray
    T: np.ndarray
    E: np.ndarray | None = None
    F: np.ndarray | None = None
    rms_px: float = float("nan")
    baseline_std_mm: float = float("nan")   # σ from the joint solve (NaN when unknown, e.g. imported)
    rotation_std_deg: float = float("nan")

    @property
    def key(self) -> str:
        """Group name 'a-b'."""
        return f"{self.a}-{self.b}"


@dataclass
class ViewRecord:
    """Per-camera candidate views: name, corners (V x N x 2 px, NaN when absent), used, reason, rms."""

    names: list[str]
    corners: np.ndarray
    used: np.ndarray
    reasons: list[str]
    rms_px: np.ndarray
    sharpness_px: np.ndarray = field(default_factory=lambda: np.zeros(0))
    frames: np.ndarray = field(default_factory=lambda: np.zeros(0, int))   # common frame index per view
    detect_reasons: list[str] = field(default_factory=list)                 # verdict of detection alone


STD_NAMES = ("fx", "fy", "cx", "cy", "skew", "k1", "k2", "p1", "p2", "k3")
STD_UNITS = "px (fx fy cx cy skew), 1 (k1 k2 p1 p2 k3); NaN where held fixed"


def save_cameras(f: h5py.File, cameras: dict[str, Camera], pairs: dict[str, PairCalibration] | None = None,
                 *, rms_px: dict[str, float] | None = None, views_used: dict[str, int] | None = None,
                 views: dict[str, ViewRecord] | None = None, provenance: dict[str, Any] | None = None,
                 std: dict[str, dict[str, float]] | None = None, warnings: list[str] | None = None) -> str:
    """Write a calibration into an open writable store (inside Store.transaction); returns its id.

    `std` holds per camera the σ of each estimated intrinsic, `warnings` what the solve could not pin down.
    """
    root = f.require_group("calibration")
    history = root.require_group("history")
    cal_id = f"{len(history):03d}"
    params = provenance or {}
    for target in (root, history.create_group(cal_id)):
        for key in list(target.keys()):
            if key not in RESERVED:
                del target[key]
        if "pairs" in target:
            del target["pairs"]
        for name, cam in cameras.items():
            _write_camera(target, name, cam, (rms_px or {}).get(name, float("nan")),
                          (views_used or {}).get(name, 0), params)
            if views and name in views:
                _write_views(target, name, views[name], params)
            if std and name in std:
                vec = np.array([std[name].get(k, np.nan) for k in STD_NAMES], float)
                write_array(target, f"{name}/std", vec, units=STD_UNITS, stage=STAGE, parameters=params)
        for pair in (pairs or {}).values():
            _write_pair(target, pair, params)
        target.attrs["warnings"] = json.dumps(list(warnings or []))
    root.attrs["current"] = cal_id
    history[cal_id].attrs["created"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    history[cal_id].attrs["provenance"] = json.dumps(params, default=str)
    return cal_id


def _write_camera(g: h5py.Group, name: str, cam: Camera, rms: float, used: int, params: dict) -> None:
    """One camera's K, dist, R, t with attributes."""
    kw = {"stage": STAGE, "parameters": params}
    write_array(g, f"{name}/K", cam.K, units="px", **kw)
    write_array(g, f"{name}/dist", cam.dist, units="1 (k1 k2 p1 p2 k3)", **kw)
    write_array(g, f"{name}/R", cam.R, units="1 (world to camera)", **kw)
    write_array(g, f"{name}/t", cam.t, units="mm", **kw)
    grp = g[name]
    grp.attrs.update({"width": int(cam.width), "height": int(cam.height), "rms_px": float(rms),
                      "views_used": int(used)})


def _write_views(g: h5py.Group, name: str, v: ViewRecord, params: dict) -> None:
    """Per-view detections and verdicts of one camera."""
    kw = {"stage": STAGE, "parameters": params}
    base = f"{name}/views"
    str_t = h5py.string_dtype()
    write_array(g, f"{base}/name", np.array(v.names, dtype=object).astype(str_t), units="", **kw)
    write_array(g, f"{base}/corners", np.asarray(v.corners, np.float32), units="px", **kw)
    write_array(g, f"{base}/used", np.asarray(v.used, bool), units="", **kw)
    write_array(g, f"{base}/reason", np.array(v.reasons, dtype=object).astype(str_t), units="", **kw)
    write_array(g, f"{base}/rms_px", np.asarray(v.rms_px, float), units="px", **kw)
    if len(v.sharpness_px):
        write_array(g, f"{base}/sharpness_px", np.asarray(v.sharpness_px, float), units="px", **kw)
    if len(v.frames):
        write_array(g, f"{base}/frame", np.asarray(v.frames, np.int64), units="frames", **kw)
    if v.detect_reasons:
        write_array(g, f"{base}/detect_reason", np.array(v.detect_reasons, dtype=object).astype(str_t),
                    units="", **kw)


def _write_pair(g: h5py.Group, p: PairCalibration, params: dict) -> None:
    """One stereo pair's R, T, E, F."""
    kw = {"stage": STAGE, "parameters": params}
    base = f"pairs/{p.key}"
    write_array(g, f"{base}/R", p.R, units="1 (a to b)", **kw)
    write_array(g, f"{base}/T", p.T, units="mm", **kw)
    if p.E is not None:
        write_array(g, f"{base}/E", p.E, units="mm", **kw)
    if p.F is not None:
        write_array(g, f"{base}/F", p.F, units="1/px", **kw)
    g[base].attrs.update({"rms_px": float(p.rms_px), "baseline_std_mm": float(p.baseline_std_mm),
                          "rotation_std_deg": float(p.rotation_std_deg)})


def current_id(store: Store) -> str | None:
    """Id of the live calibration (None when the project was never calibrated)."""
    with store.read() as f:
        if "calibration" not in f or "current" not in f["calibration"].attrs:
            return None
        v = f["calibration"].attrs["current"]
        return v.decode() if isinstance(v, bytes) else str(v)


def calibration_ids(store: Store) -> list[str]:
    """Ids of every calibration saved in the store, oldest first."""
    with store.read() as f:
        return sorted(f["calibration/history"].keys()) if "calibration/history" in f else []


def _group(f: h5py.File, calibration_id: str | None, path: str) -> h5py.Group:
    """The live /calibration group or a historical one."""
    if "calibration" not in f:
        raise InputError("the project has no calibration", path=path, hint="run `headpose calibrate PROJECT`")
    if calibration_id is None:
        return f["calibration"]
    key = f"calibration/history/{calibration_id}"
    if key not in f:
        raise InputError(f"no calibration with id {calibration_id!r}", path=path)
    return f[key]


def camera_names(g: h5py.Group) -> list[str]:
    """Camera group names under a calibration group."""
    return sorted(k for k in g.keys() if k not in RESERVED and isinstance(g[k], h5py.Group) and "K" in g[k])


def load_cameras(store: Store, calibration_id: str | None = None) -> dict[str, Camera]:
    """The calibrated cameras {name: Camera}; InputError when the project was never calibrated."""
    with store.read() as f:
        g = _group(f, calibration_id, str(store.path))
        names = camera_names(g)
        if not names:
            raise InputError("the project has no calibration", path=store.path,
                             hint="run `headpose calibrate PROJECT`")
        return {n: Camera(name=n, K=g[n]["K"][()], dist=g[n]["dist"][()], R=g[n]["R"][()], t=g[n]["t"][()],
                          width=int(g[n].attrs.get("width", 0)), height=int(g[n].attrs.get("height", 0)))
                for n in names}


def load_pairs(store: Store, calibration_id: str | None = None) -> dict[str, PairCalibration]:
    """The stereo pairs {'a-b': PairCalibration} (empty when none were solved)."""
    with store.read() as f:
        g = _group(f, calibration_id, str(store.path))
        out = {}
        for key in sorted(g["pairs"].keys()) if "pairs" in g else []:
            p = g["pairs"][key]
            a, b = key.split("-", 1)
            out[key] = PairCalibration(a, b, p["R"][()], p["T"][()], p["E"][()] if "E" in p else None,
                                       p["F"][()] if "F" in p else None, float(p.attrs.get("rms_px", np.nan)),
                                       float(p.attrs.get("baseline_std_mm", np.nan)),
                                       float(p.attrs.get("rotation_std_deg", np.nan)))
        return out


def load_uncertainty(store: Store, calibration_id: str | None = None,
                     ) -> tuple[dict[str, dict[str, float]], list[str]]:
    """Per camera the σ of each estimated intrinsic ({} when not stored), and the solve's warnings."""
    with store.read() as f:
        g = _group(f, calibration_id, str(store.path))
        std = {}
        for n in camera_names(g):
            if "std" in g[n]:
                std[n] = {k: float(v) for k, v in zip(STD_NAMES, g[n]["std"][()]) if np.isfinite(v)}
        return std, json.loads(g.attrs.get("warnings", "[]"))


def load_views(store: Store, camera: str, calibration_id: str | None = None) -> ViewRecord | None:
    """Per-view detections and verdicts of one camera (None when not stored)."""
    with store.read() as f:
        g = _group(f, calibration_id, str(store.path))
        if f"{camera}/views" not in g:
            return None
        v = g[f"{camera}/views"]
        sharp = v["sharpness_px"][()] if "sharpness_px" in v else np.zeros(0)
        frames = v["frame"][()] if "frame" in v else np.zeros(0, int)
        det = _strings(v["detect_reason"][()]) if "detect_reason" in v else []
        return ViewRecord(_strings(v["name"][()]), v["corners"][()], v["used"][()], _strings(v["reason"][()]),
                          v["rms_px"][()], sharp, frames, det)


def _strings(a: np.ndarray) -> list[str]:
    """HDF5 string array -> list of str."""
    return [s.decode() if isinstance(s, bytes) else str(s) for s in a]


def camera_stats(store: Store, calibration_id: str | None = None) -> dict[str, dict[str, float]]:
    """Per camera rms_px and views_used attributes."""
    with store.read() as f:
        g = _group(f, calibration_id, str(store.path))
        return {n: {"rms_px": float(g[n].attrs.get("rms_px", np.nan)),
                    "views_used": int(g[n].attrs.get("views_used", 0))} for n in camera_names(g)}
