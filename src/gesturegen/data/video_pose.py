"""MediaPipe Holistic landmarks to OpenPose 137 keypoints: index mapping, jitter smoothing."""

from __future__ import annotations

import numpy as np

from gesturegen.skeleton import BODY, FACE, HAND_LEFT, HAND_RIGHT, NUM_KEYPOINTS

# Holistic (mediapipe 0.10.21, ``mp.solutions.holistic``) gives, per frame and normalised to
# the image (x / width, y / height):
#
# - pose: 33 landmarks with a visibility score (BlazePose topology; "left" is the person's left);
# - face: 478 face-mesh landmarks with ``refine_face_landmarks=True`` (468..472 the iris of the
#   person's right eye, 468 its centre; 473..477 the left iris, 473 its centre);
# - left and right hand: 21 landmarks each, the hand of the person's left and right (Holistic
#   crops each hand from the pose's wrist of that side, so its sides are the person's, like
#   OpenPose's "hand_left" = the person's left hand, beside BODY_25 7 "LWrist").
#
# The 137 points are BODY_25 (0..24), face 70 (25..94), left hand 21 (95..115) and right hand
# 21 (116..136), in pixels, with c = 0 and x = y = 0 for a missing point, as OpenPose writes.

# ---- BODY_25 from the 33 BlazePose landmarks ----------------------------------------------
# BODY_25 index: BlazePose index (BlazePose's sides are the person's), by name in the comments.
BODY25_FROM_POSE = {
    0: 0, 2: 12, 3: 14, 4: 16, 5: 11, 6: 13, 7: 15,  # nose; R, L shoulder, elbow, wrist
    9: 24, 10: 26, 11: 28, 12: 23, 13: 25, 14: 27,  # R hip, knee, ankle; L hip, knee, ankle
    15: 5, 16: 2, 17: 8, 18: 7,  # R eye (its centre; 4 and 6 are its corners), L eye; R, L ear
    19: 31, 21: 29, 22: 32, 24: 30,  # L big toe (left_foot_index: its tip), L heel; R likewise
}
# BODY_25 points BlazePose has no landmark for, made as the midpoint of two landmarks.
BODY25_MIDPOINTS = {
    1: (11, 12),  # Neck   <- mid-shoulders (OpenPose's neck sits there too)
    8: (23, 24),  # MidHip <- mid-hips
}
# 20 LSmallToe and 23 RSmallToe have no BlazePose counterpart: always missing.
VISIBILITY_MIN = 0.5  # below it a pose landmark counts as missing (mediapipe's drawing rule)

# ---- face 70 from the 478-point face mesh -------------------------------------------------
# The iBUG 300-W 68-point order OpenPose's face uses, each point taken from the face-mesh
# vertex at that spot: the 468 -> 68 correspondence that circulates among MediaPipe users
# (asked for in mediapipe issues #1615, #3116 and #4490). The tests check its order on
# packaged photos (brows over eyes over nose over mouth over chin, sides, pupils in their
# eyes). Sides are the person's: the "right" eye is on the image's left in a frontal,
# unmirrored picture.
FACE68_FROM_MESH = np.array([
    162, 234, 93, 58, 172, 136, 149, 148, 152, 377, 378, 365, 397, 288, 323, 454, 389,  # 0-16 jaw
    71, 63, 105, 66, 107,            # 17-21 right eyebrow, outer to inner
    336, 296, 334, 293, 301,         # 22-26 left eyebrow, inner to outer
    168, 197, 5, 4,                  # 27-30 nose bridge, top to tip (30: the hierarchy's head root)
    75, 97, 2, 326, 305,             # 31-35 nose base, right to left
    33, 160, 158, 133, 153, 144,     # 36-41 right eye: outer corner, upper lid, inner, lower lid
    362, 385, 387, 263, 373, 380,    # 42-47 left eye: inner corner, upper lid, outer, lower lid
    61, 39, 37, 0, 267, 269, 291, 405, 314, 17, 84, 181,  # 48-59 outer lip, from right corner
    78, 82, 13, 312, 308, 317, 14, 87,                     # 60-67 inner lip (62, 66: centres)
])
FACE_PUPILS_FROM_MESH = np.array([468, 473])  # 68 right pupil, 69 left pupil: iris centres
FACE70_FROM_MESH = np.concatenate([FACE68_FROM_MESH, FACE_PUPILS_FROM_MESH])
MESH_POINTS = 478  # with refine_face_landmarks=True; 468 without (then no pupils)

