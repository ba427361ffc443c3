"""One synthetic take as arrays: vignette timeline, speech, head motion, shapes and per-camera truth.

A take is a vignette: a neutral hold, then four utterances alternating A -> B -> A -> B with pauses, some
excluded chatter, and a tail; a hand occludes one subject's face in some takes and the other subject leans
out of frame in the tail of others. Everything here is computed (vectorised over frames); nothing is
written. Frame f of the take is at time f / fps on the take clock.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from capture.synthetic import motion, speech
from capture.synthetic.face import N_LANDMARKS, Face
from capture.synthetic.render import convex_hulls, hand_outline, inside_convex, oriented_triangles, vertex_normals
from geometry.camera import Camera
from geometry.rotations import euler_to_matrix

NEUTRAL_S = 0.8


@dataclass
class SubjectTruth:
    """Per-subject arrays of one take (T frames)."""

    pose: np.ndarray  # T x 6 (deg, mm) in the seat frame
    params: np.ndarray  # T x len(DEFORM_NAMES)
    verts_head: np.ndarray  # T x V x 3 mm
    verts_world: np.ndarray  # T x V x 3 mm
    normals_world: np.ndarray  # T x V x 3
    head_R: np.ndarray  # T x 3 x 3 head -> world
    head_t: np.ndarray  # T x 3 mm
    hand: np.ndarray  # T (0..1 raise)
    hand_world: np.ndarray | None  # T x P x 3
    lean: np.ndarray  # T (0..1)
    f0: np.ndarray  # T Hz (own voice)
    energy: np.ndarray  # T RMS (own voice)
    backchannels: list[int]
    audio: np.ndarray  # clean voice track, take clock, 16 kHz
    phones: list[tuple[float, float, str]]
    words: list[tuple[float, float, str]]


@dataclass
class CameraTruth:
    """Per-camera arrays of one take."""

    uv: np.ndarray  # T x V x 2 px (all mesh vertices)
    visible: np.ndarray  # T x 68
    occluded: np.ndarray  # T bool (the hand covers a landmark)
    in_frame: np.ndarray  # T bool (all 68 landmarks inside the image)
    recorded: np.ndarray  # T bool (the camera was running)
    offset_frames: int
    n_landmarks: int = N_LANDMARKS
    hand_px: list | None = None


@dataclass
class TakeTruth:
    """A whole take."""

    name: str
    index: int
    frames: int
    rows: list[dict]
    subjects: dict[str, SubjectTruth] = field(default_factory=dict)
    cameras: dict[str, CameraTruth] = field(default_factory=dict)
    occlusion: dict[str, tuple[int, int]] = field(default_factory=dict)
    leave: dict[str, tuple[int, int]] = field(default_factory=dict)


def timeline(rng: np.random.Generator, take: str, index: int, subjects: list[str], voices: dict,
             texts: list[str], chatter: bool, tail_s: float, fps: float, gap_s: tuple[float, float] = (0.35, 0.6),
             neutral_s: float = NEUTRAL_S) -> tuple[list[dict], dict, float]:
    """Utterance rows, {row id: Utterance} and the take's length in seconds."""
    t = neutral_s
    rows: list[dict] = []
    utts: dict[str, speech.Utterance] = {}
    order = [subjects[i % len(subjects)] for i in range(len(texts))]
    for s in subjects:
        rows.append(_row(f"{take}-n01", take, s, "neutral", s, 0.0, neutral_s, "", "", fps, neutral=True))
    for k, (s, text) in enumerate(zip(order, texts)):
        u = speech.synthesize(text, voices[s], rng)
        uid = f"{take}-u{k + 1:02d}"
        scene = f"{s}-{index + 1:02d}-{abs(hash_text(text)) % 10000:04d}"
        rows.append(_row(uid, take, s, "speaker", s, t, t + u.duration_s, text, scene, fps))
        utts[uid] = u
        t += u.duration_s + rng.uniform(*gap_s)
        if chatter and k == 1:
            who = order[k]
            c = speech.synthesize("yeah right", speech.Voice(voices[who].f0_hz * 1.1, voices[who].formant_scale,
                                                             1.6, 0.2), rng)
            cid = f"{take}-c01"
            r = _row(cid, take, who, "chatter", who, t, t + c.duration_s, "yeah right", "", fps)
            r["excluded"] = True
            r["excluded_spans"] = [[r["start_frame"], r["end_frame"]]]
            rows.append(r)
            utts[cid] = c
            t += c.duration_s + rng.uniform(*gap_s)
    return rows, utts, t + tail_s


