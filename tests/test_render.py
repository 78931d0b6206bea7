"""Rendering: skeleton drawing, MP4 frame count and audio length, backgrounds, contact sheets."""

from __future__ import annotations

import subprocess
from pathlib import Path

import cv2
import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from gesturegen import render, skeleton
from gesturegen.cli import main

W, H = 320, 240  # px, small so every test encodes in well under a second
FPS = 15.0
SR = 16000  # Hz


def moving_pose(num_frames: int, width: int = W, height: int = H) -> np.ndarray:
    """A small upper body whose arms swing: (F, 137, 3), c = 1 for produced points only."""
    t = np.arange(num_frames)[:, None] / FPS
    rng = np.random.default_rng(0)
    kp = np.zeros((num_frames, skeleton.NUM_KEYPOINTS, 3), np.float32)
    centre = np.array([width / 2, height / 2], np.float32)
    base = rng.uniform(-0.3, 0.3, (skeleton.NUM_KEYPOINTS, 2)) * [width, height]
    swing = np.stack([np.sin(2 * t), np.cos(3 * t)], -1) * 0.05 * height
    kp[..., :2] = centre + base + swing
    kp[:, skeleton.PRODUCED_137, 2] = 1.0
    kp[:, ~skeleton.PRODUCED_137] = 0.0
    return kp


def write_keypoints_json(path, kp, width=W, height=H):
    from gesturegen.writers import write_keypoints

    write_keypoints(path, kp, {"fps": FPS, "canvas": {"width": width, "height": height}})
    return path


def first_frame(mp4) -> np.ndarray:
    """Decode frame 0 of a video with the bundled ffmpeg as a BGR array."""
    info = render.probe(mp4)
    out = subprocess.run([render.ffmpeg_exe(), "-v", "error", "-i", str(mp4), "-frames:v", "1",
                          "-f", "rawvideo", "-pix_fmt", "bgr24", "-"], capture_output=True,
                         check=True).stdout
    return np.frombuffer(out, np.uint8).reshape(info["height"], info["width"], 3)


def test_cli_render_has_every_frame_and_the_audio_duration(tmp_path):
    kp = moving_pose(30)
    src = write_keypoints_json(tmp_path / "kp.json", kp)
    wav = tmp_path / "speech.flac"  # any format load_audio reads: stereo 22.05 kHz FLAC here
    tone = 0.1 * np.sin(np.arange(int(2.5 * 22050)) / 9).astype(np.float32)
    sf.write(wav, np.stack([tone, tone], -1), 22050)
    out = tmp_path / "out.mp4"
    result = CliRunner().invoke(main, ["--quiet", "render", str(src), "-o", str(out),
                                       "--audio", str(wav), "--strip", str(tmp_path / "s.png")])
    assert result.exit_code == 0, result.output
    info = render.probe(out)
    assert info["video_codec"] == "h264"
    assert info["num_video_frames"] == 30
    assert (info["width"], info["height"]) == (W, H)
    assert info["fps"] == pytest.approx(FPS)
    assert info["audio_codec"] == "aac"
    assert info["audio_duration"] == pytest.approx(30 / FPS, abs=0.07)  # trimmed to the video
    assert (tmp_path / "s.png").is_file()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["kp.json", "out.mp4", "s.png",
                                                          "speech.flac"]


