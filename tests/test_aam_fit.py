"""AAM engine on synthetic faces rendered by skimage: warp against references, build, fit, save/load."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_aam_synth import dataset, template68  # noqa: E402

from geometry.errors import InputError  # noqa: E402
from geometry.warp import PiecewiseAffineWarp, delaunay  # noqa: E402
from tracking.aam import model_io  # noqa: E402
from tracking.aam.build import build  # noqa: E402
from tracking.aam.fit import Fitter, perturb  # noqa: E402
from tracking.markup import IBUG68, Markup  # noqa: E402


@pytest.fixture(scope="module")
def synth():
    """24 rendered faces: 12 to build from, 12 to fit."""
    images, shapes = dataset(24, seed=3)
    model = build(images[:12], shapes[:12], markup=IBUG68, levels=2, ref_width_px=70)
    return images, shapes, model


def test_warp_matches_skimage_and_numpy_bilinear():
    """PAW positions equal skimage's piecewise-affine map; samples equal scipy's linear interpolation."""
    from scipy.ndimage import map_coordinates
    from skimage.transform import PiecewiseAffineTransform

    ref = template68(60) + [45, 45]
    tri = delaunay(ref)
    warp = PiecewiseAffineWarp(ref, tri, (90, 90))
    rng = np.random.default_rng(0)
    target = ref * 1.3 + rng.normal(0, 1.5, ref.shape) + [10, 5]
    t = PiecewiseAffineTransform.from_estimate(ref, target)
    np.testing.assert_allclose(warp.coords(target), t(warp.pixels), atol=1e-6)
    img = rng.uniform(0, 255, (160, 160)).astype(np.float32)
    xy = warp.coords(target)
    bilinear = map_coordinates(img.astype(float), [xy[:, 1], xy[:, 0]], order=1, mode="constant", cval=0.0)
    np.testing.assert_allclose(warp.sample(img, target), bilinear, atol=0.05)
    # the affine maps of the triangles reproduce the target vertices
    A = warp.triangle_affines(target)
    v = np.einsum("tij,tkj->tki", A[:, :, :2], ref[tri]) + A[:, None, :, 2]
    np.testing.assert_allclose(v, target[tri], atol=1e-9)


def test_fit_converges_from_perturbed_ground_truth(synth):
    """Fits from a 5 % similarity perturbation end sub-pixel on held-out synthetic faces."""
    images, shapes, model = synth
    fitter = Fitter(model, max_iters=30)
    rng = np.random.default_rng(1)
    before, after = [], []
    for img, gt in zip(images[12:], shapes[12:], strict=True):
        init = perturb(gt, 0.05, rng)
        r = fitter.fit(img, init)
        before.append(np.linalg.norm(init - gt, axis=1).mean())
        after.append(np.linalg.norm(r.shape - gt, axis=1).mean())
    before, after = np.array(before), np.array(after)
    assert np.all(after < before)
    assert np.median(after) < 0.5, after
    assert np.mean(before) > 3.0  # the perturbation was substantial


def test_fit_error_separates_face_from_non_face(synth):
    """The fit error on a face is far below the error on a blank or noise image at the same place."""
    images, shapes, model = synth
    fitter = Fitter(model)
    good = fitter.fit(images[13], shapes[13]).error
    noise = np.random.default_rng(2).uniform(0, 255, images[13].shape).astype(np.uint8)
    bad = fitter.fit(noise, shapes[13]).error
    assert bad > 3 * good


def test_save_load_roundtrip_fits_identically(synth, tmp_path):
    """A saved and reloaded model gives the same fit."""
    images, shapes, model = synth
    path = model_io.save(model, tmp_path / "m.h5")
    loaded = model_io.load(path)
    init = shapes[14] + 2.0
    a = Fitter(model).fit(images[14], init)
    b = Fitter(loaded).fit(images[14], init)
    np.testing.assert_allclose(a.shape, b.shape, atol=1e-4)
    assert loaded.markup == model.markup


def test_bad_inputs_give_clear_errors(synth, tmp_path):
    """NaN landmarks, another markup's landmarks and non-model files are refused with InputError."""
    images, shapes, model = synth
    bad = shapes[:4].copy()
    bad[2, 10] = np.nan
    with pytest.raises(InputError, match="NaN"):
        build(images[:4], bad, markup=IBUG68, names=["a", "b", "frame_c", "d"])
    with pytest.raises(InputError, match="68"):
        build(images[:4], shapes[:4, :19], markup=IBUG68)
    other = Markup("tongue19", 19)
    with pytest.raises(InputError, match="19"):
        other.check(shapes[0])
    (tmp_path / "x.h5").write_bytes(b"not hdf5")
    with pytest.raises(InputError, match="damaged|not"):
        model_io.load(tmp_path / "x.h5")


