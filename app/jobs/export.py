"""Export one tracked stream's 2D landmarks: per take-clock frame the points (T x M x 2 px, NaN where no
shape, M the project markup's point count), the status name and the fit error; .npz for code (with the markup's
name and point names), .csv (one row per frame) for spreadsheets."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

import numpy as np

from capture.store import STATUS_NAMES
from geometry.errors import InputError

FORMATS = (".npz", ".csv")


def stream_arrays(project, take: str, camera: str) -> dict[str, np.ndarray]:
    """A stream's landmarks (T, M, 2) px, status names (T,), fit error (T,) and frame times (T,) s."""
    tk = project.take(take)
    if camera not in tk.cameras:
        raise InputError(f"take {take} has no camera {camera!r}", hint=f"cameras are {sorted(tk.cameras)}")
    project.checkpoint()
    g = f"takes/{take}/{camera}"
    lm = project.store.array(f"{g}/landmarks")
    if lm is None:
        raise InputError(f"{take}/{camera} has no landmarks yet", hint="track it first (headpose track)")
    n = len(lm)
    st = project.store.array(f"{g}/status")
    fe = project.store.array(f"{g}/fit_error")
    codes = np.zeros(n, np.uint8) if st is None else np.asarray(st)
    return {"frame": np.arange(n), "time_s": np.arange(n) / float(project.config.rig.frame_rate),
            "landmarks_px": np.asarray(lm, np.float64),
            "status": np.array([STATUS_NAMES.get(int(c), "none") for c in codes]),
            "fit_error": np.full(n, np.nan) if fe is None else np.asarray(fe, np.float64)}


def export_landmarks(project, take: str, camera: str, out: str, force: bool = False) -> dict[str, Any]:
    """Write a stream's landmarks to FILE.npz or FILE.csv (refusing to overwrite unless `force`); a summary."""
    path = Path(out)
    if path.suffix.lower() not in FORMATS:
        raise InputError(f"unknown export format {path.suffix or '(none)'!r}", path=path,
                         hint="name the file .npz (for code) or .csv (for spreadsheets)")
    if path.exists() and not force:
        raise InputError("the export file exists", path=path, hint="pass --force to overwrite it")
    arrays = stream_arrays(project, take, camera)
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".npz":
        np.savez_compressed(path, **arrays, **_markup_arrays(project, arrays["landmarks_px"].shape[1]),
                            fps=float(project.config.rig.frame_rate))
    else:
        _write_csv(path, arrays)
    counts = {k: int(v) for k, v in zip(*np.unique(arrays["status"], return_counts=True))}
    return {"out": str(path), "take": take, "camera": camera, "frames": len(arrays["frame"]),
            "points": int(arrays["landmarks_px"].shape[1]), "status_counts": counts}


def _markup_arrays(project, n_points: int) -> dict[str, np.ndarray]:
    """The markup's name and (when it names them) point names, so an export says what each point is."""
    from tracking.markup import markup_for

    m = markup_for(project, n_points)
    return {"markup": np.array(m.name), **({"point_names": np.array(m.point_names)} if m.point_names else {})}


def _write_csv(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """One row per frame: frame, time_s, status, fit_error, x0, y0, x1, y1, ... (empty cells where NaN)."""
    lm = arrays["landmarks_px"]
    header = ["frame", "time_s", "status", "fit_error"] + [f"{a}{i}" for i in range(lm.shape[1]) for a in "xy"]
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for i in range(len(lm)):
            vals = [arrays["fit_error"][i], *lm[i].ravel()]
            w.writerow([int(arrays["frame"][i]), f"{arrays['time_s'][i]:.6f}", arrays["status"][i],
                        *("" if not np.isfinite(v) else f"{v:.3f}" for v in vals)])