def test_short_audio_is_padded_and_silent_render_has_no_audio(tmp_path):
    kp = moving_pose(21)
    out = render.render_video(kp, tmp_path / "a.mp4", audio=np.zeros(SR // 2, np.float32),
                              size=(W, H), canvas=(W, H))
    info = render.probe(out)
    assert info["num_video_frames"] == 21
    assert info["audio_duration"] == pytest.approx(21 / FPS, abs=0.07)
    info = render.probe(render.render_video(kp, tmp_path / "b.mp4", size=(W, H), canvas=(W, H)))
    assert info["num_video_frames"] == 21 and info["audio_codec"] is None


def test_background_image_and_looping_video(tmp_path):
    colour = (40, 160, 220)  # BGR
    image = tmp_path / "bg.png"
    cv2.imwrite(str(image), np.full((90, 160, 3), colour, np.uint8))  # other size: resized
    kp = moving_pose(6)
    kp[..., 2] = 0  # nothing drawn, so the frame is the background alone
    clip = render.render_video(kp, tmp_path / "bg.mp4", size=(W, H), canvas=(W, H),
                               background=image)
    assert np.abs(first_frame(clip).reshape(-1, 3).mean(0) - colour).max() < 6  # lossy codec
    looped = render.render_video(moving_pose(20), tmp_path / "looped.mp4", size=(W, H),
                                 canvas=(W, H), background=clip)  # 6-frame video loops
    info = render.probe(looped)
    assert info["num_video_frames"] == 20
    assert np.abs(first_frame(looped)[:8, :8].reshape(-1, 3).mean(0) - colour).max() < 8


def test_keypoints_are_scaled_to_a_different_size():
    kp = np.zeros((1, 137, 3), np.float32)
    kp[0, 0] = [640, 360, 1]  # canvas centre
    kp[0, 1] = [0, 0, 1]
    fit = render.fit_keypoints(kp, (1280, 720), (320, 320))  # uniform scale 0.25, centred
    np.testing.assert_allclose(fit[0, 0], [160, 160, 1])
    np.testing.assert_allclose(fit[0, 1], [0, 70, 1])


def test_contact_sheet_tiles(tmp_path):
    kp = moving_pose(30)  # frames 0, 8, 16, 24
    row = cv2.imread(str(render.contact_sheet(kp, tmp_path / "row.png", tile_height=100)))
    grid = cv2.imread(str(render.contact_sheet(kp, tmp_path / "grid.png", tile_height=100,
                                               columns=2)))
    assert row.shape[0] == 100 and grid.shape[0] == 200
    tile_w = row.shape[1] // 4
    assert row.shape[1] == 4 * tile_w and grid.shape[1] == 2 * tile_w
    assert (row < 250).any()  # something was drawn on the white sheet


def test_failing_ffmpeg_leaves_no_file(tmp_path, monkeypatch):
    monkeypatch.setattr(render, "X264_ARGS", ["-c:v", "no_such_encoder"])
    with pytest.raises(RuntimeError, match="ffmpeg failed"):
        render.render_video(moving_pose(5), tmp_path / "x.mp4", size=(W, H), canvas=(W, H))
    assert list(tmp_path.iterdir()) == []


def test_interrupted_render_leaves_no_file(tmp_path, monkeypatch):
    calls = []
    draw = render._Painter.draw

    def interrupt_at_frame_3(self, canvas, kp):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return draw(self, canvas, kp)

    monkeypatch.setattr(render._Painter, "draw", interrupt_at_frame_3)
    with pytest.raises(KeyboardInterrupt):
        render.render_video(moving_pose(10), tmp_path / "x.mp4", size=(W, H), canvas=(W, H),
                            audio=np.zeros(SR, np.float32))
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["bad.png", "bad.mp4"])
def test_unreadable_background_is_one_clean_error(tmp_path, name):
    src = write_keypoints_json(tmp_path / "kp.json", moving_pose(5))
    bad = tmp_path / name
    bad.write_text("not media")
    out = tmp_path / "out.mp4"
    result = CliRunner().invoke(main, ["render", str(src), "-o", str(out), "--background",
                                       str(bad)])
    assert result.exit_code == 1
    assert result.output.startswith("error: background ") and "Traceback" not in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["kp.json", name])
    with pytest.raises(ValueError, match="does not exist"):
        render.render_video(moving_pose(5), out, background=tmp_path / "missing.png")


@pytest.mark.parametrize("size", ["big", "320x", "321x240", "0x0"])
def test_bad_size_is_a_usage_error(tmp_path, size):
    src = write_keypoints_json(tmp_path / "kp.json", moving_pose(3))
    result = CliRunner().invoke(main, ["render", str(src), "-o", str(tmp_path / "o.mp4"),
                                       "--size", size])
    assert result.exit_code == 2
    assert not (tmp_path / "o.mp4").exists()


def test_drawing_skips_missing_points():
    kp = moving_pose(1)[0]
    canvas = np.zeros((H, W, 3), np.uint8)
    render.draw_skeleton(canvas, kp)
    assert canvas.any()  # a full pose draws
    kp[:, 2] = 0
    canvas[:] = 0
    render.draw_skeleton(canvas, kp)
    assert not canvas.any()  # every point missing: untouched
    kp = moving_pose(1)[0]
    keep = np.zeros(137, bool)
    keep[[2, 3]] = True  # right shoulder and elbow only: one limb
    kp[~keep, 2] = 0
    canvas[:] = 0
    render.draw_skeleton(canvas, kp)
    ys, xs = np.nonzero(canvas.any(axis=2))
    (x2, y2), (x3, y3) = kp[2, :2], kp[3, :2]
    assert xs.min() >= min(x2, x3) - 4 and xs.max() <= max(x2, x3) + 4
    assert ys.min() >= min(y2, y3) - 4 and ys.max() <= max(y2, y3) + 4


def test_bad_keypoints_shape():
    with pytest.raises(ValueError, match="137, 3"):
        render.render_video(np.zeros((4, 121, 3)), "never.mp4")
    with pytest.raises(ValueError, match="empty"):
        render.render_video(np.zeros((0, 137, 3)), "never.mp4")


def test_the_soundtrack_decodes_back_to_the_speech_it_was_given(tmp_path):
    """The MP4's AAC track, decoded, stays within 30 dB SNR of the recorded speech it was made
    from (the route's coder gives about 43 dB), in time: no lag, no lost samples."""
    from gesturegen.audio import load_audio

    wave = load_audio(Path(__file__).parents[1] / "examples" / "real_speech" /
                      "arctic_slt_a0009.flac")
    frames = int(len(wave) / SR * FPS)
    out = render.render_video(moving_pose(frames), tmp_path / "a.mp4", audio=wave,
                              size=(W, H), canvas=(W, H))
    got = load_audio(out)  # its soundtrack, decoded by the bundled ffmpeg
    n = frames * SR // int(FPS)
    assert len(got) == pytest.approx(n, abs=SR // 100)
    ref, got = wave[:n], np.pad(got, (0, max(0, n - len(got))))[:n]
    snr = 10 * np.log10(np.sum(ref ** 2) / np.sum((got - ref) ** 2))
    assert snr > 30.0
