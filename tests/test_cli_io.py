"""What synth and render take and write: any ffmpeg input, stdin, FIFOs, several files, -o -."""

import io
import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from gesturegen import audio
from gesturegen.cli import main
from gesturegen.writers import read_keypoints

TINY = str(Path(__file__).parent / "fixtures" / "tiny_bundle")
SR = 16000


def _tone(seconds=1.5, sr=SR, channels=1):
    t = np.arange(int(seconds * sr)) / sr
    wave = (0.3 * np.sin(2 * np.pi * 220 * t) * (1 + np.sin(2 * np.pi * 3 * t))).astype(np.float32)
    return np.stack([wave] * channels, axis=1) if channels > 1 else wave


def _ffmpeg(*args):
    subprocess.run([audio.ffmpeg_exe(), "-v", "error", "-y", *map(str, args)], check=True)


@pytest.fixture(scope="module")
def media(tmp_path_factory):
    """speech.wav (1.5 s), speech.m4a (AAC) and talk.mp4 (H.264 + AAC) from the same tone."""
    d = tmp_path_factory.mktemp("media")
    sf.write(d / "speech.wav", _tone(channels=2), SR)
    _ffmpeg("-i", d / "speech.wav", "-c:a", "aac", d / "speech.m4a")
    _ffmpeg("-f", "lavfi", "-i", "color=c=black:s=32x32:r=15:d=1.5", "-i", d / "speech.wav",
            "-shortest", "-c:v", "libx264", "-c:a", "aac", d / "talk.mp4")
    return d


def _synth(*args, input=None):
    return CliRunner().invoke(main, ["synth", "--model", TINY, *map(str, args)], input=input)


def test_m4a_and_video_decode_through_ffmpeg(media):
    ref = audio.load_audio(media / "speech.wav")
    for name in ("speech.m4a", "talk.mp4"):
        wave = audio.load_audio(media / name)
        # AAC pads and trims a little at each end; the length is the same to within 0.1 s
        assert abs(len(wave) - len(ref)) < SR // 10, name
        assert wave.dtype == np.float32 and np.all(np.isfinite(wave))
        assert 0.05 < np.sqrt(np.mean(wave ** 2)) < 0.5  # the tone, not silence or noise


def test_ffmpeg_failure_names_the_file(tmp_path):
    bad = tmp_path / "clip.m4a"
    bad.write_bytes(b"\x00\x01 not media " * 100)
    with pytest.raises(ValueError, match="clip.m4a: not readable as audio or video"):
        audio.load_audio(bad)
    silent = tmp_path / "silent.mp4"  # a video with no audio stream
    _ffmpeg("-f", "lavfi", "-i", "color=c=black:s=32x32:r=15:d=1", "-c:v", "libx264", silent)
    with pytest.raises(ValueError, match="silent.mp4"):
        audio.load_audio(silent)


def test_several_inputs_like_a_small_batch(media, tmp_path):
    out = tmp_path / "out"
    res = _synth(media / "speech.wav", media / "talk.mp4", "-o", out)
    assert res.exit_code == 0, res.output
    a, _ = read_keypoints(out / "speech.json")
    b, meta = read_keypoints(out / "talk.json")
    assert len(a) == audio.num_frames(int(1.5 * SR)) and abs(len(a) - len(b)) <= 2
    assert meta["audio"]["file"] == "talk.mp4"
    # one bad file is reported, the others are still written, the exit code says it failed
    (tmp_path / "bad.wav").write_text("not audio")
    res = _synth(tmp_path / "bad.wav", media / "speech.wav", "-o", tmp_path / "out2",
                 "--format", "npz")
    assert res.exit_code == 1 and "bad.wav" in res.output and "1 of 2" in res.output
    assert (tmp_path / "out2" / "speech.npz").is_file()
    assert not (tmp_path / "out2" / "bad.npz").exists()
    res = _synth(media / "speech.wav", media / "talk.mp4", "-o", tmp_path / "x.json")
    assert res.exit_code == 2 and "names a folder" in res.output
    res = _synth(media / "speech.wav", media / "speech.m4a", "-o", tmp_path / "o3")
    assert res.exit_code == 2 and "speech.json" in res.output  # same stem: refused up front


