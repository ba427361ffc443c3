"""Render an external motion source (.npz) through the synthetic rig as one take ("M01").

The file holds `shapes` (T x M x 3 mm, head frame: x to the subject's left, y down, z into the head),
`rotation` (T x 3 deg: nod, yaw, roll), `translation` (T x 3 mm), `audio` (16 kHz mono) and optionally
`triangles` (K x 3) and the markup's data: `point_names` (M strings), `mirror_pairs` (P x 2),
`stable_points` (k,), `group_names` (G strings) with `group_ranges` (G x 2, [start, stop)), all written to the
project's markup.toml (capture.markup_io), and optionally `utterances` (U x 2 s: one speaker row each; else one
row spans the take). Subject A moves as the file says and speaks its audio; subject B listens, nodding by the
back-channel rule on the pitch estimated from that audio. Any point count M works.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay

from capture.synthetic import motion, speech
from capture.synthetic.face import DEFORM_NAMES, TEXTURE_PX, Face, skin_texture
from capture.synthetic.session import TakeTruth, _place, _row, camera_truth
from geometry.errors import InputError

NAME = "M01"


def load_motion(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Validated arrays of a motion .npz (InputError naming the file and what is wrong)."""
    path = Path(path)
    if not path.exists():
        raise InputError("motion file not found", path=path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: np.asarray(z[k]) for k in z.files}
    except (OSError, ValueError) as e:
        raise InputError(f"not a readable .npz motion file ({e})", path=path,
                         hint="save it with numpy.savez(shapes=, rotation=, translation=, audio=)") from None
    missing = [k for k in ("shapes", "rotation", "translation", "audio") if k not in data]
    if missing:
        raise InputError(f"motion file lacks {missing}", path=path,
                         hint="it needs shapes (T x M x 3 mm), rotation (T x 3 deg), translation (T x 3 mm), "
                              "audio (16 kHz)")
    s, r, t = data["shapes"].astype(float), data["rotation"].astype(float), data["translation"].astype(float)
    if s.ndim != 3 or s.shape[2] != 3 or s.shape[1] < 3 or r.shape != (len(s), 3) or t.shape != (len(s), 3):
        raise InputError(f"motion arrays disagree: shapes {s.shape}, rotation {r.shape}, translation {t.shape}",
                         path=path, hint="shapes must be T x M x 3 and rotation/translation T x 3 for the same T")
    if not (np.isfinite(s).all() and np.isfinite(r).all() and np.isfinite(t).all()):
        raise InputError("motion arrays contain NaN or infinite values", path=path)
    data.update(shapes=s, rotation=r, translation=t, audio=np.asarray(data["audio"], np.float32).ravel())
    if "triangles" in data:
        tri = np.asarray(data["triangles"])
        if tri.ndim != 2 or tri.shape[1] != 3 or tri.min() < 0 or tri.max() >= s.shape[1]:
            raise InputError(f"triangles {tri.shape} do not index the {s.shape[1]} points", path=path)
    if "utterances" in data:
        u = np.asarray(data["utterances"], float)
        if u.ndim != 2 or u.shape[1] != 2 or len(u) == 0 or (u[:, 0] < 0).any() or (u[:, 1] <= u[:, 0]).any():
            raise InputError(f"utterances {u.shape} are not rows of [start, end) seconds", path=path)
        data["utterances"] = u
    for key in ("mirror_pairs", "stable_points"):
        if key in data and (data[key].size and (data[key].min() < 0 or data[key].max() >= s.shape[1])):
            raise InputError(f"{key} do not index the {s.shape[1]} points", path=path)
    return data


