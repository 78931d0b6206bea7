"""OpenPose 137 keypoint layout, the model's 121-point form, hierarchy, normalisation, edges,
and pixels <-> a bundle's normalized model space."""

from __future__ import annotations

import numpy as np

NUM_KEYPOINTS = 137  # BODY_25 + face 70 + left hand 21 + right hand 21
NUM_LANDMARKS = 121  # the 122 upper-body points a model produces, minus the neck (its origin)
EXAMPLE_CLIP_STD = 8.0  # normalized example poses are clipped to +-8 std

BODY = slice(0, 25)
FACE = slice(25, 95)
HAND_LEFT = slice(95, 116)
HAND_RIGHT = slice(116, 137)
NECK = 1  # BODY_25 index of the neck, the origin of the relative form

# 137 -> 122: body 0..7 (nose, neck, shoulders, elbows, wrists), eyes 15 and 16, face, hands.
# Legs, mid-hip, ears and feet are never produced (the reference drops them too).
KEEP_122 = np.array(list(range(0, 8)) + [15, 16] + list(range(25, 137)))
# 122 -> 121: the neck (122-index 1) is dropped once everything is relative to it.
KEEP_121 = np.delete(KEEP_122, 1)

PRODUCED_137 = np.zeros(NUM_KEYPOINTS, dtype=bool)
PRODUCED_137[KEEP_122] = True

# Roots of the hierarchical form, in 121 indexing (the reference's gesture_dataset.py).
HEAD_ROOT = 39  # face point 30, the nose tip
HAND_ROOT_LEFT = 6  # BODY_25 7, left wrist
HAND_ROOT_RIGHT = 3  # BODY_25 4, right wrist
FACE_121 = slice(9, 79)
HAND_LEFT_121 = slice(79, 100)
HAND_RIGHT_121 = slice(100, 121)
_FACE_CHILDREN = np.array([i for i in range(9, 79) if i != HEAD_ROOT])

# Lip-sync points: OpenPose face 62 and 66, the inner lip centres.
LIP_UPPER = 71
LIP_LOWER = 75
MOUTH_121 = slice(9 + 48, 9 + 68)  # OpenPose face 48-67: outer and inner lips
# OpenPose face 61-63 (upper inner lip) and the lower inner-lip points facing them, 67-65.
INNER_UPPER_121 = [9 + 61, 9 + 62, 9 + 63]
INNER_LOWER_121 = [9 + 67, 9 + 66, 9 + 65]
LIP_UPPER_137 = 25 + 62
LIP_LOWER_137 = 25 + 66

BODY_PART_NAMES = [
    "nose", "neck", "right_shoulder", "right_elbow", "right_wrist", "left_shoulder",
    "left_elbow", "left_wrist", "mid_hip", "right_hip", "right_knee", "right_ankle",
    "left_hip", "left_knee", "left_ankle", "right_eye", "left_eye", "right_ear", "left_ear",
    "left_big_toe", "left_small_toe", "left_heel", "right_big_toe", "right_small_toe",
    "right_heel",
]
FINGER_NAMES = ["thumb", "index", "middle", "ring", "pinky"]


def keypoint_names() -> list[str]:
    """Names of the 137 points in order, e.g. 'face_30', 'hand_left_index_2'."""
    hand = ["wrist"] + [f"{f}_{j}" for f in FINGER_NAMES for j in range(1, 5)]
    return (
        BODY_PART_NAMES
        + [f"face_{i}" for i in range(70)]
        + [f"hand_left_{h}" for h in hand]
        + [f"hand_right_{h}" for h in hand]
    )


def _chain(points, closed=False):
    edges = list(zip(points[:-1], points[1:]))
    return edges + [(points[-1], points[0])] if closed else edges


# Upper-body limbs of BODY_25 (the pairs OpenPose draws), each with its OpenPose colour (BGR).
BODY_EDGES = [(1, 2), (1, 5), (2, 3), (3, 4), (5, 6), (6, 7), (1, 0), (0, 15), (0, 16),
              (1, 8), (15, 17), (16, 18)]
EDGE_COLORS = [
    (0, 0, 255), (0, 85, 255), (0, 170, 255), (0, 255, 255), (0, 255, 170), (0, 255, 85),
    (85, 0, 255), (170, 0, 255), (255, 0, 255), (0, 0, 255), (255, 0, 170), (255, 0, 85),
]


