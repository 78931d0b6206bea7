"""The synthetic speaker: gestures as a procedural function of the audio plus a hidden style."""

from __future__ import annotations

import numpy as np

from gesturegen.audio import CLIP_FRAMES, FPS
from gesturegen.data import speaker3d as s3
from gesturegen.data.features import analyse
from gesturegen.skeleton import KEEP_122, NUM_KEYPOINTS

CANVAS = (1280, 720)  # px, width and height
FOCAL_PX = 1500.0  # px, camera focal length (a moderate tele, like TV footage)
SHOULDER_PX = 256.0  # px, shoulder width at zoom 1 (1/5 of the canvas width)
# Hidden style factors drawn per clip, independent of the audio: (name, low, high).
STYLE_RANGES = [
    ("rest_height", 0.0, 1.0),  # 0: hands low at the waist .. 1: forearms up at the chest
    ("arm_spread", 0.0, 1.0),  # 0: elbows in, hands together .. 1: elbows out
    ("amplitude", 0.3, 1.1),  # gain of every beat gesture
    ("handedness", -1.0, 1.0),  # -1 right hand gestures, 0 both, 1 left (drawn from {-1,0,1})
    ("head_yaw", -20.0, 20.0),  # degrees, + turns the face to the image left
    ("head_tilt", -10.0, 10.0),  # degrees, roll
    ("torso_lean", -8.0, 8.0),  # degrees, + leans forward
    ("torso_turn", -12.0, 12.0),  # degrees about the vertical
    ("hand_shape", 0.0, 1.0),  # 0 open flat hands .. 1 curled fists
    ("beat_rate_gain", 0.5, 1.5),  # how many onsets become beats
    ("nod_gain", 0.3, 1.5),  # depth of head nods on stressed syllables
    ("neck_x", 600.0, 680.0),  # px, where the camera frames the neck
    ("neck_y", 240.0, 285.0),  # px
    ("zoom", 0.88, 1.12),  # camera distance: shoulder width = SHOULDER_PX * zoom
]
STYLE_COLUMNS = [name for name, _, _ in STYLE_RANGES]
# Beat gesture: joint-angle change at the apex (degrees): abduction, flexion, rotation, elbow.
BEAT_DELTA = np.radians([3.0, 12.0, -11.0, 14.0])
BEAT_PREP = 5.0  # frames of preparation before the stroke
BEAT_RETRACT = 9.0  # frames of retraction after it
JITTER_PX = (0.5, 0.8)  # detector noise, px: body and face, hands
BLINK_RATE = 0.3  # blinks per second


def sample_style(rng: np.random.Generator) -> dict:
    """One clip's hidden style factors (uniform in STYLE_RANGES; handedness in {-1, 0, 1})."""
    style = {name: float(rng.uniform(lo, hi)) for name, lo, hi in STYLE_RANGES}
    style["handedness"] = float(rng.integers(-1, 2))
    return style


def _beat_kernel(tau: np.ndarray) -> np.ndarray:
    """Arm raise over time (frames from the onset): preparation, stroke, retraction."""
    k = np.zeros_like(tau)
    prep = (tau >= -BEAT_PREP) & (tau < -0.5)
    u = (tau[prep] + BEAT_PREP) / (BEAT_PREP - 0.5)
    k[prep] = u * u * (3 - 2 * u)
    stroke = (tau >= -0.5) & (tau < 1.5)
    k[stroke] = 1.0 - 0.65 * (tau[stroke] + 0.5) / 2.0
    ret = (tau >= 1.5) & (tau < 1.5 + BEAT_RETRACT)
    u = (tau[ret] - 1.5) / BEAT_RETRACT
    k[ret] = 0.35 * (1.0 - u * u * (3 - 2 * u))
    return k


def _bump(tau: np.ndarray, width: float) -> np.ndarray:
    inside = (tau >= 0) & (tau <= width)
    return np.where(inside, np.sin(np.pi * np.clip(tau, 0, width) / width) ** 2, 0.0)


def _drift(rng, n: int, channels: int, amp) -> np.ndarray:
    """Slow smooth wander (F, channels): three sinusoids of 0.1-0.6 Hz with random phases."""
    t = np.arange(n)[:, None, None] / FPS
    freq = rng.uniform(0.1, 0.6, (1, channels, 3))
    phase = rng.uniform(0, 2 * np.pi, (1, channels, 3))
    gain = rng.uniform(0.3, 1.0, (1, channels, 3))
    return (gain * np.sin(2 * np.pi * freq * t + phase)).sum(-1) / 1.5 * np.asarray(amp)


