"""The synthetic demo rig: geometry, rendering, motion statistics, audio and determinism against its truth."""

from __future__ import annotations

import importlib

import cv2
import numpy as np
import pytest

from capture.groundtruth import GT_FILE, load
from capture.media import VideoReader, read_audio
from capture.project import Project
from capture.synthetic import generate
from capture.synthetic.motion import (
    THESIS_STATS,
    backchannel_frames,
    band,
    head_pose,
    smooth_noise,
    speech_level_db,
    zscore_voiced,
)
from capture.textgrid import read_textgrid
from capture.utterances import listener_rows, read_table, role_frames

gen_module = importlib.import_module("capture.synthetic.generate")
FPS = 60000 / 1001


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """One tiny project, generated once for the module."""
    root = tmp_path_factory.mktemp("synth") / "tiny"
    generate(root, size="tiny", seed=0)
    return Project.open(root)


@pytest.fixture(scope="module")
def gt(tiny):
    return load(tiny.root)


def test_project_is_complete(tiny, gt):
    take = tiny.config.takes["T01"]
    assert sorted(take.cameras) == sorted(tiny.config.rig.camera_names())
    assert set(take.audio) == {"A", "B"}
    for ref in take.cameras.values():
        with VideoReader(tiny.resolve(ref.path)) as r:
            assert len(r) == take.frames - ref.offset_frames
            assert r.size == (180, 320)
            assert r.start_timecode == ref.start_timecode
    offsets = {ref.offset_frames for ref in take.cameras.values()}
    assert min(offsets) == 0 and len(offsets) > 1  # deliberate, different stream offsets
    assert len(tiny.config.calibration_media) == 6
    rows = read_table(tiny.store)
    speakers = [r["subject"] for r in rows if r["role"] == "speaker"]
    assert speakers == ["A", "B", "A", "B"]
    assert any(r["excluded"] for r in rows) and any(r["neutral"] for r in rows)


def test_saved_3d_projects_onto_saved_2d(gt):
    worst = 0.0
    for take in gt.takes:
        for cam, c in gt.cameras.items():
            subject = cam.split("_")[0]
            uv = c.project(gt.shape3d_world[take][subject])
            vis = gt.visible[take][cam]
            assert vis.sum() > 1000
            d = np.linalg.norm(uv - gt.landmarks2d[take][cam], axis=-1)[vis]
            worst = max(worst, float(d.max()))
            assert np.all(np.isnan(gt.landmarks2d[take][cam][~vis]))
    assert worst < 0.01


def test_head_frame_and_pose_reproduce_world_shapes(gt):
    from geometry.rotations import euler_to_matrix

    for s in gt.subjects:
        R_s, t_s = gt.seats[s]
        pose = gt.pose["T01"][s]
        head = gt.shape3d_head["T01"][s]
        world = np.einsum("ij,tjk,tvk->tvi", R_s, euler_to_matrix(pose[:, :3]), head)
        world += (pose[:, 3:] @ R_s.T + t_s)[:, None]
        assert np.abs(world - gt.shape3d_world["T01"][s]).max() < 1e-6
        assert np.allclose(gt.shape3d_head["T01"][s][0], gt.reference_shape[s], atol=1e-9)  # neutral hold
    assert np.linalg.norm(gt.reference_shape["A"] - gt.reference_shape["B"], axis=1).mean() > 2.0


def test_marker_dots_painted_at_landmarks(tiny, gt):
    hits, total = 0, 0
    for cam in ("A_centre", "A_left", "B_right"):
        ref = tiny.config.takes["T01"].cameras[cam]
        with VideoReader(tiny.resolve(ref.path)) as r:
            for f in range(ref.offset_frames, gt.frames["T01"], 41):
                img = r.frame(f - ref.offset_frames).astype(int)
                pts = np.round(gt.landmarks2d["T01"][cam][f][gt.visible["T01"][cam][f]]).astype(int)
                b, g, red = img[pts[:, 1], pts[:, 0]].T
                hits += int(np.sum((b - red > 40) & (b - g > 40)))
                total += len(pts)
                # off the face the background is not dot coloured
                bg = img[5, 5]
                assert not (bg[0] - bg[2] > 40 and bg[0] - bg[1] > 40)
    assert total > 300 and hits / total > 0.97