def _face_edges():
    f = lambda idx: [25 + i for i in idx]  # noqa: E731 - local index shift
    return (
        _chain(f(range(0, 17)))  # jaw
        + _chain(f(range(17, 22))) + _chain(f(range(22, 27)))  # brows
        + _chain(f(range(27, 31))) + _chain(f(range(31, 36)))  # nose bridge and base
        + _chain(f(range(36, 42)), closed=True) + _chain(f(range(42, 48)), closed=True)  # eyes
        + _chain(f(range(48, 60)), closed=True) + _chain(f(range(60, 68)), closed=True)  # lips
    )


def _hand_edges(offset):
    edges = []
    for finger in range(5):
        base = 1 + 4 * finger
        edges += _chain([offset] + [offset + base + j for j in range(4)])
    return edges


FACE_EDGES = _face_edges()
HAND_EDGES = _hand_edges(HAND_LEFT.start) + _hand_edges(HAND_RIGHT.start)


def to_relative(pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 3, 137) pixel pose -> (..., 3, 121) neck-relative pose and the neck (..., 2)."""
    pose = np.asarray(pose)
    if pose.shape[-2:] != (3, NUM_KEYPOINTS):
        raise ValueError(f"expected a pose of shape (..., 3, 137), got {pose.shape}")
    neck = pose[..., :2, NECK].copy()
    rel = pose[..., KEEP_121].copy()
    rel[..., :2, :] -= neck[..., None]
    return rel, neck


def to_absolute(rel: np.ndarray, neck) -> np.ndarray:
    """(..., 2|3, 121) neck-relative pose placed at `neck` (..., 2) -> (..., 3, 137).

    With 2 channels every produced point gets c = 1; points never produced are x = y = c = 0.
    """
    rel = np.asarray(rel)
    if rel.shape[-1] != NUM_LANDMARKS or rel.shape[-2] not in (2, 3):
        raise ValueError(f"expected a pose of shape (..., 2|3, 121), got {rel.shape}")
    lead = rel.shape[:-2]
    neck = np.broadcast_to(np.asarray(neck, dtype=rel.dtype), lead + (2,))
    out = np.zeros(lead + (3, NUM_KEYPOINTS), dtype=rel.dtype)
    out[..., :2, KEEP_121] = rel[..., :2, :] + neck[..., None]
    out[..., :2, NECK] = neck
    out[..., 2, KEEP_122] = 1
    if rel.shape[-2] == 3:
        out[..., 2, KEEP_121] = rel[..., 2, :]
    return out


def to_hierarchical(rel: np.ndarray) -> np.ndarray:
    """Global neck-relative (..., C, 121) -> parted form: face points relative to the nose tip,
    hands relative to their wrists (xy only; a confidence channel is kept as is)."""
    out = np.array(rel, copy=True)
    xy = out[..., :2, :]
    xy[..., _FACE_CHILDREN] -= xy[..., HEAD_ROOT, None]
    xy[..., HAND_LEFT_121] -= xy[..., HAND_ROOT_LEFT, None]
    xy[..., HAND_RIGHT_121] -= xy[..., HAND_ROOT_RIGHT, None]
    return out


def to_global(parted: np.ndarray) -> np.ndarray:
    """Inverse of `to_hierarchical`."""
    out = np.array(parted, copy=True)
    xy = out[..., :2, :]
    xy[..., _FACE_CHILDREN] += xy[..., HEAD_ROOT, None]
    xy[..., HAND_LEFT_121] += xy[..., HAND_ROOT_LEFT, None]
    xy[..., HAND_RIGHT_121] += xy[..., HAND_ROOT_RIGHT, None]
    return out


def _stat(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float32)
    if a.size != 2 * NUM_LANDMARKS:
        raise ValueError(f"pose statistics must have 242 values (2 x 121), got {a.size}")
    return a.reshape(2, NUM_LANDMARKS)  # x row then y row, as the reference reshapes them


def normalize(rel: np.ndarray, mean, std) -> np.ndarray:
    """(..., 2, 121) -> (rel - mean) / std with per-speaker statistics of 242 values."""
    return ((np.asarray(rel)[..., :2, :] - _stat(mean)) / _stat(std)).astype(np.float32)


def denormalize(x: np.ndarray, mean, std) -> np.ndarray:
    """Inverse of `normalize`."""
    return (np.asarray(x) * _stat(std) + _stat(mean)).astype(np.float32)


def frames_major(pose: np.ndarray) -> np.ndarray:
    """Data-pack form (F, 3, 137) -> runtime form (F, 137, 3)."""
    return np.ascontiguousarray(np.swapaxes(pose, -1, -2))


def channels_first(keypoints: np.ndarray) -> np.ndarray:
    """Runtime form (F, 137, 3) -> data-pack form (F, 3, 137)."""
    return np.ascontiguousarray(np.swapaxes(keypoints, -1, -2))


# -- pixel <-> model space (the bundle's statistics, pose form and canvas) ------------------

def model_space_to_keypoints(poses: np.ndarray, cfg, canvas=None) -> np.ndarray:
    """(F, 2, 121) normalized -> (F, 137, 3) pixels by a ModelConfig `cfg`: denormalize, to
    global, scale, place the neck at its anchor.

    A canvas other than the model's scales the figure uniformly and keeps it centred."""
    rel = denormalize(poses, cfg.mean, cfg.std)
    if cfg.hierarchical:
        rel = to_global(rel)
    rel = rel * np.float32(cfg.scale_factor)
    anchor = np.asarray(cfg.anchor, dtype=np.float32)
    if canvas is not None and tuple(canvas) != tuple(cfg.canvas):
        k = min(canvas[0] / cfg.canvas[0], canvas[1] / cfg.canvas[1])
        centre_old = np.asarray(cfg.canvas, np.float32) / 2
        anchor = np.asarray(canvas, np.float32) / 2 + (anchor - centre_old) * k
        rel = rel * np.float32(k)
    pose = to_absolute(rel.astype(np.float32), anchor)
    return frames_major(pose).astype(np.float32, copy=False)


