"""Head motion of a dyadic take: speech-locked speaker pose, rule-based listener nods, face deformation.

Rigid pose per subject (nod, yaw, roll degrees; tx, ty, tz mm, seat frame) mixes a speaking component
(nod with the voice's loudness, roll with its pitch, plus a smaller free part; see speaking_parts), a
listening component (back-channel nods triggered by the other subject's pitch with the rule of thesis
Algorithm 1, plus sway) and a quiet idle component. Each role's component is scaled so its per-take
statistics match thesis Tables 6.1/6.2 (speaking) and 7.1/7.2 (listening); yaw and roll share a noise
source so they are correlated.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import butter, sosfiltfilt

from geometry.rotations import euler_to_matrix

AXES = ("nod", "yaw", "roll", "tx", "ty", "tz")
# Per subject and role: (min, max, std) per rotation axis in degrees (thesis Tables 6.1, 6.2, 7.1, 7.2).
THESIS_STATS = {
    "A": {"speaker": {"min": (-36.38, -15.00, -28.55), "max": (23.47, 13.30, 23.57), "std": (5.92, 2.69, 3.66)},
          "listener": {"min": (-31.59, -11.86, -32.07), "max": (21.65, 16.29, 43.25), "std": (5.09, 2.24, 3.66)}},
    "B": {"speaker": {"min": (-28.76, -16.15, -17.85), "max": (24.96, 21.60, 19.63), "std": (5.31, 2.36, 2.77)},
          "listener": {"min": (-28.29, -8.99, -16.98), "max": (19.92, 9.96, 18.14), "std": (5.13, 1.48, 2.60)}},
}
NECK_PIVOT_MM = np.array([0.0, 95.0, 70.0])  # head-frame point the head rotates about (below, behind)
LEAN_MM = 330.0  # sideways lean that takes the face out of frame


def smooth_noise(rng: np.random.Generator, n: int, fps: float, cutoff_hz: float) -> np.ndarray:
    """Zero-mean, unit-std low-pass Gaussian noise (zero-phase Butterworth)."""
    x = rng.normal(0, 1, n + 240)
    sos = butter(2, cutoff_hz / (fps / 2), output="sos")
    y = sosfiltfilt(sos, x)[120:-120]
    return (y - y.mean()) / (y.std() + 1e-12)


def zscore_voiced(f0: np.ndarray) -> np.ndarray:
    """Pitch as z-score over voiced frames, unvoiced gaps filled by interpolation (0 when no voicing)."""
    v = f0 > 0
    if v.sum() < 2:
        return np.zeros_like(f0)
    z = np.zeros_like(f0)
    z[v] = (f0[v] - f0[v].mean()) / (f0[v].std() + 1e-9)
    idx = np.arange(len(f0))
    return np.interp(idx, idx[v], z[v])


def backchannel_frames(f0: np.ndarray, speaking: np.ndarray, fps: float) -> list[int]:
    """Frames where a listener back-channels, by the rule of thesis Algorithm 1 on the speaker's pitch.

    A region below the speaker's 26th-percentile voiced pitch lasting >= 100 ms, after >= 700 ms of
    speech, and no feedback in the preceding 800 ms, triggers feedback 700 ms later.
    """
    voiced = f0[(f0 > 0) & speaking]
    if voiced.size < 10:
        return []
    thr = np.percentile(voiced, 26)
    need_low, need_speech = int(round(0.1 * fps)), int(round(0.7 * fps))
    refractory, wait = int(round(0.8 * fps)), int(round(0.7 * fps))
    out: list[int] = []
    speech_run = low_run = 0
    last_out = -10 ** 9
    for i in range(len(f0)):
        speech_run = speech_run + 1 if speaking[i] else 0
        low_run = low_run + 1 if (speaking[i] and 0 < f0[i] < thr) else 0
        if low_run == need_low and speech_run - need_low >= need_speech and i - last_out >= refractory:
            fire = i + wait
            if fire < len(f0):
                out.append(fire)
                last_out = fire
    return out


def nod_pulses(n: int, frames: list[int], fps: float) -> np.ndarray:
    """A damped head-down-then-up nod (unit peak) starting at each frame in `frames`."""
    out = np.zeros(n)
    tau = np.arange(int(0.8 * fps)) / fps
    shape = np.sin(2 * np.pi * 2.2 * tau) * np.exp(-tau / 0.3)
    shape /= np.abs(shape).max()
    for f in frames:
        m = min(n - f, len(shape))
        out[f:f + m] += shape[:m]
    return out


def envelope(mask: np.ndarray, fps: float) -> np.ndarray:
    """A smooth 0..1 envelope that follows a boolean mask with ~80 ms ramps."""
    return np.clip(gaussian_filter1d(mask.astype(float), 0.08 * fps, mode="nearest"), 0, 1)


def mix_roles(parts: dict[str, np.ndarray], masks: dict[str, np.ndarray], envs: dict[str, np.ndarray],
              targets: dict[str, float], idle: np.ndarray) -> np.ndarray:
    """Sum role components (envelope x gain x (part - offset)), solving gains so each role's std is its target.

    `parts`, `masks`, `envs`, `targets` are keyed by role; the result's mean over each role's frames is ~0.
    """
    gains = {r: targets[r] / (parts[r][masks[r]].std() + 1e-9) if masks[r].any() else 0.0 for r in parts}
    offs = {r: parts[r][masks[r]].mean() if masks[r].any() else 0.0 for r in parts}
    for _ in range(6):
        total = idle + sum(envs[r] * gains[r] * (parts[r] - offs[r]) for r in parts)
        for r in parts:
            if not masks[r].any():
                continue
            seg = total[masks[r]]
            offs[r] += seg.mean() / max(gains[r], 1e-9)
            gains[r] *= targets[r] / (seg.std() + 1e-9)
    return idle + sum(envs[r] * gains[r] * (parts[r] - offs[r]) for r in parts)


SPEECH_BAND_S = (0.15, 0.45)  # band-pass of the speaking drivers: Gaussian sigmas (s) of the two smoothings
SPEAKING_NOISE = 0.35        # weight of the speech-independent part of the speaking nod (driver weight 1)


def band(x: np.ndarray, fps: float) -> np.ndarray:
    """x band-passed to roughly 0.4-1.1 Hz (difference of two Gaussian smoothings): word-level, offset-free."""
    lo, hi = SPEECH_BAND_S
    return gaussian_filter1d(x, lo * fps) - gaussian_filter1d(x, hi * fps)


def speech_level_db(energy: np.ndarray, speaking: np.ndarray, trim: int = 3) -> np.ndarray:
    """Loudness (dB) while speaking; pauses and each run's first and last `trim` frames hold the median
    speaking level, so utterance onsets and ends are no steps (only loudness inside speech drives motion)."""
    db = 20 * np.log10(np.maximum(energy, 1e-6))
    inner = speaking & np.roll(speaking, trim) & np.roll(speaking, -trim)
    if inner.sum() < 2:
        return np.zeros_like(db)
    return np.where(inner, db, np.median(db[inner]))


def speaking_parts(own_f0: np.ndarray, own_energy: np.ndarray, speaking: np.ndarray, noise: list[np.ndarray],
                   fps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(nod, yaw, roll) of the speaking role before scaling: nod follows the voice's loudness, roll its pitch.

    The demo speaker's head is speech-locked: the nod dips and rises with the band-passed loudness (the louder,
    accented words), the roll tilts with band-passed F0, and a smaller speech-independent part is added.
    Band-passing leaves no slow drift or per-utterance offset, so what a model can learn from the audio is most
    of the motion (nod r ≈ 0.9), far more than in the thesis' recordings (Table 4.1), which a demo-sized corpus
    needs.
    """
    def unit(v: np.ndarray) -> np.ndarray:
        return v / (v[speaking].std() + 1e-9) if speaking.any() else v

    loud = unit(band(speech_level_db(own_energy, speaking), fps))
    pitch = unit(band(zscore_voiced(own_f0), fps))
    free = [unit(band(v, fps)) for v in noise]
    return (loud + SPEAKING_NOISE * free[0], free[1], 0.4 * pitch + 0.3 * free[2] + 0.7 * free[1])


