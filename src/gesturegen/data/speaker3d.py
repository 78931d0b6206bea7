"""A 3D upper body (arms by joint angles, 21-point hands, 70-point face) and its projection."""

from __future__ import annotations

import numpy as np

# Body frame: x towards the image right (the speaker's left), y down, z away from the camera;
# the speaker faces the camera, so "forward" is -z. Lengths in metres.
SHOULDER_HALF = 0.19  # m, neck to each shoulder (biacromial width 0.38 m)
UPPER_ARM = 0.29  # m, shoulder to elbow
FOREARM = 0.26  # m, elbow to wrist
HEAD_PIVOT = np.array([0.0, -0.08, 0.0])  # m, top of the neck relative to the neck point
FACE_UNIT = 0.075  # m, half the face width: the unit of the face layout below
FACE_ORIGIN = np.array([0.0, -0.075, -0.10])  # m, nose-tip plane relative to the head pivot
# Arm joint limits (degrees): abduction, flexion (forward), internal rotation, elbow flexion.
ARM_LIMITS = np.radians(np.array([[-5.0, 100.0], [-20.0, 110.0], [-45.0, 60.0], [5.0, 130.0]]))
# Hand: finger MCP offsets (along the hand, towards the thumb) and phalanx lengths, metres.
MCP = np.array([[0.085, 0.030], [0.090, 0.010], [0.086, -0.010], [0.078, -0.028]])
PHALANX = np.array([[0.040, 0.025, 0.020], [0.045, 0.028, 0.022],
                    [0.042, 0.026, 0.021], [0.033, 0.020, 0.018]])
FINGER_SPREAD = np.radians([8.0, 0.0, -7.0, -14.0])  # index..pinky, splay when open
THUMB_CMC = np.array([0.025, 0.020, 0.010])  # along, thumb side, palm side (metres)
THUMB = np.array([0.040, 0.032, 0.027])  # CMC-MCP, MCP-IP, IP-tip
THUMB_ANGLE = 53.13  # degrees: the thumb's default direction (0.6 along, 0.8 across), rounded
THUMB_ROOT = (0.0, 0.0)  # m: the default shift of the thumb's base from THUMB_CMC
BONES_137 = [(1, 2), (1, 5), (2, 3), (3, 4), (5, 6), (6, 7)]  # rigid body bones, 137 indexing


def _face_layout() -> np.ndarray:
    """Neutral OpenPose-order face (70, 3) in face units: x right, y down, z forward."""
    pts = np.zeros((70, 3))
    phi = np.linspace(0.0, np.pi, 17)
    pts[0:17, 0] = -0.95 * np.cos(phi)
    pts[0:17, 1] = -0.5 + 1.45 * np.sin(phi) ** 1.6  # jaw, ear level to chin
    bx = np.linspace(-0.8, -0.15, 5)
    pts[17:22, :2] = np.stack([bx, -0.8 - 0.08 * np.sin(np.linspace(0.3, 2.8, 5))], 1)
    pts[22:27, :2] = np.stack([-bx[::-1], pts[17:22, 1][::-1]], 1)
    pts[27:31, :2] = np.stack([np.zeros(4), np.linspace(-0.5, 0.0, 4)], 1)  # nose bridge
    pts[31:36, :2] = [[-0.2, 0.08], [-0.1, 0.12], [0.0, 0.14], [0.1, 0.12], [0.2, 0.08]]
    eye = np.array([[-0.15, 0.0], [-0.06, -0.06], [0.06, -0.06], [0.15, 0.0],
                    [0.06, 0.05], [-0.06, 0.05]])
    pts[36:42, :2] = eye + [-0.42, -0.5]
    pts[42:48, :2] = eye * [-1, 1] + [0.42, -0.5]
    pts[42:48, :2] = pts[[45, 44, 43, 42, 47, 46], :2]  # keep OpenPose order: inner corner first
    pts[48:60, :2] = [[-0.32, 0.45], [-0.2, 0.37], [-0.08, 0.33], [0.0, 0.35], [0.08, 0.33],
                      [0.2, 0.37], [0.32, 0.45], [0.2, 0.55], [0.1, 0.6], [0.0, 0.61],
                      [-0.1, 0.6], [-0.2, 0.55]]
    pts[60:68, :2] = [[-0.26, 0.45], [-0.1, 0.43], [0.0, 0.43], [0.1, 0.43], [0.26, 0.45],
                      [0.1, 0.44], [0.0, 0.44], [-0.1, 0.44]]
    pts[68, :2], pts[69, :2] = [-0.42, -0.5], [0.42, -0.5]
    x = pts[:, 0]
    pts[:, 2] = 1.1 * (np.sqrt(np.clip(1.0 - (x / 1.1) ** 2, 0.0, 1.0)) - 1.0)  # head curvature
    pts[27:31, 2] += [0.15, 0.28, 0.4, 0.55]  # the nose sticks out
    pts[31:36, 2] += 0.25
    pts[[36, 39, 42, 45, 68, 69], 2] -= 0.08  # eyes sit in their sockets
    return pts


