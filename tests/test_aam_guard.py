"""The fitter's guarantees on rendered faces: never worse than its start by its own error, the reported
iteration cap, the learnt cascade's accuracy, and an off-face start ending failed with its shape kept."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_aam_synth import dataset  # noqa: E402

from capture.store import STATUS  # noqa: E402
from tracking.aam import model_io  # noqa: E402
from tracking.aam.build import IBUG68_MIRROR, build, mirrored  # noqa: E402
from tracking.aam.fit import Fitter, perturb  # noqa: E402
from tracking.markup import IBUG68  # noqa: E402
from tracking.tracker import ListFrames, Tracker  # noqa: E402


@pytest.fixture(scope="module")
def synth():
    """24 rendered faces: a cascade model from 12, the other 12 to fit."""
    images, shapes = dataset(24, seed=5)
    return images, shapes, build(images[:12], shapes[:12], markup=IBUG68, levels=2, cascade_stages=(3, 3))


def _error_at(model, image, shape) -> float:
    """The fit error of `shape` itself (no step taken), measured as a fit from it measures its start."""
    return Fitter(model, max_iters=0, cascade=False).fit(image, shape).start_error


def test_fit_never_ends_worse_than_its_start_by_its_own_error(synth):
    """Over many random starts (the truth among them) the returned error is at most the start's, and the
    start's error is the one an independent zero-step fit measures; a shape is only replaced if it scores better."""
    images, shapes, model = synth
    plain = build(images[:12], shapes[:12], markup=IBUG68, levels=2, cascade_stages=())
    assert not plain.cascade  # project-out only
    fitters = [Fitter(model, max_iters=10), Fitter(plain, max_iters=10)]
    rng = np.random.default_rng(4)
    for k in range(60):
        j = 12 + k % 12
        init = shapes[j] if k < 12 else perturb(shapes[j], rng.uniform(0.0, 0.15), rng)
        r = fitters[k % 2].fit(images[j], init)
        assert r.start_error == pytest.approx(_error_at(model, images[j], init), rel=1e-5)
        assert r.error <= r.start_error
        if r.kept_start:
            np.testing.assert_array_equal(r.shape, init)
        else:
            assert r.error < r.start_error


def test_iteration_cap_is_reported(synth):
    """max_iterations is the cap (stages + iterations per level); a fit that uses it all says so."""
    images, shapes, model = synth
    n_stages = len(model.cascade)
    capped = Fitter(model, max_iters=(1, 1), rel_tol=0.0, tol_px=0.0)
    free = Fitter(model, max_iters=(60, 60))
    rng = np.random.default_rng(5)
    hits = 0
    for j in range(12, 24):
        init = perturb(shapes[j], 0.05, rng)
        r = capped.fit(images[j], init)
        assert r.max_iterations == 2 + n_stages and r.iterations <= r.max_iterations
        assert r.hit_cap == (not r.converged)
        hits += r.hit_cap
        r = free.fit(images[j], init)
        assert r.max_iterations == 120 + n_stages
        assert r.converged and not r.hit_cap and r.iterations < r.max_iterations
    assert hits > 0


def test_cascade_alone_reaches_subpixel_on_held_out_faces(synth):
    """The learnt stages alone (no project-out iterations) bring 5 % starts within ~1 px of the truth."""
    images, shapes, model = synth
    assert len(model.cascade) == sum(model.parameters["cascade_stages"])
    fitter = Fitter(model, max_iters=0)
    rng = np.random.default_rng(6)
    before, after = [], []
    for j in range(12, 24):
        init = perturb(shapes[j], 0.05, rng)
        before.append(np.linalg.norm(init - shapes[j], axis=1).mean())
        after.append(np.linalg.norm(fitter.fit(images[j], init).shape - shapes[j], axis=1).mean())
    assert np.mean(before) > 3.0
    assert np.median(after) < 1.0 and np.all(np.array(after) < np.array(before))


def test_cascade_survives_save_and_load(synth, tmp_path):
    """A saved and reloaded model keeps its cascade and fits identically."""
    images, shapes, model = synth
    loaded = model_io.load(model_io.save(model, tmp_path / "m.h5"))
    assert len(loaded.cascade) == len(model.cascade)
    init = shapes[14] + 3.0
    np.testing.assert_allclose(Fitter(loaded).fit(images[14], init).shape, Fitter(model).fit(images[14], init).shape,
                               atol=1e-4)


def test_off_face_start_fails_and_keeps_the_shape_it_was_given(synth):
    """A fit started on an empty part of the picture is judged failed and hands back its start unchanged;
    tracking from there marks the frame failed, not tracked."""
    images, shapes, model = synth
    img = images[15].copy()
    img[:, :] = img[5, 5]  # the face is gone: a flat picture
    off = shapes[15]
    r, code = Tracker(model).fit_frame(img, off)
    assert code == STATUS["failed"]
    np.testing.assert_array_equal(r.shape, off)
    noise = np.random.default_rng(7).integers(0, 255, img.shape).astype(np.uint8)
    r, code = Tracker(model).fit_frame(noise, off)
    assert code == STATUS["failed"]
    np.testing.assert_array_equal(r.shape, off)
    res = Tracker(model).track(ListFrames([noise, noise]), init=off)
    assert res.status[0] == STATUS["failed"]


def test_mirroring_swaps_sides_and_is_an_involution():
    """The iBUG mirror permutation pairs left and right (eye corners 36 <-> 45) and mirrors twice to identity."""
    assert IBUG68_MIRROR[36] == 45 and IBUG68_MIRROR[48] == 54 and IBUG68_MIRROR[8] == 8
    np.testing.assert_array_equal(IBUG68_MIRROR[IBUG68_MIRROR], np.arange(68))
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, (40, 50), dtype=np.uint8)
    s = rng.uniform(5, 35, (1, 68, 2))
    m_img, m_s = mirrored([img], s)
    assert m_img[0][3, 0] == img[3, 49]
    assert m_s[0, 45, 0] == pytest.approx(49 - s[0, 36, 0])
    back_img, back_s = mirrored(m_img, m_s)
    np.testing.assert_array_equal(back_img[0], img)
    np.testing.assert_allclose(back_s, s)