def hash_text(text: str) -> int:
    """A stable (process-independent) small hash of a transcript, for scene ids."""
    h = 0
    for ch in text.encode():
        h = (h * 131 + ch) % 1_000_003
    return h


def _row(uid: str, take: str, subject: str, role: str, voice: str, s: float, e: float, text: str, scene: str,
         fps: float, neutral: bool = False) -> dict:
    """One utterance-table row."""
    return {"id": uid, "take": take, "subject": subject, "role": role, "voice": voice,
            "start_frame": int(round(s * fps)), "end_frame": int(round(e * fps)), "start_s": float(s),
            "end_s": float(e), "transcript": text, "scene": scene, "excluded": False, "excluded_spans": [],
            "neutral": neutral}


def voice_tracks(rows: list[dict], utts: dict, subject: str, n_samples: int) -> tuple[np.ndarray, np.ndarray,
                                                                                       list, list]:
    """(clean audio, per-sample F0, phones, words) of one subject over the take clock."""
    audio = np.zeros(n_samples, np.float32)
    f0 = np.zeros(n_samples)
    phones: list = []
    words: list = []
    for r in rows:
        if r["voice"] != subject or r["id"] not in utts or r["subject"] != subject:
            continue
        u = utts[r["id"]]
        a = int(round(r["start_s"] * speech.RATE_HZ))
        m = min(len(u.audio), n_samples - a)
        audio[a:a + m] += u.audio[:m]
        f0[a:a + m] = u.f0_hz[:m]
        phones += [(s + r["start_s"], e + r["start_s"], p) for s, e, p in u.phones]
        words += [(s + r["start_s"], e + r["start_s"], w) for s, e, w in u.words]
    return audio, f0, _with_silence(phones, n_samples / speech.RATE_HZ), words


def _with_silence(phones: list, duration_s: float) -> list:
    """Phones tiling [0, duration] with 'sil' in every gap."""
    out, t = [], 0.0
    for s, e, p in sorted(phones):
        if s > t + 1e-6:
            out.append((t, s, "sil"))
        out.append((s, e, p))
        t = e
    if t < duration_s - 1e-6:
        out.append((t, duration_s, "sil"))
    return out


def build_take(rng: np.random.Generator, name: str, index: int, faces: dict[str, Face],
               cameras: dict[str, Camera], cam_subject: dict[str, str], seats: dict, voices: dict,
               texts: list[str], fps: float, *, chatter: bool, occlude: str | None, leave: str | None,
               offsets: dict[str, int], short: bool = False) -> TakeTruth:
    """Compute the whole truth of one take (`short`: tight pauses, for the tiny size)."""
    subjects = sorted(faces)
    tail = (0.2 if short else 0.5) + (1.0 if leave else 0.0)
    neutral_s = 0.5 if short else NEUTRAL_S
    rows, utts, dur = timeline(rng, name, index, subjects, voices, texts, chatter, tail, fps,
                               (0.15, 0.3) if short else (0.35, 0.6), neutral_s)
    T = int(np.ceil(dur * fps))
    n_samples = int(np.ceil(T / fps * speech.RATE_HZ))
    take = TakeTruth(name, index, T, rows)
    still = np.zeros(T, bool)
    still[: int(neutral_s * fps)] = True
    tracks = {s: voice_tracks(rows, utts, s, n_samples) for s in subjects}
    f0 = {s: speech.frame_f0(tracks[s][1], T, fps) for s in subjects}
    energy = {s: speech.frame_energy(tracks[s][0], T, fps) for s in subjects}
    speak = {s: _mask(rows, s, "speaker", T) for s in subjects}
    if occlude:
        sp = [r for r in rows if r["subject"] == occlude and r["role"] == "speaker"]
        r = sp[min(1, len(sp) - 1)]
        a = r["start_frame"] + int(0.15 * fps)
        take.occlusion[occlude] = (a, min(T - 1, a + int(0.45 * fps)))
    if leave:
        a = T - int(0.9 * fps)
        take.leave[leave] = (a, T)
    for s in subjects:
        other = [o for o in subjects if o != s][0]
        listen = speak[other]
        lean = np.zeros(T)
        if s in take.leave:
            a, _ = take.leave[s]
            lean = np.clip((np.arange(T) - a) / (0.4 * fps), 0, 1)
        pose, bc = motion.head_pose(rng, fps, s, speak[s], listen, f0[s], energy[s], f0[other], speak[other],
                                    still, lean)
        phone_tracks = speech.frame_tracks(tracks[s][2], T, fps)
        params = motion.deformation_params(rng, fps, phone_tracks, f0[s], still, 1.0 if s == "A" else 0.8)
        take.subjects[s] = _subject_arrays(faces[s], seats[s], pose, params, lean, bc, f0[s], energy[s],
                                           tracks[s], take.occlusion.get(s), fps)
    for cam, subj in cam_subject.items():
        take.cameras[cam] = camera_truth(cameras[cam], faces[subj], take.subjects[subj], offsets.get(cam, 0))
    return take


