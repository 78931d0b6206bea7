"""Layout, round trips and missing points of gesturegen.skeleton."""

import numpy as np
import pytest

from gesturegen import skeleton as sk


def random_pose(frames=5, seed=0):
    rng = np.random.default_rng(seed)
    pose = np.zeros((frames, 3, sk.NUM_KEYPOINTS), np.float32)
    pose[:, :2] = rng.uniform(100, 1000, (frames, 2, sk.NUM_KEYPOINTS))
    pose[:, 2] = rng.uniform(0.5, 1.0, (frames, sk.NUM_KEYPOINTS))
    pose[:, :, ~sk.PRODUCED_137] = 0
    return pose


def test_layout_sizes_and_roots():
    assert len(sk.KEEP_122) == 122 and len(sk.KEEP_121) == sk.NUM_LANDMARKS
    assert sk.PRODUCED_137.sum() == 122
    assert len(sk.keypoint_names()) == sk.NUM_KEYPOINTS
    # Roots in 121 indexing point at the right 137 points: nose tip, wrists, inner lips.
    assert sk.KEEP_121[sk.HEAD_ROOT] == 25 + 30
    assert sk.KEEP_121[sk.HAND_ROOT_LEFT] == 7 and sk.KEEP_121[sk.HAND_ROOT_RIGHT] == 4
    assert sk.KEEP_121[sk.LIP_UPPER] == sk.LIP_UPPER_137 == 25 + 62
    assert sk.KEEP_121[sk.LIP_LOWER] == sk.LIP_LOWER_137 == 25 + 66
    assert list(sk.KEEP_121[sk.HAND_LEFT_121]) == list(range(95, 116))
    assert list(sk.KEEP_121[sk.HAND_RIGHT_121]) == list(range(116, 137))


def test_edges_are_valid_and_cover_every_produced_point():
    edges = sk.BODY_EDGES + sk.FACE_EDGES + sk.HAND_EDGES
    assert len(sk.EDGE_COLORS) == len(sk.BODY_EDGES)
    touched = {i for e in edges for i in e}
    assert all(0 <= i < sk.NUM_KEYPOINTS for i in touched)
    # Every produced point but the two pupils (drawn as dots) is on some edge.
    missing = set(np.flatnonzero(sk.PRODUCED_137)) - touched
    assert missing == {25 + 68, 25 + 69}
    assert len(sk.HAND_EDGES) == 2 * 20  # 5 fingers x 4 bones per hand


def test_relative_absolute_round_trip_and_missing_points():
    pose = random_pose()
    rel, neck = sk.to_relative(pose)
    assert rel.shape == (5, 3, 121) and neck.shape == (5, 2)
    back = sk.to_absolute(rel, neck)
    np.testing.assert_allclose(back[:, :2, sk.PRODUCED_137], pose[:, :2, sk.PRODUCED_137], atol=1e-4)
    # Legs, ears, feet and mid-hip come back as x = y = c = 0.
    assert np.all(back[:, :, ~sk.PRODUCED_137] == 0)
    two = sk.to_absolute(rel[:, :2], neck)
    assert np.all(two[:, 2, sk.PRODUCED_137] == 1) and np.all(two[:, 2, ~sk.PRODUCED_137] == 0)


def test_hierarchical_round_trip_and_roots_unchanged():
    rel, _ = sk.to_relative(random_pose(seed=1))
    parted = sk.to_hierarchical(rel)
    for root in (sk.HEAD_ROOT, sk.HAND_ROOT_LEFT, sk.HAND_ROOT_RIGHT):
        np.testing.assert_array_equal(parted[..., root], rel[..., root])
    # A fingertip becomes relative to its wrist.
    tip = sk.HAND_LEFT_121.start + 8
    np.testing.assert_allclose(parted[:, :2, tip], rel[:, :2, tip] - rel[:, :2, sk.HAND_ROOT_LEFT], atol=1e-4)
    np.testing.assert_allclose(sk.to_global(parted), rel, atol=1e-4)
    np.testing.assert_array_equal(parted[:, 2], rel[:, 2])


def test_normalize_round_trip_with_flat_and_shaped_stats():
    rel, _ = sk.to_relative(random_pose(seed=2))
    rng = np.random.default_rng(3)
    mean, std = rng.normal(size=242), rng.uniform(1, 50, size=242)
    x = sk.normalize(rel[:, :2], mean, std)
    assert x.dtype == np.float32
    np.testing.assert_allclose(sk.denormalize(x, mean.reshape(2, 121), std), rel[:, :2], rtol=1e-5, atol=1e-3)
    # x row then y row: the first 121 values belong to x.
    np.testing.assert_allclose(x[:, 0, 0], (rel[:, 0, 0] - mean[0]) / std[0], rtol=1e-5)
    with pytest.raises(ValueError, match="242"):
        sk.normalize(rel[:, :2], mean[:10], std[:10])


def test_bad_shapes_are_value_errors():
    with pytest.raises(ValueError):
        sk.to_relative(np.zeros((4, 137, 3)))
    with pytest.raises(ValueError):
        sk.to_absolute(np.zeros((4, 2, 120)), np.zeros((4, 2)))


def test_layout_conversions_are_inverse():
    pose = random_pose()
    np.testing.assert_array_equal(sk.channels_first(sk.frames_major(pose)), pose)
    assert sk.frames_major(pose).shape == (5, 137, 3)
