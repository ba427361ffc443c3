"""Generic 3-D face models per markup, for monocular pose when no subject-specific model exists.

iBUG 68: no licensed 3-D face scan data is available to the project offline, so the model is derived from
the project's own synthetic head (capture/mean_face.py's average face, capture/synthetic/face.py's per-person
proportion ranges and jaw/lip/brow/blink deformations): GENERIC_SUBJECTS faces with randomly drawn proportions, each
in GENERIC_POSES_PER_SUBJECT random expressions, give the reference (their mean) and a shape PCA (identity and
expression together). Deterministic (fixed seeds): built once per process in a few milliseconds, nothing is
downloaded or shipped as a binary. It is an engineered average face, not a measured one (docs/landmarks.md).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from geometry.errors import InputError
from geometry.face_model import FaceModel, from_people

GENERIC_SUBJECTS = 40
GENERIC_POSES_PER_SUBJECT = 12
GENERIC_SEED = 68


def _person(rng: np.random.Generator) -> np.ndarray:
    """One person's neutral 68 points (68, 3) mm: the average face with proportions drawn over the ranges the
    synthetic demo faces use (capture/synthetic/face.make_face: face size, nose, eyes, mouth, jaw, chin)."""
    from capture.mean_face import template_depth_mm, template_xy_mm

    xy = template_xy_mm()
    sx, sy = rng.uniform(0.9, 1.1), rng.uniform(0.92, 1.08)
    pts = np.column_stack([xy[:, 0] * sx, xy[:, 1] * sy, template_depth_mm(xy)])
    pts[27:36, 2] -= rng.uniform(-4, 6)
    pts[27:31, 1] *= rng.uniform(0.92, 1.08)
    pts[36:48, 0] *= rng.uniform(0.94, 1.06)
    pts[48:68, 0] *= rng.uniform(0.9, 1.12)
    pts[:17, 0] *= rng.uniform(0.92, 1.06)
    pts[5:12, 1] += rng.uniform(-5, 6)
    return pts - pts.mean(0)


@lru_cache(maxsize=4)
def _ibug68() -> FaceModel:
    """The generic iBUG 68 model (see module doc): identity from the people's neutral faces, expressions
    from their deformations, kept apart (geometry.face_model.from_people)."""
    from capture.synthetic.face import DEFORM_NAMES, deformation_basis

    rng = np.random.default_rng(GENERIC_SEED)
    neutral, expression = [], []
    for _ in range(GENERIC_SUBJECTS):
        verts = _person(rng)
        params = rng.uniform(0, 1, (GENERIC_POSES_PER_SUBJECT, len(DEFORM_NAMES))) ** 2
        neutral.append(verts)
        expression.append(np.einsum("tk,kvc->tvc", params, deformation_basis(verts)))
    return from_people(np.stack(neutral), np.concatenate(expression),
                       source="generic ibug68 (synthetic average face, tracking/face_models.py)")


GENERIC = {"ibug68": _ibug68}


def generic_model(markup: str = "ibug68") -> FaceModel:
    """The generic face model of a markup by name; InputError for a markup without one."""
    if markup not in GENERIC:
        raise InputError(f"no generic 3-D face model for the {markup} markup",
                         hint=f"give a model .npz (--model) from a two-view reconstruction; generic models: "
                              f"{', '.join(GENERIC)}")
    return GENERIC[markup]()


def has_generic(markup: str) -> bool:
    """Whether a markup has a generic model."""
    return markup in GENERIC