def _mask(rows: list[dict], subject: str, role: str, T: int) -> np.ndarray:
    """Frames covered by a subject's non-excluded rows of one role."""
    m = np.zeros(T, bool)
    for r in rows:
        if r["subject"] == subject and r["role"] == role and not r["excluded"]:
            m[r["start_frame"]:r["end_frame"]] = True
    return m


def _subject_arrays(face: Face, seat: tuple, pose: np.ndarray, params: np.ndarray, lean: np.ndarray,
                    bc: list[int], f0: np.ndarray, energy: np.ndarray, track: tuple, occ: tuple | None,
                    fps: float) -> SubjectTruth:
    """Shapes in head and world frames, normals and the hand for one subject."""
    seat_R, seat_t = seat
    verts_head = face.deform(params)
    return _place(face, seat_R, seat_t, pose, params, verts_head, lean, bc, f0, energy, track, occ, fps)


def _place(face: Face, seat_R: np.ndarray, seat_t: np.ndarray, pose: np.ndarray, params: np.ndarray,
           verts_head: np.ndarray, lean: np.ndarray, bc: list[int], f0: np.ndarray, energy: np.ndarray,
           track: tuple, occ: tuple | None, fps: float) -> SubjectTruth:
    """Rigidly place head-frame vertices in the world and derive normals and hand geometry."""
    T = len(pose)
    head_R = seat_R @ euler_to_matrix(pose[:, :3])
    head_t = pose[:, 3:] @ seat_R.T + seat_t
    verts_world = np.einsum("tij,tvj->tvi", head_R, verts_head) + head_t[:, None, :]
    normals = vertex_normals(verts_world, oriented_triangles(face))
    hand = motion.hand_profile(T, occ, fps)
    hand_world = hand_outline(head_R, head_t, seat_R, hand) if hand.any() else None
    return SubjectTruth(pose, params, verts_head, verts_world, normals, head_R, head_t, hand, hand_world, lean,
                        f0, energy, bc, track[0], track[2], track[3])


def camera_truth(cam: Camera, face: Face, st: SubjectTruth, offset: int) -> CameraTruth:
    """Projections and visibility of one subject's landmarks in one camera."""
    T, L = len(st.pose), face.n_landmarks
    uv = cam.project(st.verts_world)
    lm = st.verts_world[:, :L]
    facing = np.einsum("tvc,tvc->tv", st.normals_world[:, :L], cam.centre_mm - lm) > 0
    luv = uv[:, :L]
    inside = ((luv[..., 0] >= 0) & (luv[..., 0] <= cam.width - 1) & (luv[..., 1] >= 0)
              & (luv[..., 1] <= cam.height - 1))
    covered = np.zeros((T, L), bool)
    hand_px = None
    if st.hand_world is not None:
        hand_px = [None] * T
        frames = np.nonzero(st.hand > 0)[0]
        hulls = convex_hulls(cam.project(st.hand_world[frames]))
        for f, hull in zip(frames, hulls):
            covered[f] = inside_convex(hull.astype(float), luv[f])
            hand_px[f] = hull
    recorded = np.arange(T) >= offset
    visible = facing & inside & ~covered & recorded[:, None]
    occluded = (covered & facing & inside).any(1)
    return CameraTruth(uv, visible, occluded, inside.all(1), recorded, offset, L, hand_px)
