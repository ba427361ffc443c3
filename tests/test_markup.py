"""Markup as data: markup.toml round trip and refusals, the project's markup (declared, inferred, iBUG 68),
the 120-point mesh motion source, and every stage taking the markup from the project."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from capture.markup_io import MARKUP_FILE, read_markup, write_markup
from capture.synthetic import mesh120
from capture.synthetic.external import markup_from_motion
from geometry.errors import InputError
from tracking.markup import IBUG68, Markup, markup_for, project_markup


@pytest.fixture(scope="module")
def motion120() -> dict[str, np.ndarray]:
    """A 5 s, 120-point motion source."""
    return mesh120.make_motion(seed=1, seconds=5.0)


def _areas(p: np.ndarray) -> np.ndarray:
    """Areas of triangles (K, 3, 2)."""
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    return 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def test_ibug68_is_data(tmp_path):
    perm = IBUG68.mirror_permutation()
    assert perm[36] == 45 and perm[8] == 8 and perm[48] == 54 and perm[65] == 67
    np.testing.assert_array_equal(perm[perm], np.arange(68))
    assert IBUG68.stable_points == (27, 28, 29, 30, 36, 39, 42, 45)
    assert IBUG68.detector_points == tuple(range(68))
    path = write_markup(tmp_path / MARKUP_FILE, IBUG68.to_dict())
    assert Markup.from_dict(read_markup(path)) == IBUG68


def test_motion_markup_round_trips_through_toml(tmp_path, motion120):
    d = markup_from_motion(motion120)
    assert d["n_points"] == 120 and len(d["point_names"]) == 120
    path = write_markup(tmp_path / MARKUP_FILE, d)
    m = Markup.from_dict(read_markup(path))
    assert m.n_points == 120 and m.point_names[36] == "right_eye_0" and m.point_names[-1] == "chin_low"
    assert m.mirror_pairs == tuple(map(tuple, motion120["mirror_pairs"].tolist()))
    np.testing.assert_array_equal(m.mesh(np.zeros((120, 2))), motion120["triangles"])
    assert m.groups["inner_lip"] == (60, 68) and m.groups["extra_midline"][1] == 120
    assert m.stable_points == tuple(motion120["stable_points"].tolist())


def test_bad_markup_files_are_refused(tmp_path):
    path = tmp_path / MARKUP_FILE
    path.write_text('name = "x"\nn_points = 5\nmirror_pairs = [[0, 7]]\n')
    with pytest.raises(InputError, match="mirror_pairs indexes a point outside 0..4") as e:
        read_markup(path)
    assert str(path) in str(e.value)
    path.write_text('name = "x"\nn_points = 3\npoint_names = ["a", "a", "b"]\n')
    with pytest.raises(InputError, match="distinct"):
        read_markup(path)
    path.write_text('name = "x"\nn_points = = 3\n')
    with pytest.raises(InputError, match="does not parse"):
        read_markup(path)
    path.write_text('name = "x"\nn_points = 4\ngroups = {a = [3, 2]}\n')
    with pytest.raises(InputError, match="group a"):
        read_markup(path)


def test_mesh_without_triangles_is_the_delaunay_of_the_mean_shape():
    xy = np.array([[0, 0], [10, 0], [0, 10], [10, 10], [5, 4]], float)
    tri = Markup("five", 5).mesh(xy)
    area = _areas(xy[tri])
    assert len(tri) == 4 and area.sum() == pytest.approx(100.0)  # the convex hull, tiled once
    assert list(Markup("five", 5).point_groups()) == ["points"]


def test_project_markup_declared_inferred_or_ibug(small_project, caplog):
    from tracking.annotations import annotate

    assert small_project.markup() is None and project_markup(small_project) is IBUG68
    annotate(small_project, "T01", "A_left", 3, np.random.default_rng(0).uniform(5, 40, (120, 2)), 90)
    small_project.checkpoint()
    with caplog.at_level(logging.WARNING, logger="capture.markup_io"):
        m = project_markup(small_project)
    assert m.n_points == 120 and m.name == "inferred120" and "inferred from the annotations of A_left" in caplog.text
    assert markup_for(small_project, 68) is IBUG68  # another count: the built-in scheme of that count
    write_markup(small_project.root / MARKUP_FILE, {"name": "face120", "n_points": 120, "stable_points": [1, 2, 3]})
    assert project_markup(small_project).name == "face120"
    from app.jobs.reconstruct import markup_stable_points
    assert markup_stable_points(small_project, 120) == [1, 2, 3]
    assert markup_stable_points(small_project, 68) == list(IBUG68.stable_points)


def test_mesh120_motion_is_a_face_that_moves_like_one(motion120):
    s, tri = motion120["shapes"], motion120["triangles"]
    T = len(s)
    assert s.shape == (T, 120, 3) and motion120["rotation"].shape == (T, 3)
    assert len(motion120["audio"]) >= T / mesh120.FPS * 16000 * 0.99
    mean = s.mean(0)
    pairs = motion120["mirror_pairs"]
    assert len(pairs) == 29 + 23
    err = np.linalg.norm(mean[pairs[:, 0]] * [-1, 1, 1] - mean[pairs[:, 1]], axis=1)
    assert err.max() < 1.0  # mirror pairs are mirror images of each other
    assert (mean[pairs[:, 0], 0] < mean[pairs[:, 1], 0]).all()  # the first of a pair is on the right
    assert set(np.unique(tri)) == set(range(120))  # every point is on the mesh
    assert _areas(mean[:, :2][tri]).min() > 0.5
    rms = np.sqrt(((s - s.mean(0)) ** 2).sum(-1).mean(0))  # every point moves, a little or with the jaw
    assert rms.min() > 0.25 and np.median(rms) < 1.5
    jaw = motion120["point_names"].tolist().index("outer_lip_9")  # lower lip centre moves with speech
    assert rms[jaw] > 2.0
    assert 1.0 < motion120["rotation"][:, 0].std() < 12.0  # nods of a speaker (thesis ~6 deg)


def test_stages_track_and_reconstruct_a_120_point_mesh(tmp_path, capsys):
    """`headpose demo --motion` with a 120-point mesh: tracking and reconstruction recover the file's pose."""
    import json

    from app.cli import main
    from capture.project import Project

    path = mesh120.write_motion(tmp_path / "mesh120.npz", seed=2, seconds=2.0)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--size", "tiny", "--motion", str(path),
                 "--stages", "tracking,reconstruction", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    sc = res["scores"]
    mo = sc["motion"]
    assert mo["points"] == 120 and mo["markup"] == "motion120"
    assert mo["export_points"] == 120 and mo["shape3d_points"] == 120
    for axis in ("nod", "yaw", "roll"):
        assert mo[f"pose_err_deg_{axis}"] < 1.0
    assert sc["tracking"]["landmark_err_px_mean"] < 1.0
    project = Project.open(out)
    assert project_markup(project).n_points == 120
    exported = np.load(out / "exports" / f"M01_{project.config.rig.camera_names('A')[0]}.npz")
    assert exported["landmarks_px"].shape[1:] == (120, 2)
    assert exported["point_names"].tolist() == mesh120.point_names() and str(exported["markup"]) == "motion120"


