"""Import a real recording (OpenPose JSON frames + its audio) as an SDT speaker folder."""

from __future__ import annotations

import os
import re
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from gesturegen.audio import CLIP_FRAMES, CLIP_SAMPLES, FPS, SAMPLE_RATE, ffmpeg_exe, load_audio
from gesturegen.data import sdt
from gesturegen.data.generate import finish_dataset
from gesturegen.frontend import pad_or_trim
from gesturegen.skeleton import channels_first
from gesturegen.writers import read_keypoints

CLIP_STRIDE = 5  # frames between clip starts, as the reference (FPS // 3)
SPLIT_SHARE = 0.1  # dev and test each take the last 10% of the recording (at least a clip)
MAX_GAP = 3  # frames (15 fps): shorter detection gaps of a point are interpolated
MIN_PERSON = 0.5  # share of frames that must show a person
MAX_DURATION_DIFF = 1.0  # s, keypoints and audio may disagree by at most this
COMMON_FPS = (15.0, 23.976, 24.0, 25.0, 29.97, 30.0, 50.0, 59.94, 60.0)
JUMP_SHOULDERS = 0.5  # neck this far (shoulder widths) off its running median: a tracking error
MEDIAN_WINDOW = 7  # frames of that running median
VIDEO_EXTENSIONS = (".mp4", ".mov", ".mkv", ".avi", ".webm", ".m4v", ".mpg", ".mpeg")


def _video_fps(path: Path) -> float | None:
    """The video stream's frame rate from ffmpeg's banner, or None when there is no video."""
    proc = subprocess.run([ffmpeg_exe(), "-hide_banner", "-nostdin", "-i", str(path)],
                          capture_output=True, text=True, timeout=60)
    m = re.search(r"Video:.*?(\d+(?:\.\d+)?) fps", proc.stderr)
    return float(m.group(1)) if m else None


