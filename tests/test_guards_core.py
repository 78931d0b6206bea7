"""Guards for slips the round trips cannot see: which points are kept, which wrist a hand
hangs on, the example clip's tail window, and E_lip's per-clip normalisation."""

import numpy as np
import pytest

from gesturegen import metrics as M
from gesturegen import skeleton as sk
from gesturegen import templates


def test_the_kept_face_points_of_body25_are_the_eyes_not_the_ears():
    names = sk.keypoint_names()
    kept_body = [names[i] for i in sk.KEEP_122 if i < 25]
    assert kept_body == ["nose", "neck", "right_shoulder", "right_elbow", "right_wrist",
                         "left_shoulder", "left_elbow", "left_wrist", "right_eye", "left_eye"]
    # A pose placed back: the eyes come back where they were, the ears are not produced.
    pose = np.zeros((1, 3, sk.NUM_KEYPOINTS), np.float32)
    pose[0, :2] = np.arange(2 * sk.NUM_KEYPOINTS, dtype=np.float32).reshape(2, -1) + 1
    pose[0, 2] = 1
    back = sk.to_absolute(*sk.to_relative(pose))
    for eye in (15, 16):
        np.testing.assert_allclose(back[0, :, eye], pose[0, :, eye])
    assert np.all(back[0, :, [17, 18]] == 0)


def _neck_relative(seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-200, 200, (4, 2, sk.NUM_LANDMARKS)).astype(np.float32)


@pytest.mark.parametrize("hand, root, other", [
    (sk.HAND_LEFT_121, sk.HAND_ROOT_LEFT, sk.HAND_ROOT_RIGHT),
    (sk.HAND_RIGHT_121, sk.HAND_ROOT_RIGHT, sk.HAND_ROOT_LEFT),
])
def test_each_hand_hangs_on_its_own_wrist(hand, root, other):
    rel = _neck_relative()
    parted = sk.to_hierarchical(rel)
    np.testing.assert_allclose(parted[..., hand], rel[..., hand] - rel[..., [root]], atol=1e-4)
    # Going back: moving this wrist carries its hand along, moving the other wrist does not.
    moved = parted.copy()
    moved[..., :, root] += 50.0
    moved[..., :, other] -= 70.0
    glob = sk.to_global(moved)
    np.testing.assert_allclose(glob[..., hand], rel[..., hand] + 50.0, atol=1e-3)


def test_face_hangs_on_the_nose_tip():
    rel = _neck_relative(1)
    parted = sk.to_hierarchical(rel)
    face = [i for i in range(sk.FACE_121.start, sk.FACE_121.stop) if i != sk.HEAD_ROOT]
    np.testing.assert_allclose(parted[..., face], rel[..., face] - rel[..., [sk.HEAD_ROOT]],
                               atol=1e-4)


@pytest.mark.parametrize("frames, starts", [
    (64, [0]), (90, [0, 26]), (96, [0, 32]), (97, [0, 32, 33]), (160, [0, 32, 64, 96]),
])
def test_example_windows_cover_the_tail(frames, starts):
    got = templates.example_windows(frames)
    assert got == starts and got[-1] + templates.CLIP_FRAMES == frames


def test_from_example_encodes_the_last_frames_too():
    poses = np.zeros((90, 2, 121), np.float32)
    poses[-5:] = 1.0  # only the tail carries anything
    seen = []

    def encode(batch):
        seen.append(batch.copy())
        return batch.reshape(len(batch), -1).mean(axis=1, keepdims=True)

    vec = templates.from_example(poses, encode)
    assert seen[0].shape == (2, 64, 2, 121)
    assert vec[0] == pytest.approx(np.mean([0.0, 5 / 64]))


def lips(openings):
    """A (F, 137, 3) clip whose inner-lip opening per frame is `openings` px."""
    kp = np.zeros((len(openings), sk.NUM_KEYPOINTS, 3), np.float32)
    kp[:, sk.LIP_UPPER_137, :2] = [10.0, 20.0]
    kp[:, sk.LIP_LOWER_137, 0] = 10.0
    kp[:, sk.LIP_LOWER_137, 1] = 20.0 + np.asarray(openings, np.float32)
    return kp


def test_lip_sync_error_normalises_each_clip_by_its_own_maximum():
    # Clip 1: |d - d^| = 1 each frame, max d^ = 2 -> 0.5. Clip 2: |d - d^| = 1, max d^ = 8 ->
    # 0.125. The mean of the two is 0.3125; one global maximum (8) would give 0.125.
    pred = np.stack([lips([2, 3, 1]), lips([7, 9, 5])])
    gt = np.stack([lips([1, 2, 2]), lips([8, 8, 4])])
    eps = M.LIP_EPS
    want = (1 / (2 + eps) + 1 / (8 + eps)) / 2
    assert M.lip_sync_error(pred, gt) == pytest.approx(want)
    assert M.lip_sync_error(pred[:1], gt[:1]) == pytest.approx(1 / (2 + eps))
