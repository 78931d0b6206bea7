"""The pipelined MP4 route: box-wise yuv420p updates and the writer thread change no pixel."""

from __future__ import annotations

import subprocess

import cv2
import numpy as np
import pytest

from gesturegen import encode, render
from test_render import FPS, H, W, moving_pose


def whole_frames(kp, background=None):
    """The plain route: full canvas per frame, drawn, converted whole."""
    back = render._Background(background, (W, H), FPS)
    painter = render._Painter(H)
    out = []
    for pose in kp:
        canvas = np.array(back.next())
        painter.draw(canvas, pose)
        out.append(cv2.cvtColor(canvas, cv2.COLOR_BGR2YUV_I420).reshape(-1))
    back.close()
    return out


def test_box_conversion_writes_the_bytes_of_a_whole_frame_conversion():
    rng = np.random.default_rng(0)
    bgr = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    whole = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_I420).reshape(-1)
    for box in [(0, 0, W, H), (10, 4, 60, 38), (W - 2, H - 2, W, H), (0, 100, 2, 102)]:
        flat = np.zeros_like(whole)
        encode.put_i420(flat, bgr, box)
        mask = np.zeros_like(whole)
        encode.put_i420(mask, np.full_like(bgr, 255), box)  # marks the bytes the box owns
        owned = mask > 0
        np.testing.assert_array_equal(flat[owned], whole[owned])
        assert (flat[~owned] == 0).all()


@pytest.mark.parametrize("background", ["colour", "image"])
def test_drawer_frames_equal_whole_frame_drawing(tmp_path, background):
    kp = moving_pose(12)
    kp[5, :, 2] = 0  # a frame with nothing drawn
    kp[7, 3, :2] = [-500, 9e9]  # a point far off the canvas
    image = None
    if background == "image":
        image = tmp_path / "bg.png"
        grad = np.linspace(0, 255, W * H * 3).reshape(H, W, 3).astype(np.uint8)
        cv2.imwrite(str(image), grad)
    expected = whole_frames(kp, image)
    back = render._Background(image, (W, H), FPS)
    drawer = encode.Drawer(render._Painter(H), back, (W, H))
    pool = [drawer.new_frame() for _ in range(encode.IN_FLIGHT)]  # recycled as encode does
    for i, pose in enumerate(kp):
        frame = pool[i % len(pool)]
        drawer.draw(frame, pose)
        np.testing.assert_array_equal(frame[0], expected[i], err_msg=f"frame {i}")
    back.close()


def decode_all(mp4) -> np.ndarray:
    raw = subprocess.run([render.ffmpeg_exe(), "-v", "error", "-i", str(mp4), "-f", "rawvideo",
                          "-pix_fmt", "yuv420p", "-"], capture_output=True, check=True).stdout
    return np.frombuffer(raw, np.uint8).reshape(-1, W * H * 3 // 2)


def test_pipelined_mp4_decodes_to_the_frames_of_the_plain_route(tmp_path):
    kp = moving_pose(25)
    wave = np.zeros(int(25 / FPS * 16000), np.float32)
    ours = render.render_video(kp, tmp_path / "ours.mp4", audio=wave, size=(W, H),
                               canvas=(W, H))
    plain = tmp_path / "plain.mp4"
    cmd = render._encoder_cmd(str(plain), (W, H), FPS, None)
    subprocess.run(cmd, input=b"".join(f.tobytes() for f in whole_frames(kp)), check=True)
    a, b = decode_all(ours), decode_all(plain)
    assert len(a) == len(b) == 25
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 2  # the same input, the same encoder
    info = render.probe(ours)
    assert info["audio_duration"] == pytest.approx(25 / FPS, abs=0.07)


def test_ffmpeg_that_stops_reading_is_an_error_and_leaves_no_file(tmp_path, monkeypatch):
    # ffmpeg exits 0 after 2 frames: the writer thread's broken pipe must neither hang nor
    # pass for a finished video.
    monkeypatch.setattr(render, "X264_ARGS", render.X264_ARGS + ["-frames:v", "2"])
    with pytest.raises(RuntimeError, match="ffmpeg failed"):
        render.render_video(moving_pose(400), tmp_path / "x.mp4", size=(W, H), canvas=(W, H))
    assert list(tmp_path.iterdir()) == []


def test_synth_to_mp4_draws_what_render_draws_from_its_keypoints(tmp_path):
    """`synth -o x.mp4` must be the video that `render` makes of the same take's keypoints,
    frame for frame, with the audio's length."""
    from pathlib import Path

    import soundfile as sf
    from click.testing import CliRunner

    from gesturegen.cli import main

    tiny = str(Path(__file__).parent / "fixtures" / "tiny_bundle")
    wav = tmp_path / "s.wav"
    rng = np.random.default_rng(0)
    sf.write(wav, (0.1 * rng.standard_normal(int(2.3 * 16000))).astype(np.float32), 16000)
    run = CliRunner().invoke
    for out in ("a.mp4", "a.npz"):  # NPZ keeps the float32 points exactly
        res = run(main, ["-q", "synth", str(wav), "-o", str(tmp_path / out), "--model", tiny,
                         "--size", f"{W}x{H}"])
        assert res.exit_code == 0, res.output
    res = run(main, ["-q", "render", str(tmp_path / "a.npz"), "-o", str(tmp_path / "b.mp4"),
                     "--audio", str(wav)])
    assert res.exit_code == 0, res.output
    a, b = decode_all(tmp_path / "a.mp4"), decode_all(tmp_path / "b.mp4")
    assert len(a) == len(b) == 34  # 2.3 s at 15 fps
    assert np.abs(a.astype(int) - b.astype(int)).max() <= 2
    info = render.probe(tmp_path / "a.mp4")
    assert info["audio_duration"] == pytest.approx(34 / FPS, abs=0.07)
