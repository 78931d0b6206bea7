"""The synthetic speaker: gestures as a procedural function of the audio plus a hidden style.

A 3D upper body (speaker3d) moves through gesture phases planned from the speech's prosody
(gestures); a speaker preset (speakers) sets its proportions, rest pose and gesture space,
fitted to a real speaker's statistics; per-clip hidden style factors, drawn independently of
the audio, make the same speech map to many motions (the paper's one-to-many ambiguity).
"""

from __future__ import annotations

import numpy as np

from gesturegen.audio import CLIP_FRAMES, FPS
from gesturegen.data import gestures as g
from gesturegen.data import speaker3d as s3
from gesturegen.data.features import QUIET_REF_DB, analyse
from gesturegen.data.speakers import get_preset
from gesturegen.skeleton import KEEP_122, NUM_KEYPOINTS

CANVAS = (1280, 720)  # px, width and height
FOCAL_PX = 2500.0  # px, camera focal length (a tele, like TV footage: little perspective)
# Hidden style factors drawn per clip, independent of the audio: (name, low, high). Ranges
# are around the preset's own values (its rest pose, head pose, framing).
STYLE_RANGES = [
    ("rest_height", -1.0, 1.0),  # -1: hands lower than the speaker's habit .. 1: higher
    ("arm_spread", -1.0, 1.0),  # -1: elbows in, hands together .. 1: elbows out
    ("amplitude", 0.6, 1.4),  # size of every stroke and beat
    ("handedness", -1.0, 1.0),  # -1 the right hand leads, 1 the left
    ("head_yaw", -12.0, 12.0),  # degrees, + turns the face to the image left
    ("head_tilt", -6.0, 6.0),  # degrees, roll
    ("torso_lean", -5.0, 5.0),  # degrees, + leans forward
    ("torso_turn", -8.0, 8.0),  # degrees about the vertical
    ("torso_roll", -2.0, 2.0),  # degrees, one shoulder higher
    ("hand_shape", 0.0, 1.0),  # 0 open palms .. 1 closed hands and fists
    ("beat_rate_gain", 0.6, 1.4),  # how many stressed syllables get a beat or a stroke
    ("nod_gain", 0.3, 1.5),  # depth of head nods on stressed syllables
    ("tempo", 0.8, 1.25),  # speed of strokes, preparations and retractions
    ("gesture_rate", 0.55, 0.95),  # share of phrases that carry a gesture
    ("neck_x", -40.0, 40.0),  # px, framing of the neck around the preset's place
    ("neck_y", -20.0, 20.0),  # px
    ("zoom", 0.92, 1.08),  # camera distance: shoulder width = the preset's * zoom
]
STYLE_COLUMNS = [name for name, _, _ in STYLE_RANGES]
JITTER_PX = (0.4, 0.7)  # detector noise at 320 px shoulder width, px: body and face, hands
BLINK_RATE = 0.3  # blinks per second
MOUTH_FLOOR = 0.06  # frame RMS below this share of the clip's loud level: lips closed
MOUTH_OPEN = 0.27  # face units of lip opening at the loud level (jaw included)
QUIET_REF_RMS = 10 ** (QUIET_REF_DB / 20)  # a clip's loud level is never taken below -40 dBFS


def sample_style(rng: np.random.Generator) -> dict:
    """One clip's hidden style factors (uniform in STYLE_RANGES)."""
    return {name: float(rng.uniform(lo, hi)) for name, lo, hi in STYLE_RANGES}


def _derived(style: dict, preset: dict) -> dict:
    """What the planner needs from the style: who gestures, which hand shapes, beat hands."""
    lead = style["handedness"] * preset["lead_bias"]
    one = preset["one_handed"] * style["gesture_rate"]
    two = (1.0 - preset["one_handed"]) * style["gesture_rate"]
    mirror = two * preset["mirror_share"]
    probs = np.array([1.0 - style["gesture_rate"], one * (1 - lead) / 2, one * (1 + lead) / 2,
                      two - mirror, mirror])  # none, right, left, both, mirror
    h = style["hand_shape"]
    shapes = np.array([0.8, 1.6 * (1 - h) + 0.3, 0.5, 0.6, 1.4 * h + 0.1])
    return dict(style, tempo=style["tempo"] * preset["tempo"], hand_var=preset["hand_var"],
                beat_gain=preset["beat_gain"],
                mode_probs=np.clip(probs, 0, None) / np.clip(probs, 0, None).sum(),
                shape_probs=shapes, beat_hands=np.array([1 + 0.5 * lead, 1 - 0.5 * lead]))


def _rest_states(style: dict, preset: dict) -> np.ndarray:
    """(2, STATE_DIM) rest states of the (left, right) arms for this clip."""
    rest = np.zeros((2, g.STATE_DIM))
    var = np.radians(preset["rest_var"])  # (4,) per unit of rest_height / arm_spread
    for s in range(2):
        rest[s, g.ANGLES] = np.radians(preset["rest"][s])
        rest[s, g.ANGLES] += style["rest_height"] * var * [0.2, 0.6, 0.0, 1.0]
        rest[s, g.ANGLES] += style["arm_spread"] * var * [1.0, 0.0, -0.8, 0.0]
        rest[s, 4:] = g.hand_shape("relaxed")
    return rest


