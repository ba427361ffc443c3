"""Suspicious pose frames (geometry.pose_spikes): a 20° nod spike beside a pose gap is flagged at its frame
with its reason; the same track without the spike, and a fast but smooth head turn, are not."""

from __future__ import annotations

import numpy as np

from geometry.pose_spikes import MIN_JUMP_DEG, jump_threshold_deg, pose_spikes, rotation_steps_deg

FPS = 25.0


def _track(frames: int = 250, seed: int = 0) -> np.ndarray:
    """Smooth speech-like head motion (deg): slow sines on nod, yaw, roll plus a little tracking noise."""
    t = np.arange(frames) / FPS
    rng = np.random.default_rng(seed)
    a = np.stack([4 * np.sin(2 * np.pi * 0.7 * t), 6 * np.sin(2 * np.pi * 0.4 * t + 1),
                  2 * np.sin(2 * np.pi * 0.9 * t + 2)], axis=1)
    return a + rng.normal(scale=0.1, size=a.shape)


def test_a_nod_spike_beside_a_gap_is_flagged_with_frame_and_reason():
    a = _track()
    a[100:112] = np.nan                       # a 12-frame gap
    clean = a.copy()
    a[112, 0] += 20.0                         # the first pose after it nods 20° away
    flags = pose_spikes(a)
    assert len(flags) == 1
    f = flags[0]
    assert (f.first, f.last, f.axis) == (112, 112, "nod")
    assert abs(f.jump_deg - abs(a[112, 0] - a[113, 0])) < 1e-9 and 18 < f.jump_deg < 22
    assert f.reason == f"nod jumps {f.jump_deg:.1f}° beside a 12-frame gap"
    assert pose_spikes(clean) == []
    before = clean.copy()
    before[99, 0] -= 20.0                     # the last pose before the gap instead
    [g] = pose_spikes(before)
    assert (g.first, g.axis) == (99, "nod") and "beside a 12-frame gap" in g.reason


def test_a_spike_away_from_gaps_and_the_threshold():
    a = _track()
    a[60, 1] += 15.0
    [f] = pose_spikes(a)
    assert (f.first, f.last, f.axis) == (60, 60, "yaw") and f.reason.startswith("yaw spikes 15.")
    steps = rotation_steps_deg(_track())
    assert jump_threshold_deg(steps) == max(MIN_JUMP_DEG, 6 * np.median(steps))
    assert np.isnan(rotation_steps_deg(np.array([[0, 0, 0], [np.nan] * 3, [1, 0, 0]]))).all()


def test_a_fast_smooth_head_turn_is_not_flagged():
    a = _track()
    a[:, 1] += np.clip(np.arange(len(a)) - 80, 0, 50) * 60.0 / FPS   # 60°/s for 2 s: 2.4° a frame
    a[150:160] = np.nan                                                # and a gap after it
    assert pose_spikes(a) == []
