"""The whole-corpus reconstruction streams take by take (app.jobs.reconstruct.run): on a three-take project
its store outputs equal the in-memory path (app/demo/scoring/reconstruction.py reconstruct_subject +
write_results, one batch SVD PCA), and the incremental shape statistics equal a PCA of the concatenated frames."""

from __future__ import annotations

import os

import numpy as np
import pytest
from test_recon_fixtures import face, world_shapes

from app.demo.scoring.reconstruction import report, run_results, write_results
from app.jobs import reconstruct
from app.jobs.base import JobContext
from capture.calibration_store import save_cameras
from capture.project import Project, Take
from capture.rig import dyadic_rig
from capture.store import write_array
from geometry.camera import Camera, look_at
from geometry.shape_pca import ShapeStats
from geometry.shape_pca import fit as fit_pca

TAKE_FRAMES = (100, 140, 80)
PER_FRAME = ("shape3d", "reproj_err_px", "views", "pose", "pose_valid", "deformation", "stable_residual_mm")


def _cameras() -> dict[str, Camera]:
    """Three cameras per subject, 1 m away, 30 degrees apart; B's 3 m from A's."""
    cams = {}
    for s, off in (("A", 0.0), ("B", 3000.0)):
        for pos, ang in (("left", -30.0), ("centre", 0.0), ("right", 30.0)):
            a = np.deg2rad(ang)
            target = np.array([off, 0.0, 0.0])
            R, t = look_at(target + [1000 * np.sin(a), 0.0, -1000 * np.cos(a)], target, down=(0, 1, 0))
            K = np.array([[1800.0, 0, 960], [0, 1800.0, 540], [0, 0, 1]])
            cams[f"{s}_{pos}"] = Camera(f"{s}_{pos}", K, np.zeros(5), R, t, 1920, 1080)
    return cams