def _soft_clip(x: np.ndarray, lo, hi, margin) -> np.ndarray:
    """Identity well inside [lo, hi], smoothly saturating within `margin` of each limit."""
    lo, hi, margin = np.broadcast_to(lo, x.shape), np.broadcast_to(hi, x.shape), margin
    y = x.copy()
    up, dn = x > hi - margin, x < lo + margin
    y[up] = hi[up] - margin + margin * np.tanh((x[up] - hi[up] + margin) / margin)
    y[dn] = lo[dn] + margin - margin * np.tanh((lo[dn] + margin - x[dn]) / margin)
    return y


def _hand_weights(handedness: float) -> np.ndarray:
    """Beat participation of (left, right) hands."""
    return {-1.0: np.array([0.2, 1.0]), 1.0: np.array([1.0, 0.2])}.get(
        handedness, np.array([0.8, 0.8]))


def _beat_candidates(feats) -> tuple[np.ndarray, np.ndarray]:
    """Times (frames) and strengths (0..1) of prosodic events a beat may land on: syllable
    onsets (by how loud the syllable gets) and pitch peaks (by how high they rise)."""
    times = np.concatenate([feats["onsets"], feats["pitch_peaks"]])
    strength = np.concatenate([feats["onset_strength"],
                               np.clip(0.55 + feats["pitch_strength"] / 10.0, 0.0, 1.0)])
    order = np.argsort(times, kind="stable")
    return times[order], strength[order]


def _arm_angles(feats, style, rng, n) -> tuple[np.ndarray, np.ndarray]:
    """(2, F, 4) joint angles of (left, right) arms and (2, F) beat activation."""
    t = np.arange(n, dtype=np.float64)
    h, s = style["rest_height"], style["arm_spread"]
    rest = np.radians([8.0 + 20.0 * s, 4.0 + 14.0 * h, 50.0 - 30.0 * s, 55.0 + 28.0 * h])
    onsets, strength = _beat_candidates(feats)
    thr = 1.0 - 0.35 * style["beat_rate_gain"]
    weights = _hand_weights(style["handedness"])
    angles = np.broadcast_to(rest, (2, n, 4)).copy()
    act = np.zeros((2, n))
    last = -1e9
    for te, se in zip(onsets, strength):
        if se < thr or te - last < 5.0:
            continue
        last = te
        k = _beat_kernel(t - te)
        for side in range(2):
            w = weights[side] * rng.uniform(0.6, 1.1) * se * style["amplitude"]
            delta = BEAT_DELTA * rng.uniform(0.7, 1.2, 4)
            delta[0] += np.radians(rng.uniform(-8, 8))
            angles[side] += w * k[:, None] * delta
            act[side] += w * k
    # Speaking raises the hands a little into gesture space; pauses let them sink.
    speaking = np.convolve(feats["loudness"], np.ones(15) / 15, mode="same")
    lift = np.radians([3.0, 12.0, -8.0, 8.0]) * style["amplitude"]
    angles += speaking[None, :, None] * lift * weights[:, None, None]
    angles += _drift(rng, n, 8, np.radians(6.0)).reshape(n, 2, 4).transpose(1, 0, 2)
    margin = np.radians(8.0)
    angles = _soft_clip(angles, s3.ARM_LIMITS[:, 0] + 1e-3, s3.ARM_LIMITS[:, 1] - 1e-3, margin)
    return angles, np.clip(act, 0.0, 1.5)


def _head(feats, style, rng, n) -> dict:
    t = np.arange(n, dtype=np.float64)
    nod = np.zeros(n)
    for te, se in zip(feats["onsets"], feats["onset_strength"]):
        if se > 0.85:  # stressed syllables: the loudest onsets
            nod += _bump(t - te + 1.0, 7.0) * se
    brow = np.zeros(n)
    for tp, sp in zip(feats["pitch_peaks"], feats["pitch_strength"]):
        brow += _bump(t - tp + 2.0, 8.0) * np.clip(sp / 4.0, 0.0, 1.5)
    d = _drift(rng, n, 6, np.radians([3.0, 2.0, 2.0, 1.0, 1.5, 0.8]))
    return {
        "yaw": np.radians(style["head_yaw"]) + d[:, 0],
        "pitch": np.radians(6.0) * style["nod_gain"] * np.minimum(nod, 1.5) + d[:, 1],
        "tilt": np.radians(style["head_tilt"]) + d[:, 2],
        "lean": np.radians(style["torso_lean"]) + d[:, 3],
        "turn": np.radians(style["torso_turn"]) + d[:, 4],
        "roll": d[:, 5],
        "brow": 0.02 + 0.08 * np.minimum(brow, 1.5),
    }


def _mouth(energy: np.ndarray) -> np.ndarray:
    """Lip opening (face units) from the smoothed RMS energy of each frame."""
    e = np.convolve(np.pad(energy, 1, mode="edge"), [0.25, 0.5, 0.25], mode="valid")
    ref = max(float(np.percentile(energy, 95)), 1e-3)
    return 0.27 * np.clip(e / ref, 0.0, 1.0) ** 0.85