def test_occlusion_and_leaving_frame_are_marked(gt):
    occ = gt.occluded["T01"]["A_centre"]
    assert occ.any() and not occ[:30].any()
    assert not gt.visible["T01"]["A_centre"][occ].all()
    out = ~gt.in_frame["T01"]["B_centre"]
    assert out.any() and out[-10:].all()  # B leans out of frame at the end
    assert gt.visible["T01"]["B_centre"][-1].sum() < 20


def test_pose_stats_in_thesis_ranges(tiny):
    from app.demo.truth import demo_truth
    from app.jobs.info import summarize

    stats = summarize(tiny, demo_truth(tiny))["pose_stats"]
    for s in ("A", "B"):
        for role in ("speaker", "listener"):
            ref = THESIS_STATS[s][role]
            for i, ax in enumerate(("nod", "yaw", "roll")):
                st = stats[s][role][ax]
                assert ref["min"][i] <= st["min"] and st["max"] <= ref["max"][i]
                assert abs(st["mean"]) < 1.0
                assert 0.75 * ref["std"][i] < st["std"] < 1.25 * ref["std"][i]
            assert stats[s][role]["tx"]["std"] < 30
    speaking_a = sum(stats["A"]["speaker"][a]["std"] for a in ("nod", "yaw", "roll"))
    speaking_b = sum(stats["B"]["speaker"][a]["std"] for a in ("nod", "yaw", "roll"))
    assert speaking_a > speaking_b  # subject A is the more dynamic


def _long_speaking_take(seconds: float = 120.0, seed: int = 3):
    """Pose of one subject over a long take of 3 s utterances with 1 s pauses, from made-up pitch and loudness."""
    rng = np.random.default_rng(seed)
    n = int(seconds * FPS)
    t = np.arange(n) / FPS
    speaking = (t % 4.0) < 3.0
    voiced = speaking & (smooth_noise(rng, n, FPS, 4.0) > -0.5)
    f0 = np.where(voiced, 120 * np.exp(0.15 * smooth_noise(rng, n, FPS, 2.0)), 0.0)
    energy = np.where(speaking, np.exp(0.5 * smooth_noise(rng, n, FPS, 3.0)), 0.01)
    off = np.zeros(n, bool)
    pose, _ = head_pose(rng, FPS, "A", speaking, off, f0, energy, np.zeros(n), off, off, np.zeros(n))
    inner = speaking & np.roll(speaking, 12) & np.roll(speaking, -12)  # away from the onsets and ends
    loud = band(speech_level_db(energy, speaking), FPS)
    pitch = band(zscore_voiced(f0), FPS)
    return pose[inner], loud[inner], pitch[inner]


def test_speaker_head_follows_own_voice():
    """Speaking nod follows the band-passed loudness, roll the band-passed pitch (what the models can learn)."""
    pose, loud, pitch = _long_speaking_take()
    r = lambda a, b: np.corrcoef(a, b)[0, 1]  # noqa: E731
    assert r(pose[:, 0], loud) > 0.85
    assert r(pose[:, 2], pitch) > 0.25
    assert abs(r(pose[:, 1], loud)) < 0.2 and abs(r(pose[:, 1], pitch)) < 0.2  # yaw is speech-independent


def test_yaw_and_roll_correlated():
    pose, _, _ = _long_speaking_take()
    assert np.corrcoef(pose[:, 1], pose[:, 2])[0, 1] > 0.5


def test_backchannel_rule():
    n = 240
    f0 = np.full(n, 150.0)
    speaking = np.zeros(n, bool)
    speaking[:200] = True
    f0[60:70] = 90.0  # 10 frames (~167 ms) low, after 1 s of speech
    f0[80:90] = 90.0  # again, but inside the refractory 800 ms of the first feedback
    f0[150:153] = 90.0  # too short (50 ms)
    fires = backchannel_frames(f0, speaking, FPS)
    assert fires == [65 + 42]  # detected at 100 ms into the low region, fed back 700 ms later
    early = f0.copy()
    early[:] = 150.0
    early[10:20] = 90.0  # before 700 ms of speech
    assert backchannel_frames(early, speaking, FPS) == []


