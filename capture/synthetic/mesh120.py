"""A 120-point face-mesh motion source (.npz) for `headpose demo --motion`: a denser markup than iBUG 68.

The mesh is the synthetic face's 68 iBUG points plus 52 more on the forehead, temples, cheeks, nose sides,
philtrum and chin (mirror-symmetric, so every right point has a left partner), triangulated frontally. Its
motion is speech-driven like the demo's: jaw, lips and brows follow the synthesised voice, every point also
wanders 0.3-1 mm on its own (skin slide, tracking-like jitter of a real capture), and the head turns with
the speaker statistics of the thesis. The file carries the markup too (names, mirror pairs, stable points),
so a project rendered from it declares the same markup (capture.markup_io).

`python -m capture.synthetic.mesh120 --out mesh120.npz [--seconds 8] [--seed 0]` writes one.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
from scipy.ndimage import gaussian_filter1d

from capture.mean_face import template_depth_mm, template_xy_mm
from capture.rates import THESIS_FPS
from capture.synthetic import motion, speech
from capture.synthetic.face import deformation_basis, triangulate_frontal
from capture.synthetic.session import timeline, voice_tracks

N_POINTS = 120
FPS = float(THESIS_FPS)  # the demo rig's clock (capture.rig.Rig.fps 59.94): one file frame per demo frame
# Extra points on the subject's right half (x < 0, head frame mm: x, y, z) and on the midline; the right
# ones are mirrored to the left. Name -> (x, y, z).
_MIDLINE = {"forehead_low": (0, -66, -11), "forehead_high": (0, -84, -12), "glabella": (0, -47, -16),
            "philtrum": (0, 17, -25), "chin": (0, 53, -20), "chin_low": (0, 64, -18)}
_RIGHT = {"forehead_1": (-20, -65, -7), "forehead_2": (-42, -63, 4), "forehead_3": (-22, -84, -8),
          "forehead_4": (-44, -79, 2), "forehead_5": (-58, -68, 14), "forehead_6": (-32, -73, -3),
          "temple": (-64, -48, 30),
          "cheek_1": (-55, -15, 22), "cheek_2": (-40, -20, 7), "cheek_3": (-58, 3, 28), "cheek_4": (-45, -2, 13),
          "cheek_5": (-30, -6, 0), "cheek_6": (-52, 20, 22), "cheek_7": (-38, 14, 8), "cheek_8": (-44, 34, 14),
          "cheek_9": (-32, 48, 4), "cheek_10": (-25, -20, -2),
          "nose_side_1": (-9, -24, -14), "nose_side_2": (-12, -10, -16), "nose_side_3": (-20, 0, -12),
          "philtrum_side": (-10, 17, -22), "chin_side": (-16, 52, -17), "chin_side_low": (-20, 61, -12)}
IBUG_GROUPS = (("jaw", 17), ("right_eyebrow", 5), ("left_eyebrow", 5), ("nose_bridge", 4), ("nostrils", 5),
               ("right_eye", 6), ("left_eye", 6), ("outer_lip", 12), ("inner_lip", 8))
# Extra points that move with the jaw (chin and lower cheeks, weight) and with the brows (forehead).
_JAW_WEIGHT = {"chin": 1.0, "chin_low": 1.0, "chin_side": 0.9, "chin_side_low": 0.9, "cheek_9": 0.6,
               "cheek_8": 0.4}
_BROW_PREFIX = ("forehead", "glabella")


def point_names() -> list[str]:
    """The 120 point names: iBUG groups with their index, then the extras (right, left, midline)."""
    names = [f"{g}_{i}" for g, n in IBUG_GROUPS for i in range(n)]
    names += [f"r_{k}" for k in _RIGHT] + [f"l_{k}" for k in _RIGHT] + list(_MIDLINE)
    return names


def mirror_pairs() -> list[tuple[int, int]]:
    """(right, left) index pairs: iBUG's symmetric points and the mirrored extras."""
    from capture.synthetic.face import N_LANDMARKS

    xy = template_xy_mm()
    pairs = []
    for i in range(N_LANDMARKS):  # the template is mirror-symmetric: find each point's partner
        j = int(np.argmin(np.linalg.norm(xy - xy[i] * [-1, 1], axis=1)))
        if i < j:
            pairs.append((i, j) if xy[i, 0] < xy[j, 0] else (j, i))
    n = len(_RIGHT)
    pairs += [(N_LANDMARKS + k, N_LANDMARKS + n + k) for k in range(n)]
    return pairs


def neutral_mesh_mm(rng: np.random.Generator) -> np.ndarray:
    """The neutral 120-point face (120 x 3 mm, head frame, centred), proportions drawn from `rng`."""
    xy = template_xy_mm()
    ibug = np.column_stack([xy, template_depth_mm(xy)])
    right = np.array(list(_RIGHT.values()), float)
    extra = np.concatenate([right, right * [-1, 1, 1], np.array(list(_MIDLINE.values()), float)])
    pts = np.concatenate([ibug, extra])
    pts[:, :2] *= [rng.uniform(0.94, 1.06), rng.uniform(0.95, 1.05)]
    return pts - pts.mean(0)


