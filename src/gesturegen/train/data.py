"""Training data in memory: mel features and normalised model-space targets of an SDT split."""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass

import numpy as np

from gesturegen import audio, skeleton
from gesturegen.data.sdt import load_split
from gesturegen.data.stats import load_stats
from gesturegen.frontend import CLIP_AUDIO, CLIP_FRAMES, pad_or_trim

MEL_FRAMES = CLIP_AUDIO // audio.HOP_LENGTH + 1  # 427 mel frames per clip


def crop_pad(wave: np.ndarray, length: int = CLIP_AUDIO) -> np.ndarray:
    """Crop or zero-pad a wave to `length` samples [default: a training clip's 68266]."""
    return pad_or_trim(wave, length)


def clip_features(wave: np.ndarray) -> np.ndarray:
    """(80, 427) power mel of one clip's audio, exactly as the runtime computes a mel."""
    return audio.mel_spectrogram(crop_pad(wave))


def form_stats(stats: dict, hierarchical: bool, where: str = "stats.json"):
    """(mean, std) of shape (2, 121) for the chosen pose form, checked."""
    key = "hierarchical" if hierarchical else "relative"
    try:
        mean = np.asarray(stats[key]["mean"], dtype=np.float32).reshape(2, skeleton.NUM_LANDMARKS)
        std = np.asarray(stats[key]["std"], dtype=np.float32).reshape(2, skeleton.NUM_LANDMARKS)
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{where}: no usable '{key}' mean/std of 242 values ({e}); "
                         "recompute it with `gesturegen dataset stats`") from e
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
        raise ValueError(f"{where}: '{key}' statistics hold non-finite or non-positive std; "
                         "recompute it with `gesturegen dataset stats`")
    return mean, std


def pose_targets(pose: np.ndarray, mean, std, hierarchical: bool) -> np.ndarray:
    """(F, 3, 137) pixel pose -> (F, 2, 121) normalised model-space target."""
    rel, _ = skeleton.to_relative(pose)
    if hierarchical:
        rel = skeleton.to_hierarchical(rel)
    return skeleton.normalize(rel[..., :2, :], mean, std)


def _read_split(speaker_dir: str, split: str):
    """Yield (pose, audio, pose_fn) of every usable clip of a split (the data package's reader;
    clips with undetected keypoints are left out there)."""
    clips = load_split(speaker_dir, split)
    for pose, wave, name in zip(clips["pose"], clips["audio"], clips["pose_fn"]):
        yield pose, wave, name


@dataclass
class ClipSet:
    """One split in memory: mel (N, 80, 427), poses (N, 64, 2, 121), clip names."""

    mel: np.ndarray
    poses: np.ndarray
    names: list
    speaker_dir: str
    split: str

    def __len__(self):
        return len(self.names)

    def fingerprint(self) -> str:
        """sha256 of the ordered clip names: ties templates to the clips they belong to."""
        return hashlib.sha256("\n".join(self.names).encode()).hexdigest()


def load_clips(speaker_dir, split: str, stats: dict, hierarchical: bool,
               allow_empty: bool = False) -> ClipSet:
    """Read a split, check each clip, and precompute features and targets once."""
    speaker_dir = os.fspath(speaker_dir)
    mean, std = form_stats(stats, hierarchical, os.path.join(speaker_dir, "stats.json"))
    mels, poses, names = [], [], []
    for pose, wave, name in _read_split(speaker_dir, split):
        where = os.path.join(speaker_dir, name)
        pose = np.asarray(pose, dtype=np.float32)
        if pose.ndim != 3 or pose.shape[0] < CLIP_FRAMES or pose.shape[1:] != (3, 137):
            raise ValueError(f"{where}: pose has shape {pose.shape}, expected "
                             f"({CLIP_FRAMES}, 3, 137); re-create the clip")
        wave = np.asarray(wave)
        if wave.ndim != 1 or wave.size == 0:
            raise ValueError(f"{where}: audio has shape {wave.shape}, expected a 1-D 16 kHz "
                             "wave; re-create the clip")
        audio.validate_wave(wave, where)
        target = pose_targets(pose[:CLIP_FRAMES], mean, std, hierarchical)
        if not np.all(np.isfinite(target)):
            raise ValueError(f"{where}: pose has NaN or Inf values; re-create the clip")
        mels.append(clip_features(wave))
        poses.append(target)
        names.append(name)
    if not names and not allow_empty:
        raise ValueError(f"{speaker_dir}: no '{split}' clips; check processed_137.csv "
                         "(column 'dataset') or build the set with `gesturegen dataset`")
    shape_mel = (0, audio.N_MELS, MEL_FRAMES)
    shape_pose = (0, CLIP_FRAMES, 2, skeleton.NUM_LANDMARKS)
    return ClipSet(
        mel=np.stack(mels).astype(np.float32) if mels else np.zeros(shape_mel, np.float32),
        poses=np.stack(poses).astype(np.float32) if poses else np.zeros(shape_pose, np.float32),
        names=names, speaker_dir=speaker_dir, split=split)


def load_speaker_stats(speaker_dir) -> dict:
    """The speaker's stats.json as the data package reads it."""
    return load_stats(os.fspath(speaker_dir))
