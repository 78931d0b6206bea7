"""The SDT dataset layout: processed_137.csv + one NPZ per 64-frame clip; reader and writer."""

from __future__ import annotations

import csv
import io
import os
import zipfile
from pathlib import Path

import numpy as np

from gesturegen.audio import CLIP_FRAMES, CLIP_SAMPLES, FPS
from gesturegen.files import atomic_path
from gesturegen.frontend import pad_or_trim
from gesturegen.skeleton import KEEP_122, NUM_KEYPOINTS, frames_major

CSV_NAME = "processed_137.csv"
CSV_COLUMNS = ["dataset", "start", "end", "interval_id", "pose_fn", "audio_fn", "video_fn",
               "speaker"]
SPLITS = ("train", "dev", "test")
SPLIT_ALIASES = {"train": ("train",), "dev": ("dev", "val"), "val": ("dev", "val"),
                 "test": ("test",)}
MISSING_PX = 3.0  # a point at x <= 3 and y <= 3 px is undetected (the reference's outlier rule)

__all__ = ["SDTDataset", "load_split", "read_rows", "write_rows", "write_clip", "read_clip",
           "render_clip",
           "missing_frames", "CSV_NAME", "CSV_COLUMNS", "SPLITS"]


def _split_values(split: str) -> tuple[str, ...]:
    if split not in SPLIT_ALIASES:
        raise ValueError(f"unknown split {split!r}: use one of train, dev (or val), test")
    return SPLIT_ALIASES[split]


def read_rows(speaker_dir) -> list[dict]:
    """All rows of `<speaker_dir>/processed_137.csv` as dicts (csv module, no pandas)."""
    path = Path(speaker_dir) / CSV_NAME
    if not path.is_file():
        raise ValueError(f"{path}: not found; a speaker folder needs {CSV_NAME} "
                         f"(make one with `gesturegen dataset synth` or `dataset import`)")
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        missing = {"dataset", "pose_fn"} - set(reader.fieldnames or [])
        if missing:
            raise ValueError(f"{path}: lacks the column(s) {', '.join(sorted(missing))}")
        return list(reader)


def write_rows(speaker_dir, rows: list[dict], columns=CSV_COLUMNS, name: str = CSV_NAME) -> str:
    """Write rows (dicts) as a CSV beside the clips, atomically; returns the path."""
    path = Path(speaker_dir) / name
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n",
                            extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8", newline="") as f:
        f.write(buf.getvalue())
    return str(path)


def write_clip(path, pose: np.ndarray, audio: np.ndarray) -> None:
    """One clip NPZ as the SDT packs store it: pose (64, 3, 137), audio (n,) float32.

    Uncompressed zip with fixed member names and numpy's fixed zip timestamps: the same arrays
    always give the same bytes.
    """
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, pose=np.asarray(pose, np.float32), audio=np.asarray(audio, np.float32))


def check_target(speaker_dir: Path, overwrite: bool) -> None:
    """Refuse to write into a speaker folder that already holds files, unless overwriting."""
    if speaker_dir.exists() and any(speaker_dir.iterdir()) and not overwrite:
        raise ValueError(f"{speaker_dir}: already holds files; choose another -o or --speaker, "
                         f"or pass --overwrite")


def _clip_path(speaker_dir: Path, pose_fn: str) -> Path:
    return Path(os.path.join(speaker_dir, pose_fn))  # absolute pose_fn stays absolute


def _fit_pose(pose: np.ndarray, path) -> np.ndarray:
    if pose.ndim != 3 or pose.shape[1:] != (3, NUM_KEYPOINTS) or pose.shape[0] < CLIP_FRAMES:
        raise ValueError(f"{path}: 'pose' has shape {pose.shape}, expected "
                         f"({CLIP_FRAMES}, 3, {NUM_KEYPOINTS}); is this an SDT clip?")
    return np.asarray(pose[:CLIP_FRAMES], dtype=np.float32)


def _fit_audio(audio: np.ndarray, path) -> np.ndarray:
    """Crop or zero-pad to CLIP_SAMPLES, as the reference's crop_pad_audio."""
    return pad_or_trim(np.asarray(audio, dtype=np.float32).reshape(-1), CLIP_SAMPLES)


def read_clip(path, audio: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """(pose (64, 3, 137) float32, audio (68267,) float32 or None) of one clip NPZ."""
    if not Path(path).is_file():
        raise ValueError(f"{path}: clip file listed in {CSV_NAME} is missing")
    try:
        with np.load(path, allow_pickle=False) as z:
            pose = z["pose"]
            wave = z["audio"] if audio else None
    except (OSError, KeyError, EOFError, ValueError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path}: not a readable SDT clip NPZ with 'pose' and 'audio' "
                         f"({e})") from e
    return _fit_pose(pose, path), (_fit_audio(wave, path) if audio else None)


