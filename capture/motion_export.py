"""Exports of reconstructed motion for other tools: pose and points as CSV, head pose as BVH, points as C3D.

BVH: one root joint "Head" with six channels at the rig's frame rate (any table rate): Xposition Yposition
Zposition (mm) then Zrotation Yrotation Xrotation (deg). BVH composes rotation channels in the order listed,
R = Rz·Ry·Rx, which is exactly our convention (geometry.rotations). Frames without a pose hold the previous
pose (BVH has no gaps) and are flagged in the CSV's `valid` column. C3D (via the `c3d` package) carries the
3D points, with residual -1 marking missing points, as the format defines.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from geometry.errors import InputError

POSE_COLUMNS = ("frame", "time_s", "nod_deg", "yaw_deg", "roll_deg", "tx_mm", "ty_mm", "tz_mm", "valid")


def write_pose_csv(path: str | Path, pose6: np.ndarray, fps: float) -> Path:
    """pose (T, 6) -> CSV with frame, time, nod, yaw, roll (deg), tx, ty, tz (mm), valid (0/1)."""
    path = Path(path)
    pose6 = np.asarray(pose6, float)
    valid = np.isfinite(pose6).all(1)
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(POSE_COLUMNS)
        for i, row in enumerate(pose6):
            w.writerow([i, f"{i / fps:.6f}", *(f"{v:.6f}" if np.isfinite(v) else "" for v in row), int(valid[i])])
    return path


def write_points_csv(path: str | Path, points: np.ndarray, fps: float) -> Path:
    """points (T, M, 3) mm -> CSV: frame, time_s, then p<i>_x, p<i>_y, p<i>_z (empty when missing)."""
    path = Path(path)
    T, M, _ = points.shape
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["frame", "time_s"] + [f"p{i}_{a}" for i in range(M) for a in "xyz"])
        for f, shape in enumerate(np.asarray(points, float).reshape(T, -1)):
            w.writerow([f, f"{f / fps:.6f}", *(f"{v:.4f}" if np.isfinite(v) else "" for v in shape)])
    return path


def read_pose_csv(path: str | Path) -> np.ndarray:
    """Inverse of write_pose_csv: (T, 6) with NaN where the file has an empty cell."""
    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    return np.array([[float(r[c]) if r[c] else np.nan for c in POSE_COLUMNS[2:8]] for r in rows])


def bvh_text(pose6: np.ndarray, fps: float, offset_mm: Iterable[float] = (0.0, 0.0, 0.0)) -> str:
    """A BVH document with one 'Head' joint: translation (mm) and Z, Y, X rotation (deg) channels per frame."""
    pose6 = np.asarray(pose6, float)
    filled = pose6.copy()
    last = np.zeros(6)
    for i in range(len(filled)):  # BVH has no gaps: hold the last pose through frames without one
        if np.isfinite(filled[i]).all():
            last = filled[i]
        else:
            filled[i] = last
    ox, oy, oz = offset_mm
    lines = ["HIERARCHY", "ROOT Head", "{", f"  OFFSET {ox:.4f} {oy:.4f} {oz:.4f}",
             "  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation",
             "  End Site", "  {", "    OFFSET 0.0 -100.0 0.0", "  }", "}",
             "MOTION", f"Frames: {len(filled)}", f"Frame Time: {1.0 / fps:.8f}"]
    for nod, yaw, roll, tx, ty, tz in filled:
        lines.append(f"{tx:.4f} {ty:.4f} {tz:.4f} {roll:.6f} {yaw:.6f} {nod:.6f}")
    return "\n".join(lines) + "\n"


def write_bvh(path: str | Path, pose6: np.ndarray, fps: float) -> Path:
    """Write bvh_text to `path`."""
    path = Path(path)
    path.write_text(bvh_text(pose6, fps), encoding="utf-8")
    return path


def read_bvh_motion(path: str | Path) -> tuple[np.ndarray, float]:
    """The MOTION block of a one-joint BVH written here, back as pose (T, 6) and fps."""
    text = Path(path).read_text(encoding="utf-8").splitlines()
    i = text.index("MOTION")
    dt = float(text[i + 2].split(":")[1])
    vals = np.array([[float(v) for v in line.split()] for line in text[i + 3:] if line.strip()])
    vals = vals.reshape(-1, 6)
    return np.column_stack([vals[:, 5], vals[:, 4], vals[:, 3], vals[:, :3]]), 1.0 / dt


def write_c3d(path: str | Path, points: np.ndarray, fps: float, labels: list[str] | None = None) -> Path:
    """3D points (T, M, 3) mm -> C3D with float storage; missing points get residual -1."""
    try:
        import c3d
    except ImportError:
        raise InputError("C3D export needs the 'c3d' package", hint="pip install c3d") from None
    path = Path(path)
    T, M, _ = points.shape
    w = c3d.Writer(point_rate=float(fps), point_units="mm  ")
    frames = []
    for shape in np.asarray(points, float):
        block = np.zeros((M, 5), np.float32)
        ok = np.isfinite(shape).all(1)
        block[ok, :3] = shape[ok]
        block[~ok, 3] = -1.0
        frames.append((block, np.zeros((0, 0), np.float32)))
    w.add_frames(frames)
    w.set_point_labels(labels or [f"p{i}" for i in range(M)])
    with open(path, "wb") as fh:
        w.write(fh)
    return path


def export_project(project, formats: Iterable[str], takes: list[str] | None = None) -> list[Path]:
    """Write exports/<take>_<subject>_{pose.csv, points.csv, pose.bvh, points.c3d} from the store."""
    fps = float(project.config.rig.frame_rate)
    from capture.outputs import inside

    out_dir = Path(project.root) / "exports"
    out_dir.mkdir(exist_ok=True)
    out_dir = inside(project.root, "exports", "the exports folder")  # a symlink leading out is refused
    written = []
    for take in takes or list(project.config.takes):
        for s in [s.name for s in project.config.rig.subjects]:
            pose = project.store.array(f"/takes/{take}/{s}/pose")
            pts = project.store.array(f"/takes/{take}/{s}/shape3d")
            if pose is None or pts is None:
                raise InputError(f"take {take}, subject {s} is not reconstructed", path=project.store.path,
                                 hint="run `headpose reconstruct PROJECT` first")
            base = out_dir / f"{take}_{s}"
            for fmt in formats:
                if fmt == "csv":
                    written += [write_pose_csv(f"{base}_pose.csv", pose, fps),
                                write_points_csv(f"{base}_points.csv", pts, fps)]
                elif fmt == "bvh":
                    written.append(write_bvh(f"{base}_pose.bvh", pose, fps))
                elif fmt == "c3d":
                    written.append(write_c3d(f"{base}_points.c3d", pts, fps))
                else:
                    raise InputError(f"unknown export format {fmt!r}", hint="use csv, bvh or c3d")
    return written
