"""Per-speaker pose statistics (mean/std of the 121-point forms, scale factor) as stats.json."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gesturegen.data.sdt import load_split
from gesturegen.files import atomic_path
from gesturegen.skeleton import NUM_LANDMARKS, to_hierarchical, to_relative

STATS_NAME = "stats.json"
STATS_FORMAT = "gesturegen-speaker-stats"
STATS_VERSION = 1
OLIVER_SHOULDER_PX = 331.0850066245443  # px, the reference speaker's mean shoulder width
# std floor, px: a point that never moves (std 0) would make normalisation divide by zero;
# real keypoints move by whole pixels, so 1e-3 px changes no real std and maps a constant
# point to 0 instead of NaN/Inf.
STD_FLOOR = 1e-3
CHUNK = 256  # clips per accumulation step: bounds memory for large speakers

__all__ = ["compute_stats", "write_stats", "load_stats", "pose_stats", "STATS_NAME",
           "OLIVER_SHOULDER_PX", "STD_FLOOR"]


class _Moments:
    """Running sum and sum of squares in float64, shifted by the first sample for precision."""

    def __init__(self):
        self.n, self.shift, self.s1, self.s2 = 0, None, 0.0, 0.0

    def add(self, x: np.ndarray) -> None:  # x (M, 242)
        if self.shift is None:
            self.shift = x[0].copy()
        d = x - self.shift
        self.n += x.shape[0]
        self.s1 = self.s1 + d.sum(0)
        self.s2 = self.s2 + (d * d).sum(0)

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        m = self.s1 / self.n
        var = np.maximum(self.s2 / self.n - m * m, 0.0)
        return m + self.shift, np.maximum(np.sqrt(var), STD_FLOOR)


def pose_stats(poses: np.ndarray, speaker: str = "") -> dict:
    """Statistics of clips (N, F, 3, 137) in stored pixels, in the stats.json layout."""
    poses = np.asarray(poses)
    if poses.ndim != 4 or poses.shape[0] == 0:
        raise ValueError(f"need at least one clip of shape (F, 3, 137) to compute statistics, "
                         f"got an array of shape {poses.shape}")
    rel_m, hier_m, widths = _Moments(), _Moments(), []
    for start in range(0, poses.shape[0], CHUNK):
        frames = poses[start:start + CHUNK].astype(np.float64).reshape(-1, *poses.shape[2:])
        rel, _ = to_relative(frames)
        rel_m.add(rel[:, :2, :].reshape(-1, 2 * NUM_LANDMARKS))  # x row then y row
        hier_m.add(to_hierarchical(rel)[:, :2, :].reshape(-1, 2 * NUM_LANDMARKS))
        widths.append(np.linalg.norm(frames[:, :2, 2] - frames[:, :2, 5], axis=-1))
    width = float(np.concatenate(widths).mean())
    if not width > 0:
        raise ValueError("mean shoulder width is 0 px: keypoints 2 and 5 (shoulders) are "
                         "missing in every frame")
    (rm, rs), (hm, hs) = rel_m.result(), hier_m.result()
    return {
        "format": STATS_FORMAT, "version": STATS_VERSION, "speaker": speaker,
        "num_clips": int(poses.shape[0]), "shoulder_width": width,
        "scale_factor": OLIVER_SHOULDER_PX / width,
        "relative": {"mean": rm.tolist(), "std": rs.tolist()},
        "hierarchical": {"mean": hm.tolist(), "std": hs.tolist()},
    }


def compute_stats(speaker_dir, split: str = "train") -> dict:
    """Statistics of a speaker folder's training clips (clips with missing points excluded)."""
    data = load_split(speaker_dir, split, audio=False)
    if len(data["pose"]) == 0:
        raise ValueError(f"{speaker_dir}: no usable {split} clips to compute statistics from "
                         f"({data['skipped']} skipped for missing keypoints)")
    return pose_stats(data["pose"], data["speaker"])


def write_stats(speaker_dir, stats: dict | None = None) -> str:
    """Compute (unless given) and save `<speaker_dir>/stats.json` atomically; returns its path."""
    stats = compute_stats(speaker_dir) if stats is None else stats
    path = Path(speaker_dir) / STATS_NAME
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as f:
        json.dump(stats, f, indent=1)
        f.write("\n")
    return str(path)


def load_stats(speaker_dir) -> dict:
    """Read and check `<speaker_dir>/stats.json` (or a stats.json path given directly)."""
    path = Path(speaker_dir)
    if path.is_dir():
        path = path / STATS_NAME
    if not path.is_file():
        raise ValueError(f"{path}: speaker statistics not found; run "
                         f"`gesturegen dataset stats {path.parent}`")
    try:
        stats = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a readable statistics JSON ({e})") from e
    if not isinstance(stats, dict) or stats.get("format") != STATS_FORMAT:
        raise ValueError(f"{path}: not a gesturegen speaker statistics file")
    if stats.get("version") != STATS_VERSION:
        raise ValueError(f"{path}: statistics version {stats.get('version')} is not supported "
                         f"(this gesturegen reads version {STATS_VERSION}); recompute them")
    for form in ("relative", "hierarchical"):
        for key in ("mean", "std"):
            values = (stats.get(form) or {}).get(key)
            if not isinstance(values, list) or len(values) != 2 * NUM_LANDMARKS:
                raise ValueError(f"{path}: '{form}.{key}' must hold {2 * NUM_LANDMARKS} numbers")
    if not float(stats.get("scale_factor", 0)) > 0:
        raise ValueError(f"{path}: 'scale_factor' must be a positive number")
    return stats
