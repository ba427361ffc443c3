"""`pose-from-shapes` on realistic moving 120-point meshes (tests/mono_faces.py: every point wanders, jaw, lips
and brows move a lot, the head turns with the thesis' statistics): the automatic neutral span is chosen still,
at rest and near the mean head orientation, so a turned head in the stillest span does not bend every frame's
Euler angles; per-axis RMS against the true rotation."""

from __future__ import annotations

import json

import mono_faces as mf
import numpy as np

from geometry.pose import (
    choose_stable_points,
    mean_frame_neutral_span,
    neutral_reference,
    separate,
    suggest_neutral_span,
)
from geometry.rotations import euler_to_matrix


def _world(subject: int, seed: int):
    verts, basis = mf.subject_mesh(subject)
    shapes, rot, trans = mf.clip(verts, basis, seed, 400)
    world = shapes @ np.swapaxes(euler_to_matrix(rot), -1, -2) + trans[:, None]
    return world + np.random.default_rng(seed).normal(0, 0.3, world.shape), rot  # triangulation noise


def test_span_near_the_mean_orientation_beats_the_stillest_span():
    old, new = [], []
    for subject, seed in ((0, 201), (2, 220), (0, 202)):
        world, rot = _world(subject, seed)
        stable = choose_stable_points(world).indices
        for spans, out in ((suggest_neutral_span(world, 10), old), (mean_frame_neutral_span(world, 10, stable), new)):
            pose = separate(world, neutral_reference(world, *spans), stable)
            out.append(mf.rms_after_mean_deg(pose.angles_deg, rot).max())
    assert max(new) <= 0.3 and np.median(new) <= 0.2, new
    assert max(new) < max(old), (new, old)


def test_cli_auto_on_a_realistic_mesh(tmp_path, capsys):
    from app.cli import main

    world, rot = _world(1, 211)
    np.savez(tmp_path / "s.npz", shapes=world)
    assert main(["pose-from-shapes", str(tmp_path / "s.npz"), "--stable", "auto", "--out", str(tmp_path / "p.npz"),
                 "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frames"]["posed"] == len(world)
    with np.load(tmp_path / "p.npz") as z:
        assert mf.rms_after_mean_deg(z["rotation"], rot).max() <= 0.5
        d = z["rotation"] - rot
        assert np.sqrt((d ** 2).mean(0)).max() <= 1.0  # absolute too: the reference is near the mean pose
