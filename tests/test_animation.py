"""The animation export: a real .mp4 with video + audio, read back with PyAV; geometry of the projection."""

from __future__ import annotations

import av
import numpy as np
import pytest

from capture.animation import Panel, front_camera, posed_points, write_animation


def _face() -> np.ndarray:
    """A crude 68-point face in a head frame (mm): x right, y down, z towards the viewer (nose out)."""
    rng = np.random.default_rng(0)
    ang = np.linspace(-1.2, 1.2, 17)
    jaw = np.stack([70 * np.sin(ang), 60 * np.cos(ang) + 10, -30 * np.cos(ang)], 1)
    rest = rng.uniform([-50, -60, 0], [50, 50, 20], size=(51, 3))
    pts = np.concatenate([jaw, rest])
    pts[27] = [0, -40, 20]    # nose bridge
    pts[30] = [0, 0, 45]      # nose tip
    return pts


def test_posed_points_and_front_camera():
    ref = _face()
    pose = np.zeros((2, 6))
    pose[1, :3] = [0, 90, 0]
    pose[1, 3:] = [10, 0, 0]
    w = posed_points(ref, pose)
    assert np.allclose(w[0], ref)
    # yaw 90° about y sends +z (nose) to +x, then +10 mm in x
    assert np.allclose(w[1, 30], [45 + 10, 0, 0], atol=1e-9)
    cam = front_camera(ref, 320, 360)
    uv = cam.project(ref)
    assert cam.depth(ref[30]) < cam.depth(ref).mean()          # the nose is towards the camera
    assert uv[8, 1] > uv[27, 1]                                 # chin below the nose bridge in the image
    assert np.all((uv > 0) & (uv < [320, 360]))                 # the face fits in the frame


def test_export_plays_with_audio(tmp_path):
    ref = _face()
    fps, n, rate = 59.94, 90, 16000
    t = np.arange(n) / fps
    truth = np.zeros((n, 6))
    truth[:, 0] = 8 * np.sin(2 * np.pi * t)
    pred = truth * 0.5
    audio = 0.3 * np.sin(2 * np.pi * 220 * np.arange(int(n / fps * rate)) / rate)
    info = write_animation(tmp_path / "a.mp4", [Panel("truth", truth, ref), Panel("prediction", pred, ref)],
                           ref, audio=audio, audio_rate_hz=rate, fps=fps, size=(160, 180))
    assert info["frames"] == n
    with av.open(str(tmp_path / "a.mp4")) as c:
        vs, aus = c.streams.video[0], c.streams.audio[0]
        assert vs.codec_context.name == "h264" and aus.codec_context.name == "aac"
        assert (vs.codec_context.width, vs.codec_context.height) == (320, 180)
        rate_v = float(vs.average_rate)
        duration_s = c.duration / av.time_base
        frames = [f for f in c.decode(video=0)]
    assert len(frames) == n
    assert rate_v == pytest.approx(60000 / 1001, rel=1e-4)
    assert duration_s == pytest.approx(n / fps, abs=0.1)
    with av.open(str(tmp_path / "a.mp4")) as c:
        samples = sum(f.samples for f in c.decode(audio=0))
        rate_read = c.streams.audio[0].sample_rate
    assert samples / rate_read == pytest.approx(n / fps, abs=0.08)   # AAC pads up to one 1024-sample frame
    # the two panels differ (the prediction nods less) and the mesh is drawn (not a blank frame)
    img = frames[n // 4].to_ndarray(format="bgr24")
    left, right = img[:, :160], img[:, 160:]
    assert (left < 200).any() and np.abs(left.astype(int) - right.astype(int)).sum() > 1000


def test_a_120_point_mesh_faces_the_camera_like_its_ibug_part():
    """Another markup has no named nose or chin: the generic facing (nose out of the plane, y down) agrees with
    the iBUG one computed on the mesh's own first 68 points."""
    from capture.animation import _facing
    from capture.synthetic.mesh120 import make_motion

    shapes = make_motion(seed=3, seconds=1.0)["shapes"]
    for ref in (shapes[0], shapes[-1]):
        _, n120, d120 = _facing(ref)
        _, n68, d68 = _facing(ref[:68])
        assert n120 @ n68 > 0.98 and d120 @ d68 > 0.95


def test_no_drawn_triangle_is_longer_than_the_markups_mesh_allows():
    """The animation's mesh of the average face: every edge (mm, on the reference shape) at most the longest
    edge of the markup's own mesh (iBUG 68 defines none: the Delaunay of its mean shape), the hull's slivers
    across the forehead dropped, every landmark still drawn; a markup with its own triangles gets exactly
    those (through the Review panel's read model, app.jobs.evaluate.mesh_triangles)."""
    from dataclasses import replace
    from types import SimpleNamespace

    from app.jobs.evaluate import mesh_triangles
    from capture.animation import Panel, animation_scene, mesh_edges
    from capture.mean_face import mean_face_68
    from tracking.markup import IBUG68

    ref = mean_face_68()

    def longest_mm(edges: np.ndarray) -> float:
        return float(np.linalg.norm(ref[edges[:, 0]] - ref[edges[:, 1]], axis=1).max())

    pose = np.zeros((4, 3))
    scene = animation_scene([Panel("a", pose, ref)], ref)
    own = mesh_edges(IBUG68.mesh(ref[:, :2]))
    assert longest_mm(scene.edges) <= longest_mm(own)
    front = ref[:, :2]                          # as the camera sees it: the brow-to-brow sliver is gone
    assert np.linalg.norm(front[scene.edges[:, 0]] - front[scene.edges[:, 1]], axis=1).max() < \
        np.linalg.norm(front[own[:, 0]] - front[own[:, 1]], axis=1).max() - 5.0
    assert set(scene.edges.ravel().tolist()) == set(range(68))
    tris = tuple(tuple(int(i) for i in t) for t in IBUG68.mesh(ref[:, :2])[::2])
    marked = replace(IBUG68, triangles=tris)
    project = SimpleNamespace(markup=lambda: marked.to_dict())
    given = mesh_triangles(project, 68)
    assert given is not None and mesh_triangles(project, 120) is None and mesh_triangles(None, 68) is None
    drawn = animation_scene([Panel("a", pose, ref)], ref, triangles=given).edges
    assert np.array_equal(drawn, mesh_edges(np.asarray(tris)))
