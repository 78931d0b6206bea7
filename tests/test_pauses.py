"""Long pauses: found from the frames' RMS, rendered from their own silence, faded in and out."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gesturegen.config import CONFIG_FILE, ModelConfig
from gesturegen.frontend import _percentile, frame_rms, silent_frames
from gesturegen.runtime import PAUSE_FADE, PAUSE_MARGIN, load_model
from gesturegen.windows import long_pauses

TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"
SR, FPS = 16000, 15


def _speech(seconds, seed):
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * SR)) / SR
    return (rng.standard_normal(t.size) * 0.1 * (1 + np.sin(2 * np.pi * 3 * t))).astype(np.float32)


def _with_pause(seed, before=4.2, pause=4.2, after=4.2, hum=False):
    """Speech, `pause` s of a -80 dBFS hiss (or a -70 dBFS mains hum), speech; and the
    pause's frames [p0, p1)."""
    n = int(pause * SR)
    quiet = (np.random.default_rng(99).standard_normal(n) * 1e-4).astype(np.float32)
    if hum:
        quiet = (4.5e-4 * np.sin(2 * np.pi * 50 * np.arange(n) / SR)).astype(np.float32)
    wave = np.concatenate([_speech(before, seed), quiet, _speech(after, seed + 1)])
    return wave, (int(before * FPS), int((before + pause) * FPS))


def test_silent_frames_follow_the_loud_level_and_the_floor():
    rms = np.array([0.1, 0.1, 0.1, 0.005, 0.002, 0.0005, np.nan])
    # 30 dB under P95 (0.1) is 0.00316: the 0.002 and 0.0005 frames; NaN is never silent
    assert silent_frames(rms).tolist() == [False, False, False, False, True, True, False]
    quiet = np.array([0.002, 0.002, 0.0009, 0.0001])  # a quiet input: the -60 dBFS floor rules
    assert silent_frames(quiet).tolist() == [False, False, True, True]
    assert silent_frames(np.full(4, np.nan)).tolist() == [False] * 4


def test_the_loud_level_is_numpys_percentile():
    """The partition-based P95 (which spares a cold start numpy.ma) is np.percentile's."""
    rng = np.random.default_rng(0)
    for n in (1, 2, 3, 20, 21, 1001):
        for scale in (1e-6, 1.0, 1e3):
            x = rng.random(n) * scale
            assert _percentile(x, 95.0) == pytest.approx(np.percentile(x, 95), rel=1e-12)
            assert _percentile(x, 0.0) == x.min() and _percentile(x, 100.0) == x.max()


def test_long_pauses_keep_a_margin_next_to_sound_only():
    s = np.zeros(100, dtype=bool)
    s[10:50] = True  # 40 frames inside: margin both ends
    s[60:65] = True  # too short
    s[80:] = True  # runs to the end: no margin there
    assert long_pauses(s, 30, 9) == [(19, 41)]
    assert long_pauses(s, 20, 9) == [(19, 41), (89, 100)]
    start = np.r_[np.ones(30, bool), np.zeros(5, bool)]  # a run from the start keeps frame 0
    assert long_pauses(start, 20, 9) == [(0, 21)]
    assert long_pauses(np.ones(50, bool), 20, 9) == []  # all silence is one silent pass already
    assert long_pauses(np.zeros(50, bool), 20, 9) == []


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    """The tiny bundle with window.pause_seconds 2.5, as our recipes export (its own: 0)."""
    folder = tmp_path_factory.mktemp("paused") / "tiny"
    shutil.copytree(TINY, folder)
    cfg = ModelConfig.load(folder / CONFIG_FILE)
    cfg.window.pause_seconds = 2.5  # train.export.TRAINED_PAUSE_SECONDS
    cfg.save(folder / CONFIG_FILE)
    return load_model(folder)


