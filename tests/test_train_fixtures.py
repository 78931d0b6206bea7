"""A tiny speaker in the SDT layout, written by the tests themselves (random but smooth poses)."""

import csv
import json
import os

import numpy as np
import pytest

from gesturegen import skeleton

CLIP_SAMPLES = 68267  # audio samples per clip in the SDT packs
SR = 16000  # Hz


def _base_pose(rng):
    """A plausible (2, 137) pixel skeleton: points scattered around a neck at (640, 300)."""
    xy = np.zeros((2, 137), np.float32)
    xy[0] = 640 + rng.normal(0, 80, 137)
    xy[1] = 300 + rng.normal(0, 60, 137)
    xy[:, 1] = (640, 300)
    return xy


def make_clip(rng, base, frames=64):
    """(frames, 3, 137) pose with slow sinusoidal motion, and a matching babble-ish wave."""
    t = np.arange(frames)[:, None] / 15.0
    freq = rng.uniform(0.3, 1.5, (1, 137))
    phase = rng.uniform(0, 2 * np.pi, (1, 137))
    amp = rng.uniform(2, 20)
    pose = np.zeros((frames, 3, 137), np.float32)
    pose[:, 0] = base[0] + amp * np.sin(2 * np.pi * freq * t + phase)
    pose[:, 1] = base[1] + amp * np.cos(2 * np.pi * freq * t + phase)
    pose[:, 2] = 0.9
    n = np.arange(CLIP_SAMPLES) / SR
    wave = (0.1 * np.sin(2 * np.pi * rng.uniform(100, 300) * n)
            * (1 + np.sin(2 * np.pi * amp / 10 * n))).astype(np.float32)
    wave += rng.normal(0, 0.01, CLIP_SAMPLES).astype(np.float32)
    return pose, wave


def write_speaker(root, name="tiny", n_train=12, n_dev=4, seed=0, pose_shape=None):
    """Write <root>/<name>/ with processed_137.csv, clips/*.npz and stats.json; return it."""
    rng = np.random.default_rng(seed)
    folder = os.path.join(root, name)
    os.makedirs(os.path.join(folder, "clips"), exist_ok=True)
    base = _base_pose(rng)
    rows, rels = [], []
    for i in range(n_train + n_dev):
        pose, wave = make_clip(rng, base)
        if pose_shape is not None:
            pose = np.zeros(pose_shape, np.float32)
        fn = f"clips/{i:04d}.npz"
        np.savez(os.path.join(folder, fn), pose=pose, audio=wave)
        split = "train" if i < n_train else "dev"
        rows.append({"dataset": split, "pose_fn": fn, "speaker": name})
        if split == "train" and pose_shape is None:
            rels.append(skeleton.to_relative(pose)[0][:, :2])
    with open(os.path.join(folder, "processed_137.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["dataset", "pose_fn", "speaker"])
        w.writeheader()
        w.writerows(rows)
    rel = np.concatenate(rels) if rels else np.ones((1, 2, 121), np.float32)
    hier = skeleton.to_hierarchical(rel)
    stats = {"format": "gesturegen-speaker-stats", "version": 1, "speaker": name,
             "num_clips": n_train, "shoulder_width": 331.085, "scale_factor": 1.0,
             "relative": {"mean": rel.mean(0).ravel().tolist(),
                          "std": (rel.std(0) + 1e-3).ravel().tolist()},
             "hierarchical": {"mean": hier.mean(0).ravel().tolist(),
                              "std": (hier.std(0) + 1e-3).ravel().tolist()}}
    with open(os.path.join(folder, "stats.json"), "w") as f:
        json.dump(stats, f)
    return folder


@pytest.fixture(scope="session")
def tiny_speaker(tmp_path_factory):
    """A 12-train / 4-dev clip speaker shared by the train tests (read-only)."""
    return write_speaker(str(tmp_path_factory.mktemp("speakers")))


def test_fixture_writes_the_sdt_layout(tmp_path):
    folder = write_speaker(str(tmp_path), n_train=2, n_dev=1)
    with np.load(os.path.join(folder, "clips", "0000.npz")) as z:
        assert z["pose"].shape == (64, 3, 137) and z["audio"].shape == (CLIP_SAMPLES,)
    with open(os.path.join(folder, "stats.json")) as f:
        assert len(json.load(f)["hierarchical"]["std"]) == 242



@pytest.fixture(autouse=True)
def one_torch_thread():
    """Tiny models gain nothing from threads, and on a busy 2-core box spinning threads cost."""
    torch = pytest.importorskip("torch")
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