def _basis120(verts: np.ndarray) -> np.ndarray:
    """Deformation basis (len(DEFORM_NAMES) x 120 x 3 mm): the demo face's, extended to the extra points."""
    b = deformation_basis(verts)
    names = point_names()
    b[:, 68:] = 0.0
    ang = np.deg2rad(14.0)
    hinge = np.array([0.0, verts[0, 1], verts[0, 2]])
    for i, name in enumerate(names[68:], start=68):
        key = name[2:] if name[:2] in ("r_", "l_") else name
        w = _JAW_WEIGHT.get(key, 0.0)
        if w:
            rel = verts[i] - hinge
            b[0, i, 1] = w * (rel[1] * (np.cos(ang) - 1) + rel[2] * np.sin(ang))
            b[0, i, 2] = w * (-rel[1] * np.sin(ang) + rel[2] * (np.cos(ang) - 1))
        if key.startswith(_BROW_PREFIX):
            b[3, i, 1] = -3.0 if verts[i, 1] > -70 else -0.8
        if key.startswith("philtrum"):
            b[1, i, 2] = -2.0  # rounding pushes the upper lip area forward
    return b


def _skin_slide_mm(rng: np.random.Generator, T: int, fps: float) -> np.ndarray:
    """Each point's own smooth wander (T x 120 x 3 mm), RMS drawn in 0.3-1 mm per point."""
    x = gaussian_filter1d(rng.normal(0, 1, (T + 60, N_POINTS, 3)), 0.15 * fps, axis=0)[30:-30]
    x /= np.sqrt((x ** 2).sum(-1).mean(0))[None, :, None] + 1e-12
    return x * rng.uniform(0.3, 1.0, N_POINTS)[None, :, None]


def make_motion(seed: int = 0, seconds: float = 8.0, fps: float = FPS) -> dict[str, np.ndarray]:
    """Arrays of a 120-point motion file: shapes, triangles, rotation, translation, audio and its markup."""
    rng = np.random.default_rng(seed)
    voice = speech.Voice(rng.uniform(105, 125), 1.0, rng.uniform(1.0, 1.1))
    n_utt = max(1, int(seconds // 2.5))
    texts = [speech.sentence(rng, int(rng.integers(4, 7))) for _ in range(n_utt)]
    rows, utts, dur = timeline(rng, "M01", 0, ["A"], {"A": voice}, texts, False, 0.3, fps, (0.3, 0.5), 0.5)
    T = int(np.ceil(max(dur, seconds) * fps))
    n_samples = int(np.ceil(T / fps * speech.RATE_HZ))
    audio, f0_samples, phones, _ = voice_tracks(rows, utts, "A", n_samples)
    f0 = speech.frame_f0(f0_samples, T, fps)
    energy = speech.frame_energy(audio, T, fps)
    speaking = np.zeros(T, bool)
    for r in rows:
        if r["role"] == "speaker":
            speaking[r["start_frame"]:r["end_frame"]] = True
    still = np.zeros(T, bool)
    still[: int(0.5 * fps)] = True
    zeros = np.zeros(T)
    pose, _ = motion.head_pose(rng, fps, "A", speaking, np.zeros(T, bool), f0, energy, zeros,
                               np.zeros(T, bool), still, zeros)
    params = motion.deformation_params(rng, fps, speech.frame_tracks(phones, T, fps), f0, still, 1.0)
    verts = neutral_mesh_mm(rng)
    shapes = verts[None] + np.einsum("tk,kvc->tvc", params, _basis120(verts))
    shapes += _skin_slide_mm(rng, T, fps) * (1 - 0.8 * still)[:, None, None]
    spans = np.array([(r["start_s"], r["end_s"]) for r in rows if r["role"] == "speaker"], float)
    return {"shapes": shapes, "triangles": triangulate_frontal(verts[:, :2]), "rotation": pose[:, :3],
            "utterances": spans, "translation": pose[:, 3:], "audio": audio.astype(np.float32),
            "point_names": np.array(point_names()), "mirror_pairs": np.array(mirror_pairs(), np.int32),
            "stable_points": np.array(stable_points(), np.int32), **_groups()}


def _groups() -> dict[str, np.ndarray]:
    """Drawing groups as arrays (group_names, group_ranges [start, stop)): iBUG's, then the extras by side."""
    names, ranges, a = [], [], 0
    n = len(_RIGHT)
    for g, k in (*IBUG_GROUPS, ("extra_right", n), ("extra_left", n), ("extra_midline", len(_MIDLINE))):
        names.append(g)
        ranges.append((a, a + k))
        a += k
    return {"group_names": np.array(names), "group_ranges": np.array(ranges, np.int32)}


def stable_points() -> list[int]:
    """Default stable-point candidates: iBUG's nose bridge and eye corners plus the temples and upper nose."""
    names = point_names()
    extra = ("r_temple", "l_temple", "r_nose_side_1", "l_nose_side_1")
    return [27, 28, 29, 30, 36, 39, 42, 45] + [names.index(n) for n in extra]


def write_motion(path: str | os.PathLike, seed: int = 0, seconds: float = 8.0) -> Path:
    """Write a 120-point motion .npz (see make_motion) and return its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, **make_motion(seed, seconds))
    return path


def main(argv: list[str] | None = None) -> int:
    """Command line: write one 120-point motion file."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", required=True, help="the .npz to write")
    p.add_argument("--seconds", type=float, default=8.0, help="length of the take (default 8 s)")
    p.add_argument("--seed", type=int, default=0, help="random seed")
    a = p.parse_args(argv)
    print(write_motion(a.out, a.seed, a.seconds))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
