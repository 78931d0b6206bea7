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