def _space(preset: dict) -> dict:
    return {k: np.radians(np.asarray(preset[k], np.float64)) for k in ("lift", "spread", "prep")}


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
    lo, hi = np.broadcast_to(lo, x.shape), np.broadcast_to(hi, x.shape)
    y = x.copy()
    up, dn = x > hi - margin, x < lo + margin
    y[up] = hi[up] - margin + margin * np.tanh((x[up] - hi[up] + margin) / margin)
    y[dn] = lo[dn] + margin - margin * np.tanh((lo[dn] + margin - x[dn]) / margin)
    return y


def _head(feats, style, preset, rng, n) -> dict:
    t = np.arange(n, dtype=np.float64)
    nod = np.zeros(n)
    for te, se in zip(feats["onsets"], feats["onset_strength"]):
        if se > 0.85:  # stressed syllables: the loudest onsets
            nod += _bump(t - te + 1.0, 7.0) * se
    brow = np.zeros(n)
    for tp, sp in zip(feats["pitch_peaks"], feats["pitch_strength"]):
        brow += _bump(t - tp + 2.0, 8.0) * np.clip(sp / 4.0, 0.0, 1.5)
    d = _drift(rng, n, 6, np.radians([3.0, 2.0, 2.0, 1.0, 1.5, 0.8]) * preset["head_motion"])
    d[:, 3:] *= preset["torso_motion"]
    roll = np.radians(style["torso_roll"] * preset["torso_motion"])
    return {
        "yaw": np.radians(style["head_yaw"] + preset["head_yaw"]) + d[:, 0],
        "pitch": np.radians(6.0) * style["nod_gain"] * np.minimum(nod, 1.5) + d[:, 1]
        + np.radians(preset.get("head_pitch", 0.0)),
        "tilt": np.radians(style["head_tilt"]) + d[:, 2],
        "lean": np.radians(style["torso_lean"]) + d[:, 3],
        "turn": np.radians(style["torso_turn"] * preset.get("torso_turn", 1.0)) + d[:, 4],
        "roll": roll + d[:, 5],
        "brow": 0.02 + 0.08 * np.minimum(brow, 1.5),
    }


def mouth_opening(energy: np.ndarray) -> np.ndarray:
    """Lip opening (face units) from the frame RMS: shut below MOUTH_FLOOR of the clip's loud
    level (silence and room noise), opening with the speech envelope above it."""
    e = np.convolve(np.pad(energy, 1, mode="edge"), [0.25, 0.5, 0.25], mode="valid")
    ref = max(float(np.percentile(energy, 95)), QUIET_REF_RMS)
    e = np.where(energy < MOUTH_FLOOR * ref, 0.0, e)  # the smoothing must not open a pause
    return MOUTH_OPEN * np.clip((e - MOUTH_FLOOR * ref) / ((1 - MOUTH_FLOOR) * ref), 0, 1) ** 0.85


def _blinks(rng, n) -> np.ndarray:
    blink = np.zeros(n)
    pattern = np.array([0.5, 1.0, 0.6, 0.2])
    for start in np.flatnonzero(rng.random(n) < BLINK_RATE / FPS):
        seg = slice(start, min(start + 4, n))
        blink[seg] = np.maximum(blink[seg], pattern[:seg.stop - seg.start])
    return blink


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _limb_points(states, rng, n, preset: dict) -> np.ndarray:
    """(F, 137, 3) torso-frame points of both arms and hands (relative to the neck).

    Every point is fixed in its segment's frame (torso, upper arm, forearm, hand, phalanx),
    so the preset moves the skeleton, never the 2D points: the shoulders sit `shoulder_drop`
    below the neck point, the hand's root point `hand_root` from the wrist joint in the hand's
    own frame (OpenPose detects it at the heel of the palm, apart from the body's wrist)."""
    hand_scales = np.broadcast_to(np.asarray(preset["hand_scale"], np.float64), (2,))
    drop = preset.get("shoulder_drop", [0.015, 0.015])
    root = preset.get("hand_root", [[0.0, 0.0], [0.0, 0.0]])
    thumbs = preset.get("thumb_angle", [None, None])
    thumb_roots = preset.get("thumb_root", [s3.THUMB_ROOT] * 2)
    pts = np.zeros((n, NUM_KEYPOINTS, 3))
    drift = _drift(rng, n, 4, np.radians([4.0, 3.0, 4.0, 3.0]))
    # (side index, shoulder, elbow, wrist, hand slice start, mirror sign)
    for side, (sh, el, wr, h0, sign) in enumerate([(5, 6, 7, 95, 1.0), (2, 3, 4, 116, -1.0)]):
        st, hand_scale = states[side], hand_scales[side]
        shoulder = np.array([sign * s3.SHOULDER_HALF, drop[side], 0.0])
        elbow, wrist, fore = s3.arm(st[:, g.ANGLES])
        fingers = s3.hand(wrist, fore, st[:, g.PRONATION] + drift[:, 2 * side],
                          st[:, g.WRIST_FLEX] + drift[:, 2 * side + 1],
                          np.clip(st[:, g.CURL], 0.0, 1.0), np.clip(st[:, g.SPREAD], 0.0, 1.0),
                          thumbs[side], thumb_roots[side])
        fingers = wrist[:, None] + hand_scale * (fingers - wrist[:, None])
        if np.any(root[side]):  # the hand's frame: along it, across it (thumb side), palm
            along = _unit(fingers[:, 9] - wrist)
            palm = _unit(np.cross(along, fingers[:, 5] - fingers[:, 17]))
            fingers[:, 0] = wrist + hand_scale * (root[side][0] * along + root[side][1] * palm)
        mirror = np.array([sign, 1.0, 1.0])
        pts[:, sh] = shoulder
        pts[:, el] = elbow * mirror + shoulder
        pts[:, wr] = wrist * mirror + shoulder
        pts[:, h0:h0 + 21] = fingers * mirror + shoulder
    return pts