# ---- hands --------------------------------------------------------------------------------
# MediaPipe's 21 hand landmarks are in OpenPose's hand order already: 0 wrist, then thumb
# 1-4 (CMC, MCP, IP, tip), index 5-8, middle 9-12, ring 13-16, pinky 17-20 (MCP, PIP, DIP, tip).
HAND_POINTS = 21

FOUND_CONFIDENCE = 1.0  # Holistic scores no face or hand landmark; a found part counts as sure

# ---- smoothing ----------------------------------------------------------------------------
# One Euro filter (Casiez, Roussel and Vogel, CHI 2012): a low-pass whose cutoff rises with
# the point's speed, so a still arm loses its jitter while a fast stroke passes with almost
# no lag, which a fixed moving average cannot do. Speeds are in shoulder widths (SW) per
# second, so the filter does not depend on the video's size. Measured at 15 fps: on a video
# of a packaged portrait with pixel noise the body's jitter falls from 1.98 to 1.06 px/frame;
# on the same portrait moving at 0.6 SW/s the error against the known motion stays 9.3 px
# (9.5 unfiltered); on synthetic gestures (strokes up to 48 px/frame at SW 280 px) the wrists
# move 2.0 px on average from the input, 7.6 px at most. The derivative cutoff of 4 Hz (not
# the paper's 1 Hz) lets the cutoff rise within a frame of a stroke's start (19 px lag at 1 Hz).
# Holistic's own pose filter (smooth_landmarks) is off: it lagged to 14.8 px on that motion.
# The face mesh is left as tracked: its jitter was 0.46 px/frame, and filtering it cost more
# (error 2.7 -> 4.0 px) than it saved; the lips must keep every syllable.
ONE_EURO = {  # part: (min_cutoff Hz, beta per SW/s, derivative cutoff Hz)
    "body": (1.0, 20.0, 4.0),
    "hands": (1.0, 20.0, 4.0),
}
_SMOOTHED_PARTS = {"body": [BODY], "hands": [HAND_LEFT, HAND_RIGHT]}


def _pixels(norm: np.ndarray, width: int, height: int) -> np.ndarray:
    return np.asarray(norm, dtype=np.float64)[..., :2] * (width, height)


def _inside(xy: np.ndarray, width: int, height: int) -> np.ndarray:
    return (xy[..., 0] >= 0) & (xy[..., 0] <= width) & (xy[..., 1] >= 0) & (xy[..., 1] <= height)


def _body25(pose: np.ndarray, width: int, height: int) -> np.ndarray:
    """(25, 3) from (33, >=4) BlazePose landmarks (x, y, z, visibility), normalised."""
    out = np.zeros((25, 3))
    xy = _pixels(pose, width, height)
    vis = np.asarray(pose, dtype=np.float64)[:, 3]
    for j, i in BODY25_FROM_POSE.items():
        out[j] = (*xy[i], vis[i])
    for j, (a, b) in BODY25_MIDPOINTS.items():
        out[j] = (*(xy[a] + xy[b]) / 2, min(vis[a], vis[b]))
    out[(out[:, 2] < VISIBILITY_MIN) | ~_inside(out[:, :2], width, height)] = 0.0
    return out


def _found_part(points: np.ndarray, index, width: int, height: int) -> np.ndarray:
    xy = _pixels(np.asarray(points)[index], width, height)
    out = np.concatenate([xy, np.full((len(xy), 1), FOUND_CONFIDENCE)], axis=1)
    out[~_inside(xy, width, height)] = 0.0
    return out


