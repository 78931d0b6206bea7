"""render's input canvas: the file's, --canvas, or a guess from the points with a warning."""

import numpy as np
from click.testing import CliRunner

from gesturegen.cli import main
from gesturegen.render import guess_canvas, probe
from gesturegen.writers import write_keypoints


def _track(frames=4, extent=(1800.0, 1000.0)):
    kp = np.zeros((frames, 137, 3), np.float32)
    kp[:, :8, 0] = np.linspace(200, extent[0], 8)
    kp[:, :8, 1] = np.linspace(100, extent[1], 8)
    kp[:, :8, 2] = 1
    kp[:, 20] = (5000, 5000, 0)  # a point with c = 0 does not count
    return kp


def test_guess_canvas():
    assert guess_canvas(_track(extent=(700, 500))) == (1280, 720)
    assert guess_canvas(_track()) == (1920, 1080)
    assert guess_canvas(_track(extent=(5001, 3000))) == (5002, 3000)
    assert guess_canvas(np.zeros((2, 137, 3), np.float32)) == (1280, 720)


def test_openpose_folder_gets_a_guessed_canvas_with_a_warning(tmp_path):
    folder = tmp_path / "openpose"
    write_keypoints(folder, _track())  # OpenPose folders carry no canvas
    out = tmp_path / "v.mp4"
    res = CliRunner().invoke(main, ["render", str(folder), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert "warning:" in res.output and "guessed 1920x1080" in res.output
    info = probe(out)
    assert (info["width"], info["height"]) == (1920, 1080) and info["num_video_frames"] == 4
    assert "%|" not in res.output  # stderr is no terminal here: no progress bar
    res = CliRunner().invoke(main, ["render", str(folder), "-o", str(out), "--canvas",
                                    "1920x1080", "--size", "320x180"])
    assert res.exit_code == 0 and "warning" not in res.output and "replaced" in res.output
    assert (probe(out)["width"], probe(out)["height"]) == (320, 180)
    res = CliRunner().invoke(main, ["render", str(folder), "-o", str(out), "--canvas", "0x5"])
    assert res.exit_code == 2


def test_a_file_with_a_canvas_is_not_guessed(tmp_path):
    path = tmp_path / "k.json"
    write_keypoints(path, _track(extent=(700, 500)), {"canvas": {"width": 640, "height": 360}})
    res = CliRunner().invoke(main, ["render", str(path), "-o", str(tmp_path / "v.mp4"), "-q"])
    assert res.exit_code == 0 and res.output == ""
    assert probe(tmp_path / "v.mp4")["width"] == 640