def _build(root, m: int) -> Project:
    """Three takes of a nodding, talking head per subject (m points), projected with 0.2 px noise, some gaps."""
    rng = np.random.default_rng(m)
    cams = _cameras()
    p = Project.create(root, dyadic_rig())
    p.config.stages["reconstruct"] = {"smoothing_hz": 8.0}  # separation on smoothed shapes, shape3d raw
    for k, n in enumerate(TAKE_FRAMES):
        p.add_take(Take(f"T{k + 1}", frames=n))
    p.save_config()
    with p.store.transaction() as f:
        save_cameras(f, cams)
        for s, off in (("A", 0.0), ("B", 3000.0)):
            head = face(rng, m)
            for k, n in enumerate(TAKE_FRAMES):
                t = np.arange(n) / 60.0
                deform = np.zeros((n, m, 3))
                deform[:, m // 2:, 1] = (4 * np.sin(2 * np.pi * (1.3 + k) * t))[:, None]  # jaw
                deform[:, : m // 4, 1] = (1.5 * np.cos(2 * np.pi * 0.7 * t))[:, None]  # brows
                ang = np.stack([10 * np.sin(2 * np.pi * 0.3 * t + k), 15 * np.sin(2 * np.pi * 0.2 * t),
                                3 * np.sin(2 * np.pi * 0.5 * t)], 1)
                ang[:20] = 0.0  # a still start: the automatic reference finds it
                world = world_shapes(head + deform, ang, rng.normal(0, 0.5, (n, 3))) + [off, 0, 0]
                for c in (c for c in cams if c.startswith(s)):
                    uv = cams[c].project(world) + rng.normal(0, 0.2, (n, m, 2))
                    uv[rng.random((n, m)) < 0.01] = np.nan
                    write_array(f, f"/takes/T{k + 1}/{c}/landmarks", uv.astype(np.float32), units="px",
                                stage="tracking")
    return p


def test_streaming_run_equals_the_in_memory_path(tmp_path, monkeypatch) -> None:
    """50 points (no default stable set): stable points are chosen from 150 of the 320 frames, sampled over
    the takes as from 2000 of a corpus. (68 points and the default set: tests/test_recon_job.py.)"""
    monkeypatch.setattr("app.jobs.reconstruct.STABLE_SAMPLE_FRAMES", 150)
    m = 50
    stream = _build(tmp_path / "stream", m)
    dead, live = (stream.root / f".reconstruct-scratch-{pid}-x" for pid in (2 ** 22 + 1, os.getppid()))
    for d in (dead, live):
        d.mkdir()
    rep = reconstruct.run(JobContext(), stream).to_json()
    assert not dead.exists() and live.exists()  # a killed run's scratch is removed, a running one's kept
    live.rmdir()
    batch = _build(tmp_path / "batch", m)
    results = run_results(batch, JobContext(), None, None)
    write_results(batch, results, reconstruct.Settings.for_project(batch))
    assert not list(stream.root.glob(".reconstruct-scratch-*"))  # the scratch folder is gone
    for s, r in results.items():
        assert list(stream.store.attrs(f"/subjects/{s}/reference")["stable_points"]) == r.stable
        for key in ("reference", "seat_R", "seat_origin_mm"):
            np.testing.assert_array_equal(stream.store.array(f"/subjects/{s}/{key}"),
                                          batch.store.array(f"/subjects/{s}/{key}"))
        for take in batch.config.takes:
            for key in PER_FRAME:
                np.testing.assert_array_equal(stream.store.array(f"/takes/{take}/{s}/{key}"),
                                              batch.store.array(f"/takes/{take}/{s}/{key}"), err_msg=key)
        # the PCA: equal to the batch SVD to 1e-9, components up to sign (the streaming fit fixes the sign)
        comps = stream.store.array(f"/subjects/{s}/shape_pca/components")
        sign = np.sign(np.sum(comps * r.pca.components, axis=1))
        np.testing.assert_allclose(comps * sign[:, None], r.pca.components, atol=1e-9)
        np.testing.assert_allclose(stream.store.array(f"/subjects/{s}/shape_pca/mean").ravel(), r.pca.mean,
                                   atol=1e-9)
        for key in ("std", "explained"):
            np.testing.assert_allclose(stream.store.array(f"/subjects/{s}/shape_pca/{key}"),
                                       getattr(r.pca, key), rtol=1e-9)
        attrs = stream.store.attrs(f"/subjects/{s}/shape_pca/std")
        assert attrs["reconstruction_rms_mm"] == pytest.approx(r.pca_rms_mm, rel=1e-9)
        for take in batch.config.takes:
            coef = stream.store.array(f"/takes/{take}/{s}/pca").astype(float)
            ref = r.pca.transform(r.pose[take].deformation_mm) * sign
            np.testing.assert_allclose(coef, ref, rtol=1e-5, atol=1e-5)  # float32 in the store
    want = report(results)
    assert rep["takes"] == want["takes"]
    for s, sub in want["subjects"].items():
        for key in ("reference_span", "stable_points"):
            assert rep["subjects"][s].pop(key) == sub.pop(key)
        assert rep["subjects"][s] == pytest.approx(sub, rel=1e-9)


def test_shape_statistics_merged_in_chunks_equal_one_pca() -> None:
    """Far-from-zero means and frames with gaps: the chunked scatter gives the batch model to 1e-9."""
    rng = np.random.default_rng(3)
    basis = rng.normal(size=(5, 30, 3))
    coeff = rng.normal(size=(1500, 5)) * [5.0, 3.0, 2.0, 1.0, 0.5]
    d = 80.0 + np.einsum("fk,kmi->fmi", coeff, basis) + rng.normal(0, 0.05, (1500, 30, 3))
    d[rng.random(1500) < 0.05, 7] = np.nan
    stats = ShapeStats()
    for a, b in ((0, 1), (1, 400), (400, 401), (401, 1500)):
        stats.update(d[a:b])
    model, batch = stats.fit(6), fit_pca(d, 6)
    assert stats.count == int(np.isfinite(d).all(axis=(1, 2)).sum())
    sign = np.sign(np.sum(model.components * batch.components, axis=1))
    np.testing.assert_allclose(model.components * sign[:, None], batch.components, atol=1e-9)
    np.testing.assert_allclose(model.std, batch.std, rtol=1e-9)
    np.testing.assert_allclose(model.explained, batch.explained, rtol=1e-9)
    np.testing.assert_allclose(model.mean, batch.mean, rtol=1e-12)
    big = np.abs(model.components).argmax(1)
    assert (model.components[np.arange(6), big] > 0).all()  # the sign convention
    assert model.reconstruction_rms_mm(d) == pytest.approx(batch.reconstruction_rms_mm(d), rel=1e-9)