def missing_frames(pose: np.ndarray) -> np.ndarray:
    """(..., F) bool: frames where any produced point is undetected (x <= 3 and y <= 3 px).

    The reference preprocessing deletes such frames (2_2_remove_outlier.py) and a clip that
    would contain one is never made, so a reader skips the whole clip.
    """
    xy = np.asarray(pose)[..., :2, KEEP_122]
    return np.any((xy[..., 0, :] <= MISSING_PX) & (xy[..., 1, :] <= MISSING_PX), axis=-1)


def _select(speaker_dir, split: str) -> list[tuple[int, dict]]:
    wanted = _split_values(split)
    return [(i, r) for i, r in enumerate(read_rows(speaker_dir))
            if r["dataset"].strip() in wanted]


def load_split(speaker_dir, split: str, audio: bool = True, limit: int | None = None) -> dict:
    """Every usable clip of a split at once (numpy only, no torch).

    Returns pose (N, 64, 3, 137) float32, audio (N, 68267) float32 (None if audio=False),
    pose_fn (list of N str), index (N,) row numbers in the CSV, skipped (clips dropped for
    missing keypoints), speaker.
    """
    speaker_dir = Path(speaker_dir)
    rows = _select(speaker_dir, split)
    if limit is not None:
        rows = rows[:limit]
    poses = np.empty((len(rows), CLIP_FRAMES, 3, NUM_KEYPOINTS), np.float32)
    waves = np.empty((len(rows), CLIP_SAMPLES), np.float32) if audio else None
    names, index, n = [], [], 0
    for i, row in rows:
        pose, wave = read_clip(_clip_path(speaker_dir, row["pose_fn"]), audio=audio)
        if missing_frames(pose).any():
            continue
        poses[n] = pose
        if audio:
            waves[n] = wave
        names.append(row["pose_fn"])
        index.append(i)
        n += 1
    return {"pose": poses[:n], "audio": waves[:n] if audio else None, "pose_fn": names,
            "index": np.array(index, dtype=np.int64), "skipped": len(rows) - n,
            "speaker": _speaker(speaker_dir, rows)}


def _speaker(speaker_dir: Path, rows) -> str:
    for _, row in rows:
        if row.get("speaker"):
            return row["speaker"]
    return speaker_dir.resolve().name


class SDTDataset:
    """One split of an SDT speaker folder; item i -> dict(pose, audio, pose_fn, index).

    Clips with undetected keypoints are left out at construction (`.skipped` counts them);
    `index` is the clip's row in processed_137.csv.
    """

    def __init__(self, speaker_dir, split: str = "train"):
        self.speaker_dir = Path(speaker_dir)
        self.split = "dev" if split == "val" else split
        rows = _select(self.speaker_dir, split)
        self.speaker = _speaker(self.speaker_dir, rows)
        self._rows = []
        for i, row in rows:
            pose, _ = read_clip(_clip_path(self.speaker_dir, row["pose_fn"]), audio=False)
            if not missing_frames(pose).any():
                self._rows.append((i, row["pose_fn"]))
        self.skipped = len(rows) - len(self._rows)

    def __len__(self) -> int:
        return len(self._rows)

    def __getitem__(self, i: int) -> dict:
        index, pose_fn = self._rows[i]
        pose, wave = read_clip(_clip_path(self.speaker_dir, pose_fn))
        return {"pose": pose, "audio": wave, "pose_fn": pose_fn, "index": index}


def render_clip(speaker_dir, clip: int, out_path) -> dict:
    """Render row `clip` of processed_137.csv with its audio to an MP4; returns the row."""
    from gesturegen.render import render_video  # lazily: cv2 loads only to draw

    rows = read_rows(speaker_dir)
    if not 0 <= clip < len(rows):
        raise ValueError(f"{Path(speaker_dir) / CSV_NAME}: has {len(rows)} clips (0.."
                         f"{len(rows) - 1}); --clip {clip} is out of range")
    row = rows[clip]
    pose, wave = read_clip(_clip_path(Path(speaker_dir), row["pose_fn"]))
    render_video(frames_major(pose), out_path, fps=float(FPS), audio=wave)
    return row


def sheet_clips(speaker_dir, first: int, count: int, out_png, every: int = 4) -> list[dict]:
    """A PNG contact sheet: one row per clip (rows first .. first + count - 1 of
    processed_137.csv), every `every`-th frame across; returns the rows drawn."""
    from gesturegen.render import contact_sheet  # lazily: cv2 loads only to draw

    rows = read_rows(speaker_dir)
    chosen = rows[first:first + count]
    if not chosen:
        raise ValueError(f"{Path(speaker_dir) / CSV_NAME}: has {len(rows)} clips (0.."
                         f"{len(rows) - 1}); --clip {first} is out of range")
    poses = [frames_major(read_clip(_clip_path(Path(speaker_dir), r["pose_fn"]))[0])
             for r in chosen]
    frames = min(len(p) for p in poses)
    kp = np.concatenate([p[:frames] for p in poses])
    contact_sheet(kp, out_png, every=every, columns=-(-frames // every), tile_height=240)
    return chosen
