"""The Review panel's animation moves the mouth where the coefficients are known: a subject with a face shape
model in the store (as reconstruction writes it), the truth's face PCA coefficients (the corpus's) and a joint
model's predicted ones drawn as per-frame shapes whose inner-lip opening follows the coefficients; a pose-only
run's prediction keeps the neutral face and alone says so on the frame."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("PySide6")
from test_evaluate import _motion  # noqa: E402

from capture.mean_face import mean_face_68  # noqa: E402
from learning.evaluate import Pair, evaluate_pairs  # noqa: E402
from tracking.markup import IBUG68  # noqa: E402

FPS = 59.94
STD_MM = np.array([3.0, 2.0])
LOWER_LIP = (56, 57, 58, 65, 66, 67)   # moved down (+y, head frame) by the first component: the mouth opens
BROWS = tuple(range(17, 27))           # moved up by the second


def _model() -> dict[str, np.ndarray]:
    """A two-component face model of the average face: mouth opening and brow raise (unit rows, mm std)."""
    mean = mean_face_68()
    comp = np.zeros((2, 68, 3))
    comp[0, list(LOWER_LIP), 1] = 1.0
    comp[1, list(BROWS), 1] = -1.0
    comp = comp.reshape(2, -1)
    comp /= np.linalg.norm(comp, axis=1, keepdims=True)
    return {"mean": mean, "components": comp, "std": STD_MM}


@pytest.fixture
def face_project(tmp_path):
    """A project whose subject A has a reconstructed reference and face shape model in the store."""
    from capture.project import Project, Take
    from capture.rig import dyadic_rig
    from capture.store import write_array

    p = Project.create(tmp_path / "proj", dyadic_rig())
    p.add_take(Take("T1", frames=10))
    p.save_config()
    m = _model()
    with p.store.transaction() as f:
        write_array(f, "/subjects/A/reference", m["mean"], units="mm, head frame", stage="reconstruct")
        for k in ("mean", "components", "std"):
            write_array(f, f"/subjects/A/shape_pca/{k}", m[k], units="-", stage="reconstruct")
    p.close()
    return p.root


def _pairs(rng, joint: bool) -> list[Pair]:
    """Three utterances with the corpus's face coefficients, and the run's own when it is a joint model."""
    out = []
    for i in range(3):
        n = 120
        t = _motion(n, rng)[:, :3]
        phase = np.arange(n) / FPS
        face = np.stack([1.5 * np.sin(2 * np.pi * 2.0 * phase) + 0.5, 0.3 * np.cos(phase)], axis=1)
        pred_face = 0.8 * face + 0.1 if joint else None
        out.append(Pair(uid=f"u{i}", truth=t, pred=t + 0.3 * _motion(n, rng)[:, :3], subject="A",
                        face_truth=face, face_pred=pred_face))
    return out


def _opening_mm(shapes: np.ndarray) -> np.ndarray:
    """Inner-lip opening (mm) per frame: inner top to inner bottom lip point of the iBUG mouth."""
    _, _, top, bottom = IBUG68.mouth_points()
    return np.linalg.norm(shapes[:, bottom] - shapes[:, top], axis=-1)


def _implied_opening_mm(coeffs: np.ndarray) -> np.ndarray:
    """The opening the coefficients imply, computed from the model's definition (not through the panel)."""
    _, _, top, bottom = IBUG68.mouth_points()
    mean = mean_face_68()
    down = STD_MM[0] * coeffs[:, 0] / np.sqrt(len(LOWER_LIP))        # mm each lower-lip point moves down
    gap = (mean[bottom] - mean[top])[None, :] + down[:, None] * np.array([0.0, 1.0, 0.0])
    return np.linalg.norm(gap, axis=1)


def test_mouth_moves_where_the_coefficients_are_known(window, qtbot, face_project):
    from app.gui.panels.review import POSE_ONLY

    assert window.open_project(face_project)
    review = window.panels["Review"]
    rng = np.random.default_rng(3)
    joint = _pairs(rng, joint=True)
    review.load_result("joint", evaluate_pairs(joint, fps=FPS), joint)
    review.tabs.setCurrentIndex(review.tabs.count() - 1)
    assert review.utt_list.currentRow() == 0
    truth_panel, pred_panel = review.anim_panels
    n = len(joint[0].truth)
    assert truth_panel.shapes.shape == pred_panel.shapes.shape == (n, 68, 3)
    for panel, coeffs in ((truth_panel, joint[0].face_truth), (pred_panel, joint[0].face_pred)):
        opening = _opening_mm(panel.shapes)
        np.testing.assert_allclose(opening, _implied_opening_mm(coeffs), atol=1e-9)
        assert np.ptp(opening) > 2.0                                  # the mouth opens and closes
        assert np.corrcoef(opening, coeffs[:, 0])[0, 1] > 0.99
    # the drawn (projected) lips move too, and no caption claims a neutral face
    _, _, top, bottom = IBUG68.mouth_points()
    uv = review.anim_scene.uv[0]
    px = np.linalg.norm(uv[:, bottom] - uv[:, top], axis=-1)
    assert np.ptp(px) > 1.0 and review.anim_captions == ["", ""] and review.anim_caption == ""
    px_map = review.anim_label.pixmap()
    assert px_map is not None and not px_map.isNull()

    # a pose-only run: the truth still moves its mouth, the prediction holds the neutral face and says so
    pose_only = _pairs(np.random.default_rng(3), joint=False)
    review.load_result("blstm", evaluate_pairs(pose_only, fps=FPS), pose_only)
    truth_panel, pred_panel = review.anim_panels
    assert truth_panel.shapes.ndim == 3 and np.ptp(_opening_mm(truth_panel.shapes)) > 2.0
    assert pred_panel.shapes.shape == (68, 3)
    assert review.anim_captions == ["", POSE_ONLY] and review.anim_caption == POSE_ONLY


def test_without_a_shape_model_both_sides_are_pose_only(window, qtbot, tmp_path):
    """Coefficients without the subject's shape model cannot be drawn: both panels are captioned."""
    from app.gui.panels.review import POSE_ONLY

    review = window.panels["Review"]
    pairs = _pairs(np.random.default_rng(4), joint=True)
    review.load_result("joint", evaluate_pairs(pairs, fps=FPS), pairs)
    assert [np.asarray(p.shapes).ndim for p in review.anim_panels] == [2, 2]
    assert review.anim_captions == [POSE_ONLY, POSE_ONLY]
