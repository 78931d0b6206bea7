"""Guards on outputs: a batch resumes folder outputs too, and every finger is drawn in its
own colour on both hands."""

from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from gesturegen import render, skeleton
from gesturegen.batch import run_batch

TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"


def test_batch_resume_skips_finished_openpose_folders(tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    src.mkdir()
    rng = np.random.default_rng(0)
    for name in ("a.wav", "b.wav"):
        sf.write(src / name, (rng.standard_normal(12000) * 0.1).astype(np.float32), 16000)
    first = run_batch(src, out, model=TINY, fmt="openpose", progress=False)
    assert first.done == ["a.wav", "b.wav"] and (out / "a").is_dir()
    stamp = {p: p.stat().st_mtime_ns for p in out.rglob("*.json")}
    again = run_batch(src, out, model=TINY, fmt="openpose", progress=False)
    assert again.done == [] and again.skipped == ["a.wav", "b.wav"]
    assert {p: p.stat().st_mtime_ns for p in out.rglob("*.json")} == stamp


def _spread_hands(height=720):
    """Both hands with the five fingers on separate rows, everything else not produced."""
    kp = np.zeros((skeleton.NUM_KEYPOINTS, 3), np.float32)
    for h, hand in enumerate((skeleton.HAND_LEFT, skeleton.HAND_RIGHT)):
        x0 = 100 + 600 * h
        kp[hand.start] = (x0, height / 2, 1)  # wrist
        for finger in range(5):
            for j in range(4):  # joints 1..4 of the finger, 100 px apart, on row `finger`
                kp[hand.start + 1 + 4 * finger + j] = (x0 + 60 + 100 * j, 80 + 130 * finger, 1)
    return kp


@pytest.mark.parametrize("hand", [skeleton.HAND_LEFT, skeleton.HAND_RIGHT])
def test_each_finger_is_drawn_in_its_colour(hand):
    kp = _spread_hands()
    canvas = render.draw_skeleton(np.zeros((720, 1280, 3), np.uint8), kp)
    for finger, colour in enumerate(render.FINGER_COLORS):
        for bone in range(3):  # joint 1-2, 2-3, 3-4 (the tip bone last)
            a = kp[hand.start + 1 + 4 * finger + bone, :2]
            b = kp[hand.start + 2 + 4 * finger + bone, :2]
            x, y = np.rint((a + b) / 2).astype(int)
            got = canvas[y, x].astype(int)
            assert np.abs(got - colour).max() <= 40, (finger, bone, got.tolist(), colour)


def test_a_folder_with_keypoints_and_other_files_is_not_replaced(tmp_path):
    from gesturegen.writers import write_keypoints

    out = tmp_path / "mixed"
    write_keypoints(out, np.ones((2, 137, 3), np.float32))  # an earlier output ...
    (out / "notes.txt").write_text("precious")  # ... that someone has put a file into since
    with pytest.raises(ValueError, match="other than"):
        write_keypoints(out, np.zeros((3, 137, 3), np.float32))
    assert (out / "notes.txt").read_text() == "precious" and len(list(out.iterdir())) == 3


def test_gaps_of_exactly_the_limit_are_filled_one_more_is_not():
    from gesturegen.data.openpose_import import MAX_GAP, fill_gaps

    kp = np.zeros((30, 137, 3), np.float32)
    kp[:, 4] = np.stack([np.arange(30) * 2.0 + 100, np.full(30, 50.0), np.full(30, 0.9)], -1)
    lost = kp.copy()
    lost[5:5 + MAX_GAP, 4] = 0.0  # the longest gap that is interpolated
    lost[15:16 + MAX_GAP, 4] = 0.0  # one frame longer: left missing
    out = fill_gaps(lost)
    np.testing.assert_allclose(out[5:5 + MAX_GAP, 4], kp[5:5 + MAX_GAP, 4], atol=1e-4)
    assert np.all(out[15:16 + MAX_GAP, 4] == 0)


@pytest.mark.parametrize("n", [450, 901, 2000])
def test_train_dev_and_test_clips_share_no_frame(n):
    from gesturegen.audio import CLIP_FRAMES
    from gesturegen.data.openpose_import import split_clips

    clips = split_clips(np.ones(n, bool))
    frames = {s: set() for s in ("train", "dev", "test")}
    for split, start in clips:
        frames[split].update(range(start, start + CLIP_FRAMES))
    assert all(frames.values())
    assert not frames["train"] & frames["dev"] and not frames["dev"] & frames["test"]
    assert max(frames["train"]) < min(frames["dev"]) <= max(frames["dev"]) < min(frames["test"])


def test_a_point_near_one_edge_is_not_missing():
    from gesturegen.data.sdt import MISSING_PX, missing_frames

    pose = np.full((3, 3, 137), 300.0, np.float32)
    pose[1, :2, 4] = (1.0, 300.0)  # right wrist at the left edge: seen
    pose[2, :2, 4] = (300.0, MISSING_PX)  # at the top edge: seen
    assert missing_frames(pose).tolist() == [False, False, False]
    pose[0, :2, 4] = (0.0, 0.0)  # OpenPose's undetected point
    assert missing_frames(pose).tolist() == [True, False, False]
