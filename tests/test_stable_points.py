"""Automatic stable points on faces where every point moves: still, spread, and the rotation they recover."""

from __future__ import annotations

import numpy as np
import pytest

from capture.synthetic.face import make_face
from geometry.pose import choose_stable_points, neutral_reference, rotation_conditioning, separate
from geometry.rotations import euler_to_matrix, matrix_to_euler

NEUTRAL = 10  # leading frames with a neutral face and the head at rest


def face_mesh(rng: np.random.Generator, dense: bool) -> tuple[np.ndarray, np.ndarray]:
    """Neutral points (M, 3) mm and deformation basis (K, M, 3) of a synthetic face: the 68 iBUG landmarks,
    or (dense) every vertex of the face mesh plus its triangle centroids (forehead, cheeks, nose: M > 120)."""
    f = make_face("A", rng)
    if not dense:
        return f.vertices[:68], f.basis[:, :68]
    tri = f.triangles
    pts = np.concatenate([f.vertices, f.vertices[tri].mean(1)])
    basis = np.concatenate([f.basis, f.basis[:, tri].mean(2)], axis=1)
    return pts, basis


def talking_sequence(rng: np.random.Generator, dense: bool, frames: int = 150):
    """World shapes (T, M, 3) of a talking, moving head: strong jaw/lip/brow/blink motion, 0.3-1 mm jitter
    on every point, rotations of up to 12 degrees on every axis and 40 mm translations -> (world, angles)."""
    neutral, basis = face_mesh(rng, dense)
    T, M = frames, len(neutral)
    params = np.column_stack([rng.uniform(0, 1, T), rng.uniform(-1, 1, T), rng.uniform(-1, 1, T),
                              rng.uniform(0, 1, T), (rng.uniform(size=T) < 0.15).astype(float)])
    params[:NEUTRAL] = 0.0
    head = neutral + np.einsum("tk,kmc->tmc", params, basis)
    head += rng.normal(size=(T, M, 3)) * rng.uniform(0.3, 1.0, M)[None, :, None]
    ang = rng.uniform(-12, 12, (T, 3))
    trans = rng.uniform(-40, 40, (T, 3))
    ang[:NEUTRAL], trans[:NEUTRAL] = 0.0, 0.0
    return head @ np.swapaxes(euler_to_matrix(ang), -1, -2) + trans[:, None], ang


def axis_residual_deg(world: np.ndarray, ang: np.ndarray, stable) -> np.ndarray:
    """Per-frame, per-axis |recovered - true| angle (deg), separating on `stable`."""
    pose = separate(world, neutral_reference(world, 0, NEUTRAL), stable)
    return np.abs(matrix_to_euler(pose.rotation) - ang)


@pytest.mark.parametrize("dense", [False, True], ids=["68 points", "dense mesh"])
def test_auto_stable_points_recover_the_rotation(dense: bool) -> None:
    rng = np.random.default_rng(11 + dense)
    world, ang = talking_sequence(rng, dense)
    M = world.shape[1]
    assert (M == 68) if not dense else (M >= 120)
    choice = choose_stable_points(world)
    err = axis_residual_deg(world, ang, choice.indices)
    assert np.median(err) <= 0.7 and err.max() <= 1.5, (np.median(err), err.max(), choice.indices)
    # the easy answer is visibly worse: all points let the jaw and lips drag the pose
    bad = axis_residual_deg(world, ang, np.arange(M))
    assert bad.max() > 2 * err.max()
    # none of the chin or mouth points (which move by millimetres) are chosen on the 68-point face
    if not dense:
        assert not set(choice.indices) & (set(range(5, 12)) | set(range(48, 68)))
    # the reported rigidity is the chosen points' RMS head-frame motion: above the jitter, far below the mouth's
    assert 0.3 <= choice.rigidity_mm < 0.5 * np.median(choice.residual_mm[48:68])
    assert choice.rigidity_mm == pytest.approx(np.sqrt(np.mean(choice.residual_mm[choice.indices] ** 2)))


@pytest.mark.parametrize("dense", [False, True], ids=["68 points", "dense mesh"])
def test_stable_set_is_spread_not_a_cluster(dense: bool) -> None:
    rng = np.random.default_rng(21 + dense)
    world, _ = talking_sequence(rng, dense)
    head = world[:NEUTRAL].mean(0)
    for k in (None, 4, 8):
        choice = choose_stable_points(world, k=k)
        pts = head[choice.indices]
        if k is not None:
            assert len(choice.indices) == k
        # as wide as a good part of the face, and pinning the weakest rotation axis well
        extent = np.linalg.norm(pts[:, None] - pts[None], axis=-1).max()
        assert extent > 0.5 * np.linalg.norm(head[:, None] - head[None], axis=-1).max()
        assert choice.coverage >= 0.35
        cond_all, _ = rotation_conditioning(head)
        assert choice.conditioning < 4 * cond_all
        # the nearest-neighbour clump around the stillest point is far worse conditioned
        stillest = int(np.argmin(choice.residual_mm))
        clump = np.argsort(np.linalg.norm(head - head[stillest], axis=1))[:len(choice.indices)]
        assert rotation_conditioning(head[clump])[1] < rotation_conditioning(pts)[1]


def test_rotation_conditioning_against_the_inertia_tensor() -> None:
    rng = np.random.default_rng(3)
    p = rng.normal(size=(30, 3)) * [40.0, 20.0, 5.0]
    q = p - p.mean(0)
    J = sum(np.dot(v, v) * np.eye(3) - np.outer(v, v) for v in q)
    ev = np.linalg.eigvalsh(J)
    cond, lever = rotation_conditioning(p)
    assert cond == pytest.approx(ev[-1] / ev[0])
    assert lever == pytest.approx(np.sqrt(ev[0] / 30))
    assert rotation_conditioning(np.outer(np.arange(5.0), [1.0, 2.0, 3.0]))[0] == np.inf  # collinear


def test_cli_auto_stable_points_on_a_dense_mesh(tmp_path, capsys) -> None:
    import json

    from app.cli import main

    world, ang = talking_sequence(np.random.default_rng(31), dense=True)
    src, out = tmp_path / "shapes.npz", tmp_path / "pose.npz"
    np.savez(src, shapes=world)
    assert main(["pose-from-shapes", str(src), "--reference", "auto", "--stable", "auto", "--out", str(out),
                 "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    choice = summary["stable_choice"]
    assert choice["stable"] == summary["stable"] and len(choice["stable"]) >= 4
    assert 0.3 <= choice["rigidity_mm"] < 2.0 and choice["coverage"] > 0.35
    with np.load(out) as z:
        err = np.abs(z["rotation"] - ang)
        assert list(z["stable"]) == choice["stable"]
    assert np.median(err) <= 0.7 and err.max() <= 1.5