FACE = _face_layout()
LOWER_LIP = np.zeros(70)  # how much of the mouth opening each point follows
LOWER_LIP[[65, 66, 67]] = 1.0
LOWER_LIP[[55, 56, 57, 58, 59]] = [0.8, 0.95, 1.0, 0.95, 0.8]
LOWER_LIP[[60, 64, 48, 54]] = 0.3
LOWER_LIP[4:13] = [0.15, 0.35, 0.55, 0.7, 0.8, 0.7, 0.55, 0.35, 0.15]  # the jaw drops too
UPPER_LIP = np.zeros(70)
UPPER_LIP[[61, 62, 63]] = 0.1
BROWS = np.arange(17, 27)
UPPER_LIDS = np.array([37, 38, 43, 44])
LOWER_LIDS = np.array([40, 41, 46, 47])


def rot(axis: int, angle) -> np.ndarray:
    """Right-handed rotation matrices (..., 3, 3) about x (0), y (1) or z (2)."""
    a = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    i, j = [(1, 2), (0, 2), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i], out[..., j, j] = c, c
    sign = -1.0 if axis == 1 else 1.0  # y rotation has its sine signs swapped
    out[..., i, j], out[..., j, i] = -s * sign, s * sign
    return out


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _rotate_about(v, k, ang):
    """Rodrigues: rotate vectors v (..., 3) about unit axes k (..., 3) by ang (...)."""
    c, s = np.cos(ang)[..., None], np.sin(ang)[..., None]
    return v * c + np.cross(k, v) * s + k * np.sum(k * v, -1, keepdims=True) * (1.0 - c)