def test_fused_fit_error_equals_the_residual_vectors_norm(synth):
    """The one-product fit error (project-out iterations) equals the RMS of the explicit residual vector,
    on and off the face and on a flat patch, for grey and gradient-orientation features; so does a learnt
    stage's step R e from its own product."""
    from tracking.aam.model import apply_affine, canvas

    images, shapes, model = synth
    igo = build(images[:12], shapes[:12], markup=IBUG68, levels=2, ref_width_px=70, features="igo",
                cascade_stages=(0, 0))
    rng = np.random.default_rng(4)
    flat = np.full_like(images[14], 90)
    for m in (model, igo):
        fitter = Fitter(m)
        for img, sigma in ((images[14], 0.0), (images[15], 0.05), (images[16], 0.3), (flat, 0.0)):
            start = perturb(shapes[14 if img is flat else 15], sigma, rng)
            feats, A = canvas(m, img, start)
            for lv in range(m.n_levels):
                b = fitter.bufs[lv]
                b.shape[...] = apply_affine(A, start) / 2.0 ** lv
                exact = fitter._error(fitter.levels[lv], b, feats[lv])
                explicit = float(np.sqrt(np.mean(b.resid.astype(float) ** 2)) / fitter.levels[lv].a_scale)
                assert abs(exact - explicit) < 1e-6 * explicit
                assert fitter._fused(fitter.levels[lv], b) == pytest.approx(exact, rel=1e-3)
                if fitter.stages[lv] and img is not flat:  # a learnt stage's step from the same product
                    st = fitter.stages[lv][-1]
                    G, Rw = fitter._stage_product(fitter.levels[lv], st)
                    explicit = st.R.astype(float) @ b.resid.astype(float)
                    fitter._fused(fitter.levels[lv], b, G)
                    fused = b.gain * b.g[:len(explicit)] + (b.gain - 1.0) * Rw
                    np.testing.assert_allclose(fused, explicit, atol=1e-4 * np.abs(explicit).max())



def test_tracking_fit_equals_the_guarded_finest_level_fit(synth):
    """Fitter.track (positions and compositions straight from the parameters) gives the guarded fit's
    answer at the finest level, for grey and gradient-orientation models; its two products equal the
    vertex-based sampling and composition."""
    from tracking.aam.model import apply_affine, canvas

    images, shapes, model = synth
    igo = build(images[:12], shapes[:12], markup=IBUG68, levels=1, ref_width_px=70, features="igo",
                cascade_stages=(0,))
    rng = np.random.default_rng(5)
    for m in (model, igo):
        fitter = Fitter(m, refine="project-out")
        lv, b = fitter.levels[0], fitter.bufs[0]
        np.testing.assert_allclose(lv.Q.T @ lv.Q, np.eye(lv.n_params), atol=1e-9)  # |Q dp| = |dp|
        for img, gt in zip(images[12:16], shapes[12:16], strict=True):
            init = perturb(gt, 0.02, rng)
            want = fitter.fit(img, init, start_level=0, max_iters=(12,) * 4, tol_px=0.1, cascade=False)
            got = fitter.track(img, init, 12, 0.1)
            assert got.iterations == want.iterations and got.kept_start == want.kept_start
            np.testing.assert_allclose(got.shape, want.shape, atol=2e-3)
            assert got.error == pytest.approx(want.error, rel=1e-5)
            feats, A = canvas(m, img, init, n_levels=1)
            b.shape[...] = apply_affine(A, init)
            fitter._project(lv, b)
            fitter._sample(lv, b, feats[0])
            by_vertex = b.sample.copy()
            fitter._sample_p(lv, b, feats[0])
            np.testing.assert_allclose(b.sample, by_vertex, atol=1e-2)
            b.dp64[...] = rng.normal(0, 0.5, lv.n_params)
            p0 = b.p.copy()
            fitter._compose(lv, b)
            p_vertex = b.p.copy()
            b.p[...] = p0
            fitter._compose_p(lv, b)
            np.testing.assert_allclose(b.p, p_vertex, atol=1e-9)