def load_recording_audio(path) -> tuple[np.ndarray, float | None]:
    """(16 kHz mono wave, video fps or None) from a sound file, or from a video via ffmpeg."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: audio or video file not found")
    if path.suffix.lower() not in VIDEO_EXTENSIONS:
        return load_audio(path), None
    fps = _video_fps(path)
    with tempfile.TemporaryDirectory(prefix="gesturegen-import-") as tmp:
        wav = os.path.join(tmp, "audio.wav")
        cmd = [ffmpeg_exe(), "-nostdin", "-v", "error", "-i", str(path), "-vn", "-ac", "1",
               "-ar", str(SAMPLE_RATE), "-f", "wav", wav]
        try:
            subprocess.run(cmd, capture_output=True, check=True, timeout=600)
        except subprocess.CalledProcessError as e:
            msg = e.stderr.decode(errors="replace").strip().splitlines()
            raise ValueError(f"{path}: ffmpeg could not extract its audio "
                             f"({msg[-1] if msg else 'no audio stream?'})") from e
        except (OSError, subprocess.SubprocessError) as e:
            raise RuntimeError(f"{path}: ffmpeg failed: {e}") from e
        return load_audio(wav), fps


def _pick_fps(n_frames: int, audio_s: float, fps, video_fps, name) -> float:
    if fps:
        return float(fps)
    if video_fps:
        return float(video_fps)
    guess = n_frames / audio_s
    best = min(COMMON_FPS, key=lambda f: abs(f - guess))
    if abs(best - guess) > 0.03 * best:
        raise ValueError(f"{name}: {n_frames} frames over {audio_s:.1f} s of audio is "
                         f"{guess:.2f} fps, not a usual frame rate; pass --fps")
    return best


def _valid(kp: np.ndarray) -> np.ndarray:
    """(F, 137) points that were detected (OpenPose writes 0, 0, 0 for a missing one)."""
    return (kp[..., 2] > 0) & ~((kp[..., 0] <= sdt.MISSING_PX) & (kp[..., 1] <= sdt.MISSING_PX))


def resample(kp: np.ndarray, fps: float, n_out: int) -> np.ndarray:
    """Linear interpolation of (F, 137, 3) keypoints to n_out frames at 15 fps.

    A point is missing at an output time if it is missing at either source neighbour.
    """
    t = np.arange(n_out) * fps / FPS
    i0 = np.minimum(np.floor(t).astype(int), len(kp) - 1)
    i1 = np.minimum(i0 + 1, len(kp) - 1)
    w = (t - i0)[:, None, None]
    out = kp[i0] * (1 - w) + kp[i1] * w
    ok = _valid(kp)
    out[~(ok[i0] & ok[i1])] = 0.0
    return out.astype(np.float32)


def fill_gaps(kp: np.ndarray, max_gap: int = MAX_GAP) -> np.ndarray:
    """Interpolate each point across detection gaps of at most `max_gap` frames."""
    kp = kp.copy()
    ok = _valid(kp)
    for j in np.flatnonzero(ok.any(0) & ~ok.all(0)):
        good = np.flatnonzero(ok[:, j])
        bad = np.flatnonzero(~ok[:, j])
        nxt = np.searchsorted(good, bad)
        inside = (nxt > 0) & (nxt < good.size)
        bad, nxt = bad[inside], nxt[inside]
        short = good[nxt] - good[nxt - 1] - 1 <= max_gap
        fill = bad[short]
        for c in range(3):
            kp[fill, j, c] = np.interp(fill, good, kp[good, j, c])
    return kp


def outlier_frames(kp: np.ndarray) -> np.ndarray:
    """(F,) frames to drop: an upper-body point missing, a tracking jump, an odd body size."""
    bad = sdt.missing_frames(channels_first(kp))
    width = np.linalg.norm(kp[:, 2, :2] - kp[:, 5, :2], axis=-1)
    ref = np.median(width[~bad]) if (~bad).any() else 1.0
    neck = kp[:, 1, :2]
    half = MEDIAN_WINDOW // 2
    padded = np.pad(neck, ((half, half), (0, 0)), mode="edge")
    med = np.median(np.lib.stride_tricks.sliding_window_view(padded, MEDIAN_WINDOW, axis=0), -1)
    jump = np.linalg.norm(neck - med, axis=-1) > JUMP_SHOULDERS * ref
    odd_width = np.abs(width - ref) > 0.4 * ref
    return bad | jump | odd_width


def split_clips(usable: np.ndarray) -> list[tuple[str, int]]:
    """(split, start) of every 64-frame window of usable frames, every CLIP_STRIDE frames.

    The recording is cut in time: train, then dev, then test (each of those the last
    SPLIT_SHARE, at least one clip long), so no dev/test clip shares a frame with training.
    """
    n = len(usable)
    tail = max(int(round(SPLIT_SHARE * n)), CLIP_FRAMES)
    bounds = {"train": (0, n - 2 * tail), "dev": (n - 2 * tail, n - tail), "test": (n - tail, n)}
    run = np.concatenate([[0], np.cumsum(usable)])
    out = []
    for split, (lo, hi) in bounds.items():
        for start in range(max(lo, 0), hi - CLIP_FRAMES + 1, CLIP_STRIDE):
            if run[start + CLIP_FRAMES] - run[start] == CLIP_FRAMES:
                out.append((split, start))
    return out


def prepare_recording(kp: np.ndarray, fps: float, wave: np.ndarray, name) -> dict:
    """Check one recording, bring it to 15 fps, fill short gaps, drop outliers, cut clips."""
    audio_s = wave.size / SAMPLE_RATE
    kp_s = len(kp) / fps
    if abs(kp_s - audio_s) > MAX_DURATION_DIFF:
        raise ValueError(f"{name}: keypoints last {kp_s:.1f} s at {fps:g} fps but its audio "
                         f"lasts {audio_s:.1f} s; check --fps or that they are one recording")
    person = _valid(kp)[:, [1, 2, 5]].all(1)
    if person.mean() < MIN_PERSON:
        raise ValueError(f"{name}: no person (neck and shoulders) in "
                         f"{100 * (1 - person.mean()):.0f}% of the frames; need one in at "
                         f"least {100 * MIN_PERSON:.0f}%")
    n_out = int(min(kp_s, audio_s) * FPS)
    kp15 = fill_gaps(resample(kp, fps, n_out))
    drop = outlier_frames(kp15)
    clips = split_clips(~drop)
    if not any(s == "train" for s, _ in clips):
        raise ValueError(f"{name}: too little usable footage for a training clip: need "
                         f"{CLIP_FRAMES} clean consecutive frames (4.3 s) besides the "
                         f"{2 * CLIP_FRAMES}+ frames at the end kept for dev and test"
                         f"{_missing_note(kp15)}")
    return {"kp15": kp15, "drop": drop, "clips": clips, "wave": wave, "frames": n_out}


def _missing_note(kp15: np.ndarray) -> str:
    """Which upper-body parts were missing most, for the too-little-footage error."""
    parts = {"wrists": [4, 7], "face": list(range(25, 95)), "left hand": list(range(95, 116)),
             "right hand": list(range(116, 137))}
    lost = {k: float((~_valid(kp15)[:, v]).any(1).mean()) for k, v in parts.items()}
    worst = [f"{k} in {100 * v:.0f}%" for k, v in lost.items() if v > 0.2]
    return ("; a clip needs every upper-body point, but these were missing: "
            + ", ".join(worst) + " of the frames") if worst else ""


def write_recording(speaker_dir: Path, speaker: str, rec: dict, prefix: str,
                    interval_id: str, video_fn: str) -> list[dict]:
    """Write one prepared recording's clips; their processed_137.csv rows."""
    pose = channels_first(rec["kp15"])
    wave = rec["wave"]
    rows = []
    for split, start in rec["clips"]:
        a0 = round(start * SAMPLE_RATE / FPS)
        piece = pad_or_trim(wave[a0:a0 + CLIP_SAMPLES], CLIP_SAMPLES)
        pose_fn = f"clips/{speaker}-{prefix}{start:06d}.npz"
        sdt.write_clip(speaker_dir / pose_fn, pose[start:start + CLIP_FRAMES], piece)
        rows.append({"dataset": split, "start": start, "end": start + CLIP_FRAMES,
                     "interval_id": interval_id, "pose_fn": pose_fn, "audio_fn": pose_fn,
                     "video_fn": video_fn, "speaker": speaker})
    return rows