def arm(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Left-arm forward kinematics from (F, 4) joint angles, shoulder at the origin.

    Returns elbow (F, 3), wrist (F, 3) and the unit forearm direction (F, 3). The right arm is
    the mirror image (x -> -x) of a left arm with the same angles.
    """
    abd, flex, inrot, elbow = np.moveaxis(np.asarray(angles, np.float64), -1, 0)
    upper = np.stack([np.sin(abd), np.cos(abd) * np.cos(flex), -np.cos(abd) * np.sin(flex)], -1)
    bend = np.stack([np.zeros_like(flex), -np.sin(flex), -np.cos(flex)], -1)  # forearm plane
    bend = _rotate_about(bend, upper, inrot)  # internal rotation swings it to the midline
    fore = np.cos(elbow)[..., None] * upper + np.sin(elbow)[..., None] * bend
    el = UPPER_ARM * upper
    return el, el + FOREARM * fore, fore


def hand(wrist, fore, pronation, wrist_flex, curl, spread=None, thumb_angle=None,
         thumb_root=THUMB_ROOT) -> np.ndarray:
    """Left-hand 21 points (F, 21, 3) in OpenPose order from the forearm and hand posture.

    pronation (F,) turns the palm about the forearm, wrist_flex (F,) bends the hand towards
    the palm, curl 0 (open) .. 1 (fist) flexes the finger joints: (F,) for every finger alike
    or (F, 5) per finger (thumb, index, middle, ring, pinky); spread (F,) 0 .. 1 splays the
    fingers (default: 1 - the mean curl); thumb_angle (degrees) is the thumb's direction in
    the palm plane, from along the hand towards its thumb side (default 53.1: 0.6 along,
    0.8 across); thumb_root (metres, along the hand and towards its thumb side) moves the
    thumb's base joint from THUMB_CMC.
    """
    up = np.broadcast_to([0.0, -1.0, 0.0], fore.shape)
    side = _unit(up - np.sum(up * fore, -1, keepdims=True) * fore)  # thumb up: handshake pose
    side = _rotate_about(side, fore, pronation)
    palm = np.cross(fore, side)  # the way the palm faces
    along = np.cos(wrist_flex)[:, None] * fore + np.sin(wrist_flex)[:, None] * palm
    palm = np.cross(along, side)
    out = np.empty(fore.shape[:1] + (21, 3))
    out[:, 0] = wrist
    c = np.asarray(curl, np.float64)
    c = np.repeat(c[:, None], 5, axis=1) if c.ndim == 1 else c
    splay = 1.0 - c[:, 1:].mean(1) if spread is None else np.asarray(spread, np.float64)
    for f in range(4):
        base = wrist + MCP[f, 0] * along + MCP[f, 1] * side
        angle = FINGER_SPREAD[f] * 1.6 * splay
        d0 = np.cos(angle)[:, None] * along + np.sin(angle)[:, None] * side
        out[:, 5 + 4 * f] = base
        theta = np.zeros(len(c))
        p = base
        joint_flex = np.radians([[15.0, 10.0, 5.0]]) + c[:, 1 + f, None] * np.radians(
            [[65.0, 90.0, 45.0]])
        for j in range(3):
            theta = theta + joint_flex[:, j]
            d = np.cos(theta)[:, None] * d0 + np.sin(theta)[:, None] * palm
            p = p + PHALANX[f, j] * d
            out[:, 6 + 4 * f + j] = p
    p = wrist + ((THUMB_CMC[0] + thumb_root[0]) * along + (THUMB_CMC[1] + thumb_root[1]) * side
                 + THUMB_CMC[2] * palm)
    out[:, 1] = p
    if thumb_angle is None:
        t0 = _unit(0.6 * along + 0.8 * side)  # in the palm plane, so each segment stays unit
    else:
        a = np.radians(thumb_angle)
        t0 = _unit(np.cos(a) * along + np.sin(a) * side)
    th = np.radians(20.0) + c[:, 0] * np.radians(30.0)
    for j in range(3):
        d = np.cos(th * (j + 1))[:, None] * t0 + np.sin(th * (j + 1))[:, None] * palm
        p = p + THUMB[j] * d
        out[:, 2 + j] = p
    return out


def face(mouth_open, brow_raise, blink) -> np.ndarray:
    """Face (F, 70, 3) in the head frame (metres, forward = -z) with expression applied."""
    pts = np.broadcast_to(FACE, (len(mouth_open), 70, 3)).copy()
    o = np.asarray(mouth_open)[:, None]
    pts[:, :, 1] += o * LOWER_LIP - o * UPPER_LIP
    pts[:, BROWS, 1] -= np.asarray(brow_raise)[:, None]
    b = np.asarray(blink)[:, None]
    pts[:, UPPER_LIDS, 1] += 0.09 * b
    pts[:, LOWER_LIDS, 1] -= 0.02 * b
    pts = pts * FACE_UNIT * np.array([1.0, 1.0, -1.0])
    return pts + FACE_ORIGIN


def project(points: np.ndarray, focal: float, center=(640.0, 360.0)) -> np.ndarray:
    """Pinhole projection of camera-frame points (..., 3) to pixels (..., 2)."""
    z = points[..., 2:3]
    return points[..., :2] * focal / z + np.asarray(center)