def test_declared_markup_drives_import_proposals_and_the_tracking_session(small_project, tmp_path):
    from app.jobs.annotate import import_landmarks, propose
    from app.jobs.base import JobContext
    from app.jobs.tracking_session import TrackingSession
    from tracking.markup import write_pts

    write_markup(small_project.root / MARKUP_FILE, {"name": "face120", "n_points": 120,
                                                    "detector_points": list(range(68)) + [-1] * 52})
    session = TrackingSession(small_project, "T01", "A")
    assert session.streams["A_left"].landmarks.shape == (90, 120, 2)  # nothing tracked yet: the markup's count
    rng = np.random.default_rng(0)
    pts = rng.uniform(5, 40, (120, 2))
    write_pts(tmp_path / "frame_0004.pts", pts)
    summary = import_landmarks(JobContext(), small_project, "T01", "A_left", str(tmp_path / "frame_*.pts"))
    assert summary["imported"] == 1
    small_project.checkpoint()
    from tracking.annotations import collect
    np.testing.assert_allclose(collect(small_project, "A_left").landmarks[0], pts, atol=1e-3)
    write_pts(tmp_path / "frame_0007.pts", pts[:68])
    with pytest.raises(InputError, match="68 points but the face120 markup has 120"):
        import_landmarks(JobContext(), small_project, "T01", "A_left", str(tmp_path / "frame_0007.pts"))
    with pytest.raises(InputError, match="does not give every point of the face120 markup"):
        propose(JobContext(), small_project, "T01", "A_left", 2)


def test_motion_utterances_become_speaker_rows(tmp_path, motion120):
    from capture.synthetic.external import load_motion
    from capture.synthetic.generate import generate

    path = tmp_path / "m.npz"
    np.savez(path, **{**motion120, "utterances": np.array([[1.0, 0.5]])})
    with pytest.raises(InputError, match="utterances"):
        load_motion(path)
    np.savez(path, **motion120)
    project = generate(tmp_path / "p", size="tiny", motion=path, render=False)
    from capture.utterances import read_table

    rows = [r for r in read_table(project.store) if r["subject"] == "A" and r["role"] == "speaker"]
    assert len(rows) == len(motion120["utterances"]) >= 2
    np.testing.assert_allclose([(r["start_s"], r["end_s"]) for r in rows], motion120["utterances"])
    assert project_markup(project).n_points == 120