def check_speaker(speaker: str) -> None:
    if not speaker or any(c in speaker for c in "/\\") or speaker.startswith("."):
        raise ValueError(f"speaker name {speaker!r} must be a plain folder name")


def import_recording(keypoints, audio, out_dir, speaker: str, fps: float | None = None,
                     overwrite: bool = False) -> dict:
    """Build `<out_dir>/<speaker>/` from an OpenPose folder and the recording's audio/video."""
    check_speaker(speaker)
    kp_path = Path(keypoints)
    if not kp_path.is_dir():
        raise ValueError(f"{kp_path}: expected an OpenPose output folder of *_keypoints.json")
    kp, _ = read_keypoints(kp_path)
    wave, video_fps = load_recording_audio(audio)
    fps = _pick_fps(len(kp), wave.size / SAMPLE_RATE, fps, video_fps, kp_path)
    rec = prepare_recording(kp, fps, wave, kp_path)
    speaker_dir = Path(out_dir) / speaker
    sdt.check_target(speaker_dir, overwrite)
    rows = write_recording(speaker_dir, speaker, rec, "", kp_path.name, Path(audio).name)
    dropped = int(rec["drop"].sum())
    summary = finish_dataset(speaker_dir, rows, {
        "generator": "gesturegen dataset import", "keypoints": kp_path.name,
        "audio": Path(audio).name, "source_fps": fps, "frames": rec["frames"],
        "dropped_frames": dropped}, styles=False)
    summary.update(frames=rec["frames"], dropped_frames=dropped)
    return summary