def _arm_states(feats, style, preset, rng, n):
    """(2, F, STATE_DIM) arm states within the joint limits, and stroke activity (2, F)."""
    style = _derived(style, preset)
    states, active = g.plan_arms(feats, _rest_states(style, preset), _space(preset), style,
                                 rng, n)
    states[:, :, g.ANGLES] += _drift(rng, n, 8, np.radians(2.5)).reshape(n, 2, 4) \
        .transpose(1, 0, 2)
    for s in range(2):  # the speaker's habitual palm orientation
        states[s, :, [g.PRONATION, g.WRIST_FLEX]] += np.radians(preset["hand_rest"][s])[:, None]
    lo, hi = s3.ARM_LIMITS[:, 0] + 1e-3, s3.ARM_LIMITS[:, 1] - 1e-3
    states[:, :, g.ANGLES] = _soft_clip(states[:, :, g.ANGLES], lo, hi, np.radians(8.0))
    return states, active


def simulate_clip(wave: np.ndarray, style: dict, rng: np.random.Generator,
                  n_frames: int = CLIP_FRAMES, preset="synth", feats=None) -> dict:
    """Gestures for one clip: pose (F, 3, 137) float32 pixels with confidence, plus the 3D
    points (F, 137, 3) in camera metres and the arm joint angles (2, F, 4) for checks.

    preset: a speaker preset's name or its parameters (speakers.get_preset); feats: the
    wave's prosody (features.analyse), when the caller has it already."""
    preset = get_preset(preset)
    feats = analyse(wave, n_frames) if feats is None else feats
    n = n_frames
    states, _ = _arm_states(feats, style, preset, rng, n)
    head = _head(feats, style, preset, rng, n)
    local = _limb_points(states, rng, n, preset)
    r_torso = s3.rot(1, head["turn"]) @ s3.rot(0, head["lean"]) @ s3.rot(2, head["roll"])
    r_head = r_torso @ s3.rot(1, head["yaw"]) @ s3.rot(0, head["pitch"]) @ s3.rot(2, head["tilt"])
    face = s3.face(mouth_opening(feats["energy"]), head["brow"], _blinks(rng, n))
    face = face * preset["face_scale"]
    pivot = np.array([0.0, -preset["neck_length"], 0.0])
    face = np.einsum("fij,fpj->fpi", r_head, face) + (r_torso @ pivot)[:, None]
    # The camera's distance from clip to clip: the style's zoom, its spread the preset's.
    zoom = 1.0 + (style["zoom"] - 1.0) * preset.get("zoom_var", 1.0)
    shoulder_px = preset["shoulder_px"] * zoom
    depth = FOCAL_PX * 2 * s3.SHOULDER_HALF / shoulder_px
    breath = 1.5 * np.sin(2 * np.pi * 0.25 * np.arange(n) / FPS + rng.uniform(0, 2 * np.pi))
    neck_px = np.stack([np.full(n, preset["neck_px"][0] + style["neck_x"]),
                        preset["neck_px"][1] + style["neck_y"] + breath], -1)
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
    noise_px = np.where(KEEP_122 >= 95, JITTER_PX[1], JITTER_PX[0]) * shoulder_px / 320.0
    xy = xy + rng.normal(0.0, 1.0, xy.shape) * noise_px[None, :, None]
    xy = np.clip(xy, 5.0, np.array(CANVAS) - 5.0)  # a detector only sees what is in frame
    pose = np.zeros((n, 3, NUM_KEYPOINTS), np.float32)
    pose[:, :2, mask] = xy.transpose(0, 2, 1)
    conf = 0.78 + 0.1 * _drift(rng, n, KEEP_122.size, 1.0) + rng.normal(0, 0.02, (n, mask.sum()))
    pose[:, 2, mask] = np.clip(conf, 0.6, 0.95)
    return {"pose": pose, "points3d": pts, "angles": states[:, :, g.ANGLES],
            "features": feats}