def test_listener_nods_follow_speaker_pitch(gt):
    bc = {s: gt.backchannels[t][s] for t in gt.takes for s in gt.subjects}
    other = {"A": "B", "B": "A"}
    for s, frames in bc.items():
        assert np.array_equal(frames, backchannel_frames(
            gt.f0_hz["T01"][other[s]],
            role_frames(gt.utterances, "T01", other[s], "speaker", gt.frames["T01"]), FPS))


def test_textgrid_and_audio(tiny, gt):
    take = tiny.config.takes["T01"]
    for s in ("A", "B"):
        lead = -take.audio[s].info["truth_offset_s"]
        tg = read_textgrid(tiny.root / "media" / "T01" / f"{s}.TextGrid")
        phones = [p for p in tg.tiers["phones"] if p[2] not in ("", "sil")]
        truth = [p for p in gt.phones["T01"][s] if p[2] != "sil"]
        assert [p[2] for p in phones] == [p[2] for p in truth]
        assert abs(phones[0][0] - lead - truth[0][0]) < 1e-3
        assert all(lab[-1].isdigit() for _, _, lab in truth if lab[0] in "AEIOU")
        import soundfile as sf

        assert sf.info(str(tiny.resolve(take.audio[s].path))).samplerate == 44100
        mic, rate = read_audio(tiny.resolve(take.audio[s].path))
        a = int(round(lead * rate))
        mic = mic[a:a + len(gt.audio["T01"][s])]
        own = np.corrcoef(mic, gt.audio["T01"][s][: len(mic)])[0, 1]
        other = np.corrcoef(mic, gt.audio["T01"]["B" if s == "A" else "A"][: len(mic)])[0, 1]
        assert own > 0.8 and 0.02 < other < own / 2  # own voice dominant, a little bleed


