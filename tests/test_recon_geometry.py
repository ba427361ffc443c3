"""Reconstruction math against known answers: triangulation, pose separation, shape PCA, smoothing."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from sklearn.decomposition import PCA
from test_recon_fixtures import STABLE, face, motion, rig, world_shapes

from geometry.errors import InputError
from geometry.pose import (
    neutral_reference,
    pose_statistics,
    separate,
    suggest_neutral_span,
    suggest_stable_points,
)
from geometry.rotations import euler_to_matrix, matrix_to_euler
from geometry.shape_pca import fit
from geometry.smoothing import lowpass
from geometry.triangulate import triangulate, triangulate_pair


@pytest.fixture(scope="module")
def scene() -> dict:
    """A 3-camera rig with distortion watching a face move through 60 frames."""
    rng = np.random.default_rng(0)
    cams = rig()
    head = face(rng)
    ang, trans = motion(rng, 60)
    world = world_shapes(head, ang, trans)
    uv = np.stack([c.project(world) for c in cams])
    return {"cams": cams, "head": head, "ang": ang, "trans": trans, "world": world, "uv": uv, "rng": rng}


def test_triangulation_exact_with_distortion(scene: dict) -> None:
    r = triangulate(scene["cams"], scene["uv"])
    assert r.points_mm.shape == scene["world"].shape
    assert np.abs(r.points_mm - scene["world"]).max() < 1e-6
    assert np.nanmax(r.reproj_err_px) < 1e-6
    assert (r.views == 0b111).all()
    assert r.counts["reconstructed"] == r.counts["points"] == 60 * 68


def test_pair_matches_opencv_triangulate_points(scene: dict) -> None:
    cams = rig(distortion=False)
    rng = np.random.default_rng(1)
    uv = np.stack([c.project(scene["world"]) for c in cams]) + rng.normal(size=scene["uv"].shape) * 0.3
    a, b = uv[0].reshape(-1, 2), uv[2].reshape(-1, 2)
    Xh = cv2.triangulatePoints(cams[0].P, cams[2].P, a.T, b.T)
    ref = (Xh[:3] / Xh[3]).T
    lin = triangulate_pair(cams[0], cams[2], a, b, refine_iterations=0).points_mm
    # both are linear least-squares solutions of the same DLT system: agree far below the noise
    assert np.abs(lin - ref).max() < 0.05
    ref_err = np.linalg.norm(ref - scene["world"].reshape(-1, 3), axis=-1).mean()
    ours = triangulate_pair(cams[0], cams[2], a, b).points_mm
    ours_err = np.linalg.norm(ours - scene["world"].reshape(-1, 3), axis=-1).mean()
    assert ours_err <= ref_err * 1.01  # refinement never worse than the linear answer


def test_refinement_reduces_reprojection_error(scene: dict) -> None:
    rng = np.random.default_rng(2)
    uv = scene["uv"] + rng.normal(size=scene["uv"].shape) * 1.0
    lin = triangulate(scene["cams"], uv, refine_iterations=0)
    ref = triangulate(scene["cams"], uv, refine_iterations=3)
    assert np.nanmean(ref.reproj_err_px ** 2) < np.nanmean(lin.reproj_err_px ** 2)


def test_missing_and_single_view_points_stay_nan_and_are_counted(scene: dict) -> None:
    uv = scene["uv"].copy()
    uv[:, 0, 5] = np.nan  # seen by nobody
    uv[1:, 1, 6] = np.nan  # seen by the left camera only
    uv[0, 2, 7] = np.nan  # seen by centre and right: still reconstructed from the pair
    r = triangulate(scene["cams"], uv)
    assert np.isnan(r.points_mm[0, 5]).all() and np.isnan(r.points_mm[1, 6]).all()
    assert r.counts["missing"] == 1 and r.counts["single_view"] == 1
    assert r.counts["reconstructed"] == r.counts["points"] - 2
    assert r.views[2, 7] == 0b110
    assert np.abs(r.points_mm[2, 7] - scene["world"][2, 7]).max() < 1e-6
    assert np.isnan(r.view_err_px[0, 2, 7])


def test_outlier_view_is_rejected(scene: dict) -> None:
    rng = np.random.default_rng(3)
    uv = scene["uv"] + rng.normal(size=scene["uv"].shape) * 0.3
    uv[2, :, 48:60] += 25.0  # the right camera mislocates the mouth in every frame
    r = triangulate(scene["cams"], uv)
    assert (r.views[:, 48:60] == 0b011).mean() > 0.95
    err = np.linalg.norm(r.points_mm - scene["world"], axis=-1)
    assert err[:, 48:60].mean() < 1.0
    assert r.counts["rejected_views"] >= 0.95 * 60 * 12
    keep = triangulate(scene["cams"], uv, outlier_px=np.inf)
    assert np.linalg.norm(keep.points_mm - scene["world"], axis=-1)[:, 48:60].mean() > 3 * err[:, 48:60].mean()


def test_euler_round_trip_within_40_degrees() -> None:
    rng = np.random.default_rng(4)
    ang = rng.uniform(-40, 40, size=(100000, 3))
    back = matrix_to_euler(euler_to_matrix(ang))
    assert np.abs(back - ang).max() < 1e-9


def _sequence(rng: np.random.Generator, frames: int = 200):
    """Head-frame shapes with deformation on non-stable points only, placed in the world."""
    head = face(rng)
    deform = np.zeros((frames, 68, 3))
    others = np.setdiff1d(np.arange(68), STABLE)
    deform[:, others] = rng.normal(size=(frames, others.size, 3)) * 8.0  # heavy: 8 mm per axis
    deform[:20] = 0.0  # a neutral span at the start
    ang, trans = motion(rng, frames, max_deg=40.0)
    ang[:20], trans[:20] = 0.0, 0.0
    return head, head + deform, ang, trans, world_shapes(head + deform, ang, trans)


def test_heavy_deformation_of_non_stable_points_gives_right_pose() -> None:
    rng = np.random.default_rng(5)
    head, heads, ang, trans, world = _sequence(rng)
    ref = neutral_reference(world, 0, 20)
    pose = separate(world, ref, STABLE)
    assert np.abs(pose.angles_deg - ang).max() < 1e-9
    offset = head.mean(0)  # the reference is centred: translation is where the head's centroid went
    np.testing.assert_allclose(pose.translation_mm, trans + offset @ euler_to_matrix(ang).transpose(0, 2, 1),
                               atol=1e-9)
    np.testing.assert_allclose(pose.deformation_mm, heads - offset, atol=1e-9)
    assert pose.counts["no_pose"] == 0
    # using all points instead is visibly wrong: the deformation leaks into the pose
    bad = separate(world, ref, np.arange(68))
    assert np.abs(bad.angles_deg - ang).max() > 1.0


def test_suggestions_find_the_neutral_span_and_rigid_points() -> None:
    rng = np.random.default_rng(6)
    _, _, _, _, world = _sequence(rng)
    world[:20] += rng.normal(size=(20, 68, 3)) * 0.01
    start, stop = suggest_neutral_span(world, 10)
    assert 0 <= start and stop <= 20
    chosen, score = suggest_stable_points(world, k=4)
    assert sorted(chosen) == STABLE
    assert set(np.argsort(score)[:4].tolist()) == set(STABLE)


def test_reference_span_with_nan_is_a_clear_error() -> None:
    rng = np.random.default_rng(7)
    _, _, _, _, world = _sequence(rng)
    world[5, 30] = np.nan
    with pytest.raises(InputError, match="neutral span 0:20 has missing points.*frame 5.*30"):
        neutral_reference(world, 0, 20)
    with pytest.raises(InputError, match="not inside"):
        neutral_reference(world, 150, 400)
    start, _ = suggest_neutral_span(world, 10)
    assert start > 5  # spans containing the hole are never suggested


def test_frames_without_enough_stable_points_get_nan_pose() -> None:
    rng = np.random.default_rng(8)
    _, _, _, _, world = _sequence(rng, 50)
    ref = neutral_reference(world, 0, 20)
    world[30, [27, 28]] = np.nan
    world[31, 27] = np.nan
    pose = separate(world, ref, STABLE)
    assert np.isnan(pose.angles_deg[30]).all() and np.isnan(pose.deformation_mm[30]).all()
    assert np.isfinite(pose.angles_deg[31]).all()  # 3 stable points are still enough
    assert pose.counts["no_pose"] == 1
    stats = pose_statistics(pose.angles_deg, pose.translation_mm)
    assert stats["yaw_deg"]["max"] == pytest.approx(np.nanmax(pose.angles_deg[:, 1]))


def test_shape_pca_matches_sklearn_and_reports_error() -> None:
    rng = np.random.default_rng(9)
    basis = rng.normal(size=(5, 68 * 3))
    x = (rng.normal(size=(300, 5)) * [10, 5, 3, 2, 1]) @ basis + rng.normal(size=(300, 204)) * 0.01
    shapes = x.reshape(300, 68, 3)
    model = fit(shapes, 8)
    ref = PCA(8).fit(x)
    np.testing.assert_allclose(model.explained, ref.explained_variance_ratio_, rtol=1e-9)
    np.testing.assert_allclose(np.abs(model.components @ ref.components_.T), np.eye(8), atol=1e-6)
    z = model.transform(shapes)
    np.testing.assert_allclose(z.std(0, ddof=1), 1.0, atol=1e-9)  # whitened
    assert model.variance_kept > 0.999
    assert model.reconstruction_rms_mm(shapes) < 0.02
    assert fit(shapes, 2).reconstruction_rms_mm(shapes) > 1.0
    shapes[3, 4] = np.nan
    assert np.isnan(model.transform(shapes)[3]).all()
    with pytest.raises(InputError, match="at least 2 complete frames"):
        fit(np.full((5, 68, 3), np.nan))


def test_lowpass_is_zero_phase_and_keeps_gaps() -> None:
    fps = 60000 / 1001
    t = np.arange(600) / fps
    slow = np.sin(2 * np.pi * 0.5 * t)
    rng = np.random.default_rng(10)
    x = np.stack([slow + rng.normal(size=t.size) * 0.2, slow], axis=1)
    x[300:305, 1] = np.nan
    y = lowpass(x, 3.0, fps)
    assert np.abs(y[50:-50, 0] - slow[50:-50]).std() < 0.06  # noise removed
    lag = np.argmax(np.correlate(y[50:-50, 0], slow[50:-50], "full")) - (t.size - 101)
    assert lag == 0
    assert np.isnan(y[300:305, 1]).all() and np.isfinite(y[:300, 1]).all()
    with pytest.raises(InputError, match="cut-off"):
        lowpass(x, 40.0, fps)


def test_axis_statistics_match_numpy_on_finite_values() -> None:
    from app.jobs.info import axis_stats
    from geometry.pose import axis_statistics

    rng = np.random.default_rng(12)
    v = rng.normal(size=(50, 6)) * [3, 5, 2, 10, 10, 10]
    v[[3, 9], 1] = np.nan
    s = axis_statistics(v, list("abcdef"))
    assert s["b"]["mean"] == pytest.approx(np.nanmean(v[:, 1])) and s["b"]["std"] == pytest.approx(np.nanstd(v[:, 1]))
    assert s["f"]["min"] == pytest.approx(v[:, 5].min()) and s["f"]["max"] == pytest.approx(v[:, 5].max())
    assert axis_statistics(np.full((4, 1), np.nan), ["x"])["x"]["mean"] is None
    g = axis_stats(v)  # ground-truth statistics drop whole frames with a NaN
    assert g["nod"]["mean"] == pytest.approx(np.delete(v[:, 0], [3, 9]).mean())