def test_stdin_in_and_stdout_out(media):
    data = (media / "speech.wav").read_bytes()
    res = _synth("-", "-o", "-", input=data)
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["format"] == "gesturegen-keypoints"
    assert doc["num_frames"] == len(doc["frames"]) == audio.num_frames(int(1.5 * SR))
    ref, _ = read_keypoints(_write_ref(media))
    assert np.allclose(np.asarray(doc["frames"]), ref, atol=0.01)


def _write_ref(media):
    out = media / "ref.json"
    if not out.exists():
        res = _synth(media / "speech.wav", "-o", out)
        assert res.exit_code == 0, res.output
    return out


def test_fifo_is_read_once_and_does_not_hang(media, tmp_path):
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs on this platform")
    fifo = tmp_path / "speech.fifo"
    os.mkfifo(fifo)
    data = (media / "speech.wav").read_bytes()

    def writer():
        with open(fifo, "wb") as f:
            f.write(data)

    threading.Thread(target=writer, daemon=True).start()
    out = tmp_path / "f.json"
    # a subprocess with a timeout: a hang fails the test instead of stalling the suite
    proc = subprocess.run([sys.executable, "-m", "gesturegen", "synth", str(fifo), "-o", str(out),
                           "--model", TINY], capture_output=True, text=True, timeout=60,
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")})
    assert proc.returncode == 0, proc.stderr
    kp, _ = read_keypoints(out)
    assert len(kp) == audio.num_frames(int(1.5 * SR))


def test_outputs_are_checked_before_work(media, tmp_path):
    for out, text in (("x.txt", "unknown output format"), (".json", "without a stem"),
                      (str(media / "talk.mp4"), "is the input AUDIO itself")):
        target = out if os.path.isabs(out) else str(tmp_path / out)
        res = _synth(media / "talk.mp4", "-o", target)
        assert res.exit_code == 2 and text in res.output, (out, res.output)
    assert not (tmp_path / ".json").exists()
    assert (media / "talk.mp4").stat().st_size > 1000  # the input is untouched
    # checks come before the audio is read: a missing file is not even opened
    res = _synth(tmp_path / "missing.wav", "-o", tmp_path / "y.avi")
    assert res.exit_code == 2 and "unknown output format" in res.output
    res = _synth(media / "speech.wav", "-o", "-", "--num-samples", "2")
    assert res.exit_code == 2


def test_replacing_an_output_is_said(media, tmp_path):
    out = tmp_path / "k.json"
    first = _synth(media / "speech.wav", "-o", out)
    again = _synth(media / "speech.wav", "-o", out, "--seed", "4")
    assert first.exit_code == again.exit_code == 0
    assert "wrote" in first.output and "replaced" in again.output
    quiet = _synth(media / "speech.wav", "-o", out, "-q")  # -q after the subcommand
    assert quiet.exit_code == 0 and quiet.output == ""


def test_render_refuses_to_overwrite_its_audio(media, tmp_path):
    target = tmp_path / "talk.mp4"
    target.write_bytes((media / "talk.mp4").read_bytes())
    res = CliRunner().invoke(main, ["render", str(_write_ref(media)), "--audio", str(target),
                                    "-o", str(target)])
    assert res.exit_code == 2 and "is an input" in res.output


def test_stdout_reader_that_leaves_early_is_no_error():
    """`gesturegen synth speech.wav -o - | head -c 100` ends quietly with status 0."""
    wav = Path(__file__).parents[1] / "examples" / "speech.wav"  # 12 s: more than a pipe holds
    proc = subprocess.Popen([sys.executable, "-m", "gesturegen", "synth", str(wav), "-o", "-",
                             "--model", TINY], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": str(Path(__file__).parents[1] / "src")})
    head = proc.stdout.read(100)
    proc.stdout.close()
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=60) == 0, err
    assert head.startswith(b'{"format": "gesturegen-keypoints"') and "error" not in err


def test_stdin_that_is_a_terminal_is_refused_not_waited_on(monkeypatch):
    class Terminal(io.StringIO):
        def isatty(self):
            return True

    monkeypatch.setattr(sys, "stdin", Terminal())
    with pytest.raises(ValueError, match="standard input is a terminal"):
        audio.load_audio("-")