def markup_from_motion(data: dict[str, np.ndarray]) -> dict | None:
    """The markup.toml dictionary a motion file declares (None for 68 points without names: iBUG 68)."""
    n = int(data["shapes"].shape[1])
    keys = ("point_names", "mirror_pairs", "stable_points", "triangles")
    if n == 68 and "point_names" not in data:
        return None
    out: dict = {"name": f"motion{n}", "n_points": n}
    out.update({k: data[k].tolist() for k in keys if k in data})
    if "group_names" in data and "group_ranges" in data:
        out["groups"] = {str(g): [int(a), int(b)] for g, (a, b) in
                         zip(data["group_names"].tolist(), data["group_ranges"].tolist(), strict=True)}
    return out


def face_from_shapes(subject: str, shapes: np.ndarray, triangles: np.ndarray | None, like: Face,
                     rng: np.random.Generator) -> Face:
    """A renderable face whose vertices (and landmarks) are the external points' mean shape."""
    mean = shapes.mean(0)
    tri = triangles if triangles is not None else Delaunay(mean[:, :2]).simplices
    lo, hi = mean[:, :2].min(0) - 8, mean[:, :2].max(0) + 8
    tc = (mean[:, :2] - lo) / (hi - lo).max() * (TEXTURE_PX - 1)
    basis = np.zeros((len(DEFORM_NAMES), len(mean), 3))
    return Face(subject, mean, np.asarray(tri, np.int32), tc, skin_texture(np.array(like.skin_bgr, float), rng),
                basis, like.dot_bgr, like.hair_bgr, like.skin_bgr, n_landmarks=len(mean))


def external_take(path: str | os.PathLike, faces: dict[str, Face], cams: dict, cam_subject: dict, seats: dict,
                  fps: float, rng: np.random.Generator) -> TakeTruth:
    """The truth of take M01 (also replaces faces['A'] by the external point model)."""
    data = load_motion(path)
    shapes = data["shapes"]
    T = len(shapes)
    faces["A"] = face_from_shapes("A", shapes, data.get("triangles"), faces["A"], rng)
    n_samples = int(np.ceil(T / fps * speech.RATE_HZ))
    audio = np.zeros(n_samples, np.float32)
    m = min(n_samples, len(data["audio"]))
    audio[:m] = data["audio"][:m]
    dur = T / fps
    spans = [(a, min(b, dur)) for a, b in data["utterances"].tolist() if a < dur] if "utterances" in data else []
    spans = spans or [(0.0, dur)]
    rows = [_row(f"{NAME}-u{k + 1:02d}", NAME, "A", "speaker", "A", float(a), float(b), "", f"X-01-{k + 1:04d}", fps)
            for k, (a, b) in enumerate(spans)]
    take = TakeTruth(NAME, 0, T, rows)
    f0 = speech.estimate_f0(audio, T, fps)
    energy = speech.frame_energy(audio, T, fps)
    pose_a = np.concatenate([data["rotation"], data["translation"]], 1)
    zeros = np.zeros(T)
    st_a = _place(faces["A"], *seats["A"], pose_a, np.zeros((T, len(DEFORM_NAMES))), shapes, zeros, [], f0,
                  energy, (audio, None, [(0.0, dur, "sil")], []), None, fps)
    speaking = np.ones(T, bool)
    still = np.zeros(T, bool)
    pose_b, bc = motion.head_pose(rng, fps, "B", np.zeros(T, bool), speaking, np.zeros(T), np.zeros(T), f0,
                                  speaking, still, zeros)
    tracks = {k: zeros for k in ("jaw_open", "lip_round", "lip_spread")}
    params = motion.deformation_params(rng, fps, tracks, np.zeros(T), still, 0.8)
    fb = faces["B"]
    st_b = _place(fb, *seats["B"], pose_b, params, fb.deform(params), zeros, bc, np.zeros(T), np.zeros(T),
                  (np.zeros(n_samples, np.float32), None, [(0.0, dur, "sil")], []), None, fps)
    take.subjects = {"A": st_a, "B": st_b}
    for cam, subj in cam_subject.items():
        take.cameras[cam] = camera_truth(cams[cam], faces[subj], take.subjects[subj], 0)
    return take