def head_pose(rng: np.random.Generator, fps: float, subject: str, speaking: np.ndarray, listening: np.ndarray,
              own_f0: np.ndarray, own_energy: np.ndarray, other_f0: np.ndarray, other_speaking: np.ndarray,
              still: np.ndarray, lean: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """(pose T x 6, back-channel frames) of one subject over a take; `still` marks neutral holds."""
    n = len(speaking)
    stats = THESIS_STATS[subject]
    bc = backchannel_frames(other_f0, other_speaking, fps)
    pulses = nod_pulses(n, bc, fps)
    noise = [smooth_noise(rng, n, fps, c) for c in (1.2, 0.7, 1.0, 1.0, 0.6, 0.9, 0.5)]
    speak_parts = speaking_parts(own_f0, own_energy, speaking, noise[:3], fps)
    listen_parts = (pulses + 0.35 * noise[3], noise[4], 0.6 * noise[4] + 0.8 * noise[5])
    masks = {"speaker": speaking, "listener": listening}
    envs = {"speaker": envelope(speaking, fps), "listener": envelope(listening, fps)}
    quiet = np.clip(1 - envs["speaker"] - envs["listener"], 0, 1) * (1 - envelope(still, fps))
    pose = np.zeros((n, 6))
    for ax in range(3):
        jitter = rng.uniform(0.92, 1.08, 2)
        targets = {"speaker": stats["speaker"]["std"][ax] * jitter[0],
                   "listener": stats["listener"]["std"][ax] * jitter[1]}
        idle = 0.8 * quiet * noise[6 if ax == 0 else 3 + ax]
        pose[:, ax] = mix_roles({"speaker": speak_parts[ax], "listener": listen_parts[ax]}, masks, envs,
                                targets, idle)
        lo = min(stats[r]["min"][ax] for r in stats) * 0.9
        hi = max(stats[r]["max"][ax] for r in stats) * 0.9
        pose[:, ax] = np.clip(pose[:, ax], lo, hi)
    R = euler_to_matrix(pose[:, :3])
    pose[:, 3:] = NECK_PIVOT_MM - R @ NECK_PIVOT_MM
    drift = np.stack([smooth_noise(rng, n, fps, 0.3) for _ in range(3)], 1) * [3.0, 2.0, 4.0]
    pose[:, 3:] += drift * (1 - envelope(still, fps))[:, None]
    pose[:, 3] += LEAN_MM * lean
    return pose, bc


def deformation_params(rng: np.random.Generator, fps: float, tracks: dict[str, np.ndarray], f0: np.ndarray,
                       still: np.ndarray, jaw_gain: float) -> np.ndarray:
    """Per-frame (jaw_open, lip_round, lip_spread, brow_raise, blink): phones, pitch peaks, blinks."""
    n = len(f0)
    brow = np.zeros(n)
    v = f0 > 0
    if v.sum() > 5:
        thr = np.percentile(f0[v], 85)
        peaks = np.nonzero((f0[1:-1] > thr) & (f0[1:-1] >= f0[:-2]) & (f0[1:-1] > f0[2:]))[0] + 1
        brow[peaks] = 1.0
        brow = np.clip(gaussian_filter1d(brow, 0.1 * fps) * (0.1 * fps * np.sqrt(2 * np.pi)), 0, 1)
    blink = np.zeros(n)
    t = rng.uniform(0.5, 2.5) * fps
    profile = np.interp(np.arange(9), [0, 3, 5, 8], [0, 1, 1, 0])
    while t < n - 9:
        i = int(t)
        if not still[i:i + 9].any():
            blink[i:i + 9] = np.maximum(blink[i:i + 9], profile)
        t += rng.uniform(2.0, 5.0) * fps
    p = np.stack([jaw_gain * tracks["jaw_open"], tracks["lip_round"], tracks["lip_spread"], brow, blink], 1)
    return p * (1 - still[:, None])


def hand_profile(n: int, span: tuple[int, int] | None, fps: float) -> np.ndarray:
    """0..1 hand-raise profile: up over 0.15 s, held over the span, down over 0.15 s."""
    h = np.zeros(n)
    if span is None:
        return h
    a, b = span
    r = max(1, int(0.15 * fps))
    idx = np.arange(n)
    h = np.clip(np.minimum((idx - (a - r)) / r, ((b + r) - idx) / r), 0, 1)
    return h
