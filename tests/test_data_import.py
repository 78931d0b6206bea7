"""`dataset import`: an OpenPose folder + audio written here, round-tripped into SDT clips."""

import subprocess

import numpy as np
import pytest
import soundfile as sf

from gesturegen.audio import CLIP_FRAMES, CLIP_SAMPLES, SAMPLE_RATE
from gesturegen.data.babble import babble
from gesturegen.data.openpose_import import fill_gaps, import_recording
from gesturegen.data.sdt import read_rows
from gesturegen.data.stats import load_stats
from gesturegen.data.synthetic import sample_style, simulate_clip
from gesturegen.skeleton import frames_major
from gesturegen.writers import write_keypoints

SECONDS = 30  # long enough for train, dev and test clips


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """A 30 s recording: keypoints at 30 fps as an OpenPose folder, and its audio as WAV."""
    root = tmp_path_factory.mktemp("rec")
    rng = np.random.default_rng(0)
    wave = babble(SECONDS * SAMPLE_RATE, rng)
    kp15 = frames_major(simulate_clip(wave, sample_style(rng), rng, SECONDS * 15)["pose"])
    kp30 = np.repeat(kp15, 2, axis=0)
    kp30[1:-1:2] = (kp15[:-1] + kp15[1:]) / 2  # in-between frames at 30 fps
    write_keypoints(root / "talk", kp30, {"fps": 30.0})
    sf.write(root / "talk.wav", wave, SAMPLE_RATE)
    return root, kp15, wave


def test_import_round_trip(recording, tmp_path):
    root, kp15, wave = recording
    summary = import_recording(root / "talk", root / "talk.wav", tmp_path, "me")
    assert summary["dropped_frames"] == 0 and summary["frames"] == SECONDS * 15
    rows = read_rows(tmp_path / "me")
    assert {r["dataset"] for r in rows} == {"train", "dev", "test"}
    starts = {s: [int(r["start"]) for r in rows if r["dataset"] == s] for s in ("train", "test")}
    assert max(starts["train"]) + CLIP_FRAMES <= min(starts["test"])  # no shared frame
    assert all(b - a == 5 for a, b in zip(starts["train"], starts["train"][1:]))
    for row in rows[::7]:
        start = int(row["start"])
        with np.load(tmp_path / "me" / row["pose_fn"]) as z:
            pose, audio = z["pose"], z["audio"]
        expect = kp15[start:start + CLIP_FRAMES].transpose(0, 2, 1)
        assert np.abs(pose[:, :2] - expect[:, :2]).max() < 0.01  # JSON keeps 0.01 px
        a0 = round(start * SAMPLE_RATE / 15)
        assert audio.shape == (CLIP_SAMPLES,)
        assert np.allclose(audio, wave[a0:a0 + CLIP_SAMPLES], atol=1e-4)
    assert load_stats(tmp_path / "me")["num_clips"] == len(starts["train"])


def test_import_from_video_gets_fps_and_audio(recording, tmp_path):
    import imageio_ffmpeg

    root, _, _ = recording
    video = tmp_path / "talk.mp4"
    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-f", "lavfi", "-i",
                    "color=black:s=64x64:r=30", "-i", str(root / "talk.wav"), "-shortest",
                    "-c:v", "libx264", "-preset", "ultrafast", "-c:a", "aac", str(video)],
                   check=True)
    summary = import_recording(root / "talk", video, tmp_path / "out", "vid")
    assert summary["clips"] > 0 and summary["frames"] >= SECONDS * 15 - 2


def test_gaps_filled_and_outliers_dropped(recording, tmp_path):
    root, kp15, wave = recording
    kp = np.repeat(kp15, 2, axis=0)
    kp[100:102, 120] = 0.0  # a hand point lost for 2 frames (30 fps): interpolated
    kp[400, 1] = 0.0  # the neck lost in one frame: interpolated too
    kp[600:604, 1, 0] += 300.0  # the tracker jumps away for 4 frames: 2 frames at 15 fps dropped
    folder = tmp_path / "gappy"
    write_keypoints(folder, kp, {"fps": 30.0})
    summary = import_recording(folder, root / "talk.wav", tmp_path / "out", "g", fps=30)
    assert summary["dropped_frames"] == 2
    starts = [int(r["start"]) for r in read_rows(tmp_path / "out" / "g")]
    assert not any(s <= 300 < s + CLIP_FRAMES for s in starts)  # 30 fps frame 600 = 300 here
    assert any(s <= 50 < s + CLIP_FRAMES for s in starts)  # the filled hand gap is kept


def test_fill_gaps_only_short_ones():
    kp = np.zeros((20, 137, 3), np.float32)
    kp[:, 4] = np.stack([np.arange(20) * 2.0 + 100, np.full(20, 50.0), np.full(20, 0.8)], -1)
    lost = kp.copy()
    lost[3:5, 4] = 0.0  # 2 frames: filled on the line
    lost[10:16, 4] = 0.0  # 6 frames: too long, stays missing
    out = fill_gaps(lost)
    assert np.allclose(out[3:5, 4], kp[3:5, 4])
    assert np.all(out[10:16, 4] == 0)


def test_import_rejects_bad_recordings(recording, tmp_path):
    root, kp15, wave = recording
    empty = tmp_path / "empty"
    write_keypoints(empty, np.zeros((SECONDS * 30, 137, 3), np.float32), {"fps": 30.0})
    with pytest.raises(ValueError, match="no person"):
        import_recording(empty, root / "talk.wav", tmp_path / "o", "x", fps=30)
    short = tmp_path / "short.wav"
    sf.write(short, wave[: (SECONDS - 3) * SAMPLE_RATE], SAMPLE_RATE)
    with pytest.raises(ValueError, match="lasts"):
        import_recording(root / "talk", short, tmp_path / "o", "x", fps=30)
    junk = tmp_path / "junk.wav"
    junk.write_bytes(b"this is not audio")
    with pytest.raises(ValueError, match="junk.wav"):
        import_recording(root / "talk", junk, tmp_path / "o", "x")
    with pytest.raises(ValueError, match="OpenPose"):
        import_recording(tmp_path / "missing", root / "talk.wav", tmp_path / "o", "x")