def _shoulder_width(xy: np.ndarray) -> np.ndarray:
    """Neck-relative global (..., 2, 121) -> shoulder distance (121 indices 1 and 4)."""
    return np.linalg.norm(xy[..., :, 1] - xy[..., :, 4], axis=-1)


def keypoints_to_model_space(keypoints: np.ndarray, cfg) -> np.ndarray:
    """(F, 137, 3) pixels of anyone -> (F, 2, 121) normalized model space for the encoder.

    The clip is rescaled so its median shoulder width matches the model's mean pose (so a clip
    of any size and framing works). Points with c = 0 (and a part whose root is missing) are
    set to 0, the mean, as the encoder has no notion of missing points; values are clipped
    to +-8 std so one wrong detection cannot dominate.
    """
    pose = channels_first(np.asarray(keypoints, dtype=np.float32))
    rel, _ = to_relative(pose)
    conf = rel[:, 2, :] > 0
    neck_ok = pose[:, 2, NECK] > 0
    conf &= neck_ok[:, None]
    xy = rel[:, :2, :]
    width = _shoulder_width(xy)[conf[:, 1] & conf[:, 4]]
    mean_global = cfg.mean_2x121
    if cfg.hierarchical:
        mean_global = to_global(mean_global)
    target = float(_shoulder_width(mean_global))
    if width.size and np.median(width) > 1e-3:
        xy = xy * np.float32(target / np.median(width))
    else:  # no shoulders seen: assume the clip is in the model's own output scale
        xy = xy / np.float32(cfg.scale_factor)
    if cfg.hierarchical:
        xy = to_hierarchical(xy)
        conf[:, FACE_121] &= conf[:, [HEAD_ROOT]]
        conf[:, HAND_LEFT_121] &= conf[:, [HAND_ROOT_LEFT]]
        conf[:, HAND_RIGHT_121] &= conf[:, [HAND_ROOT_RIGHT]]
    norm = normalize(xy, cfg.mean, cfg.std)
    norm[~np.repeat(conf[:, None, :], 2, axis=1)] = 0.0
    # A wrong detection can sit hundreds of std away; keep it from dominating the template.
    return np.clip(norm, -EXAMPLE_CLIP_STD, EXAMPLE_CLIP_STD)