def _blinks(rng, n) -> np.ndarray:
    blink = np.zeros(n)
    pattern = np.array([0.5, 1.0, 0.6, 0.2])
    for start in np.flatnonzero(rng.random(n) < BLINK_RATE / FPS):
        seg = slice(start, min(start + 4, n))
        blink[seg] = np.maximum(blink[seg], pattern[:seg.stop - seg.start])
    return blink


def _limb_points(angles, act, style, rng, n) -> np.ndarray:
    """(F, 137, 3) torso-frame points of both arms and hands (shoulder-relative to neck)."""
    pts = np.zeros((n, NUM_KEYPOINTS, 3))
    drift = _drift(rng, n, 6, [0.1, 0.1, 0.06, 0.1, 0.1, 0.06])
    # (side index, shoulder, elbow, wrist, hand slice start, mirror sign)
    for side, (sh, el, wr, h0, sign) in enumerate([(5, 6, 7, 95, 1.0), (2, 3, 4, 116, -1.0)]):
        shoulder = np.array([sign * s3.SHOULDER_HALF, 0.015, 0.0])
        elbow, wrist, fore = s3.arm(angles[side])
        a = act[side]
        pron = np.radians(-20.0 + 35.0 * a) + drift[:, 3 * side]
        flex = np.radians(10.0 + 10.0 * a) + drift[:, 3 * side + 1]
        curl = np.clip(style["hand_shape"] * (1.0 - 0.35 * np.minimum(a, 1.0))
                       + drift[:, 3 * side + 2], 0.0, 1.0)
        fingers = s3.hand(wrist, fore, pron, flex, curl)
        mirror = np.array([sign, 1.0, 1.0])
        pts[:, sh] = shoulder
        pts[:, el] = elbow * mirror + shoulder
        pts[:, wr] = wrist * mirror + shoulder
        pts[:, h0:h0 + 21] = fingers * mirror + shoulder
    return pts


def simulate_clip(wave: np.ndarray, style: dict, rng: np.random.Generator,
                  n_frames: int = CLIP_FRAMES) -> dict:
    """Gestures for one clip: pose (F, 3, 137) float32 pixels with confidence, plus the 3D
    points (F, 137, 3) in camera metres and the arm joint angles (2, F, 4) for checks."""
    feats = analyse(wave, n_frames)
    n = n_frames
    angles, act = _arm_angles(feats, style, rng, n)
    head = _head(feats, style, rng, n)
    local = _limb_points(angles, act, style, rng, n)
    r_torso = s3.rot(1, head["turn"]) @ s3.rot(0, head["lean"]) @ s3.rot(2, head["roll"])
    r_head = r_torso @ s3.rot(1, head["yaw"]) @ s3.rot(0, head["pitch"]) @ s3.rot(2, head["tilt"])
    face = s3.face(_mouth(feats["energy"]), head["brow"], _blinks(rng, n))
    face = np.einsum("fij,fpj->fpi", r_head, face) + (r_torso @ s3.HEAD_PIVOT)[:, None]
    depth = FOCAL_PX * 2 * s3.SHOULDER_HALF / (SHOULDER_PX * style["zoom"])
    breath = 1.5 * np.sin(2 * np.pi * 0.25 * np.arange(n) / FPS + rng.uniform(0, 2 * np.pi))
    neck_px = np.stack([np.full(n, style["neck_x"]), style["neck_y"] + breath], -1)
    neck = np.concatenate([(neck_px - np.array(CANVAS) / 2) * depth / FOCAL_PX,
                           np.full((n, 1), depth)], -1)
    pts = np.einsum("fij,fpj->fpi", r_torso, local)
    pts[:, 25:95] = face
    pts[:, 0], pts[:, 15], pts[:, 16] = face[:, 30], face[:, 68], face[:, 69]
    pts = pts + neck[:, None]
    mask = np.zeros(NUM_KEYPOINTS, dtype=bool)
    mask[KEEP_122] = True
    pts[:, ~mask] = 0.0
    xy = s3.project(pts[:, mask], FOCAL_PX, np.array(CANVAS) / 2.0)
    noise_px = np.where(KEEP_122 >= 95, JITTER_PX[1], JITTER_PX[0])
    xy = xy + rng.normal(0.0, 1.0, xy.shape) * noise_px[None, :, None]
    xy = np.clip(xy, 5.0, np.array(CANVAS) - 5.0)  # a detector only sees what is in frame
    pose = np.zeros((n, 3, NUM_KEYPOINTS), np.float32)
    pose[:, :2, mask] = xy.transpose(0, 2, 1)
    conf = 0.78 + 0.1 * _drift(rng, n, KEEP_122.size, 1.0) + rng.normal(0, 0.02, (n, mask.sum()))
    pose[:, 2, mask] = np.clip(conf, 0.6, 0.95)
    return {"pose": pose, "points3d": pts, "angles": angles, "features": feats}