def test_a_long_pause_does_not_hear_the_speech_around_it(model):
    wave_a, (p0, p1) = _with_pause(1)
    wave_b, _ = _with_pause(7)  # other speech, the same pause
    assert silent_frames(frame_rms(wave_a, 200))[p0:p1].all()
    a = model.synthesize(wave_a, template_index=3)[0]
    b = model.synthesize(wave_b, template_index=3)[0]
    inner = slice(p0 + PAUSE_MARGIN + PAUSE_FADE, p1 - PAUSE_MARGIN - PAUSE_FADE)
    assert inner.stop - inner.start >= 20
    np.testing.assert_array_equal(a[inner], b[inner])  # the pause is rendered from itself
    assert not np.allclose(a[:p0], b[:p0])  # while the speech differs


def test_a_long_pause_is_rendered_as_silence_whatever_its_noise(model):
    hiss, (p0, p1) = _with_pause(1)
    hum, _ = _with_pause(1, hum=True)
    assert silent_frames(frame_rms(hum, 200))[p0:p1].all()
    a = model.synthesize(hiss, template_index=3)[0]
    b = model.synthesize(hum, template_index=3)[0]
    inner = slice(p0 + PAUSE_MARGIN + PAUSE_FADE, p1 - PAUSE_MARGIN - PAUSE_FADE)
    np.testing.assert_array_equal(a[inner], b[inner])


def test_pause_pass_changes_only_the_pause_and_fades_smoothly(model, monkeypatch):
    wave, (p0, p1) = _with_pause(1)
    with_pass = model.synthesize(wave, template_index=3)[0]
    monkeypatch.setattr(model.config.window, "pause_seconds", 0.0)  # the pass off
    without = model.synthesize(wave, template_index=3)[0]
    a, b = p0 + PAUSE_MARGIN, p1 - PAUSE_MARGIN
    np.testing.assert_array_equal(with_pass[:a], without[:a])
    np.testing.assert_array_equal(with_pass[b:], without[b:])
    assert not np.allclose(with_pass[a:b], without[a:b])
    # The pause pass fades in and out: at its first and last frame the take is still mostly
    # what it was; in its middle it is the pause pass alone.
    diff = np.abs(with_pass[..., :2] - without[..., :2]).mean(axis=(1, 2))
    middle = diff[a + PAUSE_FADE:b - PAUSE_FADE].mean()
    assert diff[a] < 0.25 * middle and diff[b - 1] < 0.25 * middle


def test_a_bundle_without_the_setting_renders_no_pause_pass():
    plain = load_model(TINY)  # window.pause_seconds 0, as an imported paper checkpoint
    assert plain.config.window.pause_seconds == 0
    wave, (p0, p1) = _with_pause(1)
    other, _ = _with_pause(7)
    a = plain.synthesize(wave, template_index=3)[0]
    b = plain.synthesize(other, template_index=3)[0]
    assert not np.array_equal(a[p0 + 11:p1 - 11], b[p0 + 11:p1 - 11])  # the pause hears the speech


def test_a_pause_at_the_end_runs_to_the_end(model):
    wave, _ = _with_pause(1, after=0.0)
    kp = model.synthesize(wave, template_index=3)[0]
    assert kp.shape[0] == len(wave) * FPS // SR and np.all(np.isfinite(kp))


def test_a_cold_synth_of_16khz_speech_skips_the_heavy_imports(model, tmp_path):
    """The cold start pays for no module it does not use: numpy.ma (np.percentile's first
    call imports it) and soxr (only a rate other than 16 kHz needs it)."""
    import soundfile as sf

    wave, _ = _with_pause(3)
    sf.write(tmp_path / "a.wav", wave, SR)
    code = f"""
import sys
from gesturegen.cli import main
try:
    main(["-q", "synth", {str(tmp_path / 'a.wav')!r}, "--model", {str(model.folder)!r},
          "-o", {str(tmp_path / 'a.json')!r}])
except SystemExit as e:
    assert not e.code, e.code
print(sorted(m for m in ("numpy.ma", "soxr") if m in sys.modules))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
    assert (tmp_path / "a.json").stat().st_size > 0
