"""SDT reader (splits, cropping, skipped clips) and speaker statistics on hand-made clips."""

import json

import numpy as np
import pytest

from gesturegen.audio import CLIP_FRAMES, CLIP_SAMPLES
from gesturegen.data.sdt import SDTDataset, load_split, missing_frames, write_clip, write_rows
from gesturegen.data.stats import (OLIVER_SHOULDER_PX, STD_FLOOR, compute_stats, load_stats,
                                   write_stats)
from gesturegen.skeleton import PRODUCED_137


def _pose(frames=CLIP_FRAMES, shift=0.0):
    """Every produced point at (600 + shift, 400); neck at (640, 300); shoulders 200 px apart."""
    pose = np.zeros((frames, 3, 137), np.float32)
    pose[:, 0, PRODUCED_137] = 600.0 + shift
    pose[:, 1, PRODUCED_137] = 400.0
    pose[:, 2, PRODUCED_137] = 0.9
    pose[:, :2, 1] = [640.0, 300.0]
    pose[:, :2, 2] = [540.0 + shift, 300.0]
    pose[:, :2, 5] = [740.0 + shift, 300.0]
    return pose


def _speaker(tmp_path, clips):
    """clips: list of (split, pose, audio); writes an SDT folder like the official packs."""
    rows = []
    for i, (split, pose, audio) in enumerate(clips):
        fn = f"train/npz/clip-{i}.npz"
        write_clip(tmp_path / fn, pose, audio)
        rows.append({"dataset": split, "start": 0, "end": 64, "interval_id": "v", "pose_fn": fn,
                     "audio_fn": "", "video_fn": "", "speaker": "hand"})
    write_rows(tmp_path, rows)
    return tmp_path


def test_splits_val_alias_and_crop_pad(tmp_path):
    audio = np.ones(CLIP_SAMPLES - 100, np.float32)
    d = _speaker(tmp_path, [("train", _pose(70), audio), ("val", _pose(), audio),
                            ("dev", _pose(), np.ones(CLIP_SAMPLES + 50, np.float32)),
                            ("test", _pose(), audio), ("idle", _pose(), audio)])
    train = load_split(d, "train")
    assert train["pose"].shape == (1, CLIP_FRAMES, 3, 137)  # 70 frames cropped to 64
    assert train["audio"].shape == (1, CLIP_SAMPLES) and train["audio"][0, -100:].sum() == 0
    assert len(load_split(d, "dev")["pose"]) == 2 == len(load_split(d, "val")["pose"])
    assert load_split(d, "test")["index"].tolist() == [3]
    assert load_split(d, "train", audio=False)["audio"] is None
    ds = SDTDataset(d, "val")
    assert len(ds) == 2 and ds.speaker == "hand" and ds.skipped == 0
    item = ds[1]
    assert item["pose"].shape == (64, 3, 137) and item["audio"].shape == (CLIP_SAMPLES,)
    assert item["index"] == 2 and item["pose_fn"] == "train/npz/clip-2.npz"
    with pytest.raises(ValueError, match="unknown split"):
        load_split(d, "validation")


def test_clips_with_missing_keypoints_are_skipped(tmp_path):
    bad = _pose()
    bad[10, :, 100] = 0.0  # one hand point undetected in one frame
    assert missing_frames(bad).tolist() == [i == 10 for i in range(64)]
    audio = np.zeros(CLIP_SAMPLES, np.float32)
    d = _speaker(tmp_path, [("train", _pose(), audio), ("train", bad, audio),
                            ("train", _pose(shift=4), audio)])
    data = load_split(d, "train")
    assert data["skipped"] == 1 and len(data["pose"]) == 2
    assert data["pose_fn"] == ["train/npz/clip-0.npz", "train/npz/clip-2.npz"]
    ds = SDTDataset(d, "train")
    assert ds.skipped == 1 and len(ds) == 2
    assert compute_stats(d)["num_clips"] == 2


def test_stats_hand_checked(tmp_path):
    audio = np.zeros(CLIP_SAMPLES, np.float32)
    # Two training clips that differ by a 4 px shift of everything but the neck; dev ignored.
    d = _speaker(tmp_path, [("train", _pose(shift=-2), audio), ("train", _pose(shift=2), audio),
                            ("dev", _pose(shift=50), audio)])
    path = write_stats(d)
    stats = load_stats(d)
    assert json.loads(open(path).read()) == stats
    assert stats["num_clips"] == 2 and stats["speaker"] == "hand"
    assert stats["shoulder_width"] == pytest.approx(200.0)
    assert stats["scale_factor"] == pytest.approx(OLIVER_SHOULDER_PX / 200.0)
    mean = np.array(stats["relative"]["mean"]).reshape(2, 121)
    std = np.array(stats["relative"]["std"]).reshape(2, 121)
    assert mean[0, 1] == pytest.approx(-100.0) and mean[0, 4] == pytest.approx(100.0)  # shoulders
    assert mean[0, 0] == pytest.approx(-40.0) and mean[1, 0] == pytest.approx(100.0)  # nose
    assert std[0, 0] == pytest.approx(2.0) and std[1, 0] == pytest.approx(STD_FLOOR)
    hier = np.array(stats["hierarchical"]["mean"]).reshape(2, 121)
    hstd = np.array(stats["hierarchical"]["std"]).reshape(2, 121)
    # Face points sit on the nose tip and hand points on the wrists: 0 offset, no spread.
    assert np.allclose(hier[:, 9:39], 0) and np.allclose(hier[:, 79:], 0)
    assert np.allclose(hstd[:, 79:], STD_FLOOR) and hstd[0, 39] == pytest.approx(2.0)


def test_load_stats_rejects_bad_files(tmp_path):
    with pytest.raises(ValueError, match="dataset stats"):
        load_stats(tmp_path)
    (tmp_path / "stats.json").write_text('{"format": "gesturegen-speaker-stats", "version": 9}')
    with pytest.raises(ValueError, match="version 9"):
        load_stats(tmp_path)
    (tmp_path / "stats.json").write_text("{not json")
    with pytest.raises(ValueError, match="not a readable"):
        load_stats(tmp_path)


def test_reader_errors_name_the_file(tmp_path):
    with pytest.raises(ValueError, match="processed_137.csv"):
        load_split(tmp_path, "train")
    (tmp_path / "processed_137.csv").write_text("dataset,pose_fn\ntrain,gone.npz\n")
    with pytest.raises(ValueError, match="gone.npz.*missing"):
        load_split(tmp_path, "train")
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    (tmp_path / "processed_137.csv").write_text("dataset,pose_fn\ntrain,bad.npz\n")
    with pytest.raises(ValueError, match="bad.npz"):
        SDTDataset(tmp_path, "train")
    (tmp_path / "processed_137.csv").write_text("split,file\ntrain,bad.npz\n")
    with pytest.raises(ValueError, match="lacks the column"):
        load_split(tmp_path, "train")