def test_calibration_clip_corners_match_truth(tiny, gt):
    errs = []
    for cam in ("A_left", "B_centre", "B_right"):
        c = gt.calibration[cam]
        clean = np.nonzero(c["in_view"] & (c["faults"] == 0))[0]
        assert len(clean) > 20
        assert (c["faults"] & 8).any()  # some glare
        with VideoReader(tiny.resolve(tiny.config.calibration_media[cam].path)) as r:
            for f in clean[:: max(1, len(clean) // 4)][:4]:
                g = cv2.cvtColor(r.frame(int(f)), cv2.COLOR_BGR2GRAY)
                ok, cor = cv2.findChessboardCornersSB(g, (9, 5))
                if ok:
                    d = np.linalg.norm(cor.reshape(-1, 1, 2) - c["corners"][f][None], axis=-1).min(1)
                    errs.append(d.mean())
    assert len(errs) >= 6 and np.median(errs) < 0.5


def test_scorers_on_truth_and_perturbations(gt):
    cams = {k: v for k, v in gt.cameras.items()}
    from app.demo.scoring.calibration import calibration_errors
    from app.demo.scoring.reconstruction import pose_errors
    from app.demo.scoring.tracking import landmark_errors

    sc = calibration_errors(gt, cams)
    assert sc["fx_err_pct_max"] == 0 and sc["pair_rot_err_deg_max"] < 1e-4
    from geometry.camera import Camera

    c = cams["A_left"]
    cams["A_left"] = Camera(c.name, c.K * [[1.01], [1.0], [1]], c.dist, c.R, c.t, c.width, c.height)
    assert abs(calibration_errors(gt, cams)["fx_err_pct_max"] - 1.0) < 1e-6
    lm = gt.landmarks2d["T01"]["A_centre"] + [3.0, 4.0]
    assert abs(landmark_errors(gt, "T01", "A_centre", lm)["mean_px"] - 5.0) < 1e-9
    pose = gt.pose["T01"]["A"] + [1, 0, 0, 0, 0, 0]
    assert abs(pose_errors(gt, "T01", "A", pose)["nod_rmse"] - 1.0) < 1e-9
    assert pose_errors(gt, "T01", "A", pose, remove_mean=True)["nod_rmse"] < 1e-9


def test_listener_rows_derived_from_speakers():
    rows = [{"id": "T01-u01", "take": "T01", "subject": "A", "role": "speaker", "voice": "A",
             "start_frame": 10, "end_frame": 50, "excluded": False, "neutral": False},
            {"id": "T01-c01", "take": "T01", "subject": "B", "role": "chatter", "voice": "B",
             "start_frame": 60, "end_frame": 70, "excluded": True, "neutral": False}]
    out = listener_rows(rows, ["A", "B"])
    assert len(out) == 1 and out[0]["subject"] == "B" and out[0]["voice"] == "A"
    assert (out[0]["start_frame"], out[0]["end_frame"]) == (10, 50)


def test_same_seed_identical_truth_other_seed_differs(tiny, tmp_path):
    gen_module.generate(tmp_path / "again", size="tiny", seed=0, render=False)
    assert (tmp_path / "again" / GT_FILE).read_bytes() == (tiny.root / GT_FILE).read_bytes()
    gen_module.generate(tmp_path / "other", size="tiny", seed=1, render=False)
    other = load(tmp_path / "other")
    ours = load(tiny.root)
    n = min(other.frames["T01"], ours.frames["T01"])
    assert np.abs(other.pose["T01"]["A"][:n, :3] - ours.pose["T01"]["A"][:n, :3]).max() > 1.0


def test_refuses_existing_project_and_unknown_size(tiny, tmp_path):
    from geometry.errors import InputError

    with pytest.raises(InputError, match="already exists"):
        generate(tiny.root, size="tiny")
    with pytest.raises(InputError, match="unknown demo size"):
        generate(tmp_path / "x", size="huge")


def test_external_motion_any_point_count(tmp_path):
    rng = np.random.default_rng(3)
    T, M = 90, 30
    base = np.column_stack([rng.uniform(-60, 60, M), rng.uniform(-70, 70, M), rng.uniform(-30, 10, M)])
    shapes = base[None] + rng.normal(0, 0.5, (T, M, 3))
    rot = np.column_stack([5 * np.sin(np.arange(T) / 9), np.zeros(T), np.zeros(T)])
    path = tmp_path / "motion.npz"
    np.savez(path, shapes=shapes, rotation=rot, translation=np.zeros((T, 3)), audio=np.zeros(T * 267, np.float32))
    gen_module.generate(tmp_path / "ext", size="tiny", seed=0, motion=path, render=False)
    ext = load(tmp_path / "ext")
    assert ext.takes == ["M01"] and ext.landmarks2d["M01"]["A_centre"].shape == (T, M, 2)
    assert np.allclose(ext.pose["M01"]["A"][:, :3], rot)
    cam = ext.cameras["A_centre"]
    d = np.linalg.norm(cam.project(ext.shape3d_world["M01"]["A"]) - ext.landmarks2d["M01"]["A_centre"], axis=-1)
    assert np.nanmax(d) < 0.01 and np.isfinite(d).sum() > T * M // 2


def test_bad_motion_file_is_refused(tmp_path):
    from geometry.errors import InputError

    path = tmp_path / "bad.npz"
    np.savez(path, shapes=np.zeros((10, 5, 3)), rotation=np.zeros((9, 3)), translation=np.zeros((10, 3)),
             audio=np.zeros(100))
    with pytest.raises(InputError, match="disagree"):
        gen_module.generate(tmp_path / "p", size="tiny", motion=path, render=False)
    np.savez(path, shapes=np.zeros((10, 5, 3)))
    with pytest.raises(InputError, match="lacks"):
        gen_module.generate(tmp_path / "q", size="tiny", motion=path, render=False)
    assert not (tmp_path / "p").exists() and not (tmp_path / "q").exists()
