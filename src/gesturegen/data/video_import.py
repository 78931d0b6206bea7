"""`dataset import --video`: pose tracks and sound of plain videos into one SDT speaker folder."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

from gesturegen.audio import FPS
from gesturegen.data.generate import finish_dataset
from gesturegen.data.sdt import check_target
from gesturegen.data.video_track import track_video
from gesturegen.writers import read_keypoints, write_keypoints
from gesturegen.data.openpose_import import (check_speaker, load_recording_audio,
                                             prepare_recording, write_recording)
from gesturegen.data.video_pose import coverage

TRACKS_DIR = "tracks"  # inside the speaker folder: each video's whole 15 fps track (NPZ)


def _cache_dir(out_dir, speaker: str) -> Path:
    """Where tracks wait until the import is done: a rerun after a stop finds them there."""
    return Path(out_dir) / f".{speaker}.pose-tracks"


def _track(video: Path, cache: Path, k: int, progress: bool):
    """(keypoints, meta) of one video at 15 fps: from the cache, or tracked (resumable)."""
    path = cache / f"{k:02d}-{video.stem}.npz"
    size = video.stat().st_size
    if path.is_file():
        kp, meta = read_keypoints(path)
        source = meta.get("source") or {}
        if source.get("video") == video.name and source.get("bytes") == size:
            return kp, meta
    kp, meta = track_video(video, fps=FPS, partial=cache / f".{path.stem}.partial.npz",
                           progress=progress)
    meta["source"]["bytes"] = size
    write_keypoints(path, kp, meta)
    return kp, meta


def _total_coverage(recs: list[dict]) -> dict:
    frames = sum(r["coverage"]["frames"] for r in recs)
    keys = [k for k in recs[0]["coverage"] if k != "frames"]
    out = {k: sum(r["coverage"][k] * r["coverage"]["frames"] for r in recs) / frames for k in keys}
    return {"frames": frames, **out}


def import_videos(videos, out_dir, speaker: str, overwrite: bool = False,
                  progress: bool = False) -> dict:
    """Build `<out_dir>/<speaker>/` from videos: MediaPipe pose + their sound, SDT clips.

    Each video is cut in time on its own (train, then dev, then test). A video that yields no
    clip is reported and skipped; the import fails only if none does. The tracks are kept in
    `<speaker>/tracks/` (gesturegen NPZ, at the video's size) for `gesturegen render`.
    """
    check_speaker(speaker)
    videos = [Path(v) for v in videos]
    if not videos:
        raise ValueError("no video given; pass --video FILE (repeat it for more)")
    for v in videos:
        if not v.is_file():
            raise ValueError(f"{v}: video file not found")
    speaker_dir = Path(out_dir) / speaker
    check_target(speaker_dir, overwrite)
    cache = _cache_dir(out_dir, speaker)
    cache.mkdir(parents=True, exist_ok=True)
    recs, skipped = [], []
    for k, video in enumerate(videos):
        wave, _ = load_recording_audio(video)  # before minutes of tracking: has it sound?
        kp, meta = _track(video, cache, k, progress)
        try:
            rec = prepare_recording(kp, FPS, wave, video)
        except ValueError as e:
            skipped.append(str(e))
            continue
        rec.update(k=k, video=video, coverage=coverage(kp), canvas=meta["canvas"])
        recs.append(rec)
    if not recs:
        raise ValueError("no video gave a training clip: " + " | ".join(skipped))
    rows = []
    for rec in recs:
        rows += write_recording(speaker_dir, speaker, rec, f"{rec['k']:02d}-", rec["video"].name,
                                rec["video"].name)
    info = {"generator": "gesturegen dataset import --video", "source_fps": FPS,
            "tracker": "mediapipe holistic (gesturegen pose)",
            "videos": [{"video": r["video"].name, "canvas": r["canvas"], "frames": r["frames"],
                        "dropped_frames": int(r["drop"].sum()), "coverage": r["coverage"]}
                       for r in recs],
            "skipped": skipped}
    summary = finish_dataset(speaker_dir, rows, info, styles=False)
    _keep_tracks(cache, speaker_dir / TRACKS_DIR)
    summary.update(frames=sum(r["frames"] for r in recs),
                   dropped_frames=sum(int(r["drop"].sum()) for r in recs),
                   coverage=_total_coverage(recs), videos=info["videos"], skipped=skipped)
    return summary


def _keep_tracks(cache: Path, target: Path) -> None:
    """Move the finished tracks into the speaker folder and remove the cache."""
    target.mkdir(parents=True, exist_ok=True)
    for f in cache.iterdir():
        if f.name.startswith("."):
            f.unlink()  # a checkpoint of a track that was finished since
        else:
            os.replace(f, target / f.name)
    with contextlib.suppress(OSError):
        cache.rmdir()