def holistic_to_openpose(pose, face, left_hand, right_hand, width: int, height: int) -> np.ndarray:
    """(137, 3) pixel keypoints from one frame's Holistic landmarks (each part may be None).

    pose: (33, 4) x, y, z, visibility; face: (478, 3) or (468, 3); hands: (21, 3); x and y
    normalised to the image as MediaPipe gives them. A part that is None is missing
    (zeros); so is any point outside the image, and a pose point under VISIBILITY_MIN.
    """
    kp = np.zeros((NUM_KEYPOINTS, 3))
    if pose is not None:
        pose = np.asarray(pose)
        if pose.shape != (33, 4):
            raise ValueError(f"pose landmarks must be (33, 4), got {pose.shape}")
        kp[:25] = _body25(pose, width, height)
    if face is not None:
        face = np.asarray(face)
        if face.ndim != 2 or face.shape[0] not in (468, MESH_POINTS):
            raise ValueError(f"face landmarks must be (468 or 478, >=2), got {face.shape}")
        kp[FACE][:68] = _found_part(face, FACE68_FROM_MESH, width, height)
        if face.shape[0] == MESH_POINTS:  # pupils only with the refined (iris) mesh
            kp[FACE][68:] = _found_part(face, FACE_PUPILS_FROM_MESH, width, height)
    for part, hand in ((HAND_LEFT, left_hand), (HAND_RIGHT, right_hand)):
        if hand is not None:
            hand = np.asarray(hand)
            if hand.ndim != 2 or hand.shape[0] != HAND_POINTS:
                raise ValueError(f"hand landmarks must be (21, >=2), got {hand.shape}")
            kp[part] = _found_part(hand, slice(None), width, height)
    return kp.astype(np.float32)


def shoulder_width(kp: np.ndarray, fallback: float) -> float:
    """Median distance of points 2 and 5 over the frames that have both, else `fallback`."""
    both = (kp[:, 2, 2] > 0) & (kp[:, 5, 2] > 0)
    if not both.any():
        return float(fallback)
    return float(np.median(np.linalg.norm(kp[both, 2, :2] - kp[both, 5, :2], axis=-1)))


def _alpha(cutoff, dt: float):
    tau = 1.0 / (2 * np.pi * cutoff)
    return 1.0 / (1.0 + tau / dt)


def one_euro(xy: np.ndarray, valid: np.ndarray, fps: float, min_cutoff: float, beta: float,
             d_cutoff: float = 1.0) -> np.ndarray:
    """One Euro filter of (F, N, 2) tracks, in the units of `xy` per second for `beta`.

    The cutoff is shared by x and y (it follows the 2D speed). A point restarts from its raw
    value after a frame where it was missing, so a gap never drags it from where it was.
    """
    xy = np.asarray(xy, dtype=np.float64)
    out = xy.copy()
    dt = 1.0 / fps
    a_d = _alpha(d_cutoff, dt)
    prev = xy[0].copy()
    dprev = np.zeros(xy.shape[1:])
    live = valid[0].copy()
    for t in range(1, len(xy)):
        ok = valid[t]
        cont = ok & live  # filtered from the previous frame; others start over
        dx = (xy[t] - prev) / dt
        dhat = a_d * dx + (1 - a_d) * dprev
        cutoff = min_cutoff + beta * np.linalg.norm(dhat, axis=-1)
        a = _alpha(cutoff, dt)[:, None]
        filt = a * xy[t] + (1 - a) * prev
        out[t] = np.where(cont[:, None], filt, xy[t])
        dprev = np.where(cont[:, None], dhat, 0.0)
        prev = np.where(ok[:, None], out[t], prev)
        live = ok
    return out


def smooth_track(kp: np.ndarray, fps: float, params=None) -> np.ndarray:
    """(F, 137, 3) with the body and hands One-Euro filtered; missing points stay missing."""
    params = params or ONE_EURO
    kp = np.array(kp, dtype=np.float32)
    if len(kp) < 2:
        return kp
    sw = shoulder_width(kp, fallback=1.0)
    for name, slices in _SMOOTHED_PARTS.items():
        min_cutoff, beta, d_cutoff = params[name]
        for s in slices:
            valid = kp[:, s, 2] > 0
            filt = one_euro(kp[:, s, :2] / sw, valid, fps, min_cutoff, beta, d_cutoff) * sw
            kp[:, s, :2] = np.where(valid[..., None], filt, 0.0)
    return kp


def coverage(kp: np.ndarray) -> dict:
    """Shares of frames with the body (neck + shoulders), the face, each hand and both hands."""
    kp = np.asarray(kp)
    found = lambda s: (kp[:, s, 2] > 0).any(axis=1)  # noqa: E731 - a one-line predicate
    left, right = found(HAND_LEFT), found(HAND_RIGHT)
    body = (kp[:, [1, 2, 5], 2] > 0).all(axis=1)
    return {"frames": int(len(kp)), "body": float(body.mean()), "face": float(found(FACE).mean()),
            "left_hand": float(left.mean()), "right_hand": float(right.mean()),
            "both_hands": float((left & right).mean())}
