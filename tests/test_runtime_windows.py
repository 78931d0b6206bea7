"""Long audio: window plan, linear cross-fade, and no visible seam at window joins."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from gesturegen import runtime
from gesturegen.runtime import crossfade_into, load_model, plan_windows
from gesturegen.windows import MAX_FADE_GAIN

TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"


@pytest.mark.parametrize("total", [1, 64, 300, 301, 570, 571, 1000, 5399, 54000])
def test_plan_covers_everything_with_overlap(total):
    win, ov, align = 300, 30, 3
    plan = plan_windows(total, win, ov, align)
    assert plan[0][0] == 0 and plan[-1][1] == total
    for (s0, e0), (s1, e1) in zip(plan, plan[1:]):
        assert s1 % align == 0 and e0 - s1 >= ov and s1 > s0 and e1 > e0
    if total > win:
        assert all(e - s >= win for s, e in plan)  # no short stub at the end
        assert plan[-1][1] - plan[-1][0] < win + align


def test_crossfade_is_linear_and_exact_outside_overlap():
    out = np.zeros((20, 2, 121), np.float32)
    crossfade_into(out, np.ones((12, 2, 121), np.float32), 0, 0)
    crossfade_into(out, np.full((12, 2, 121), 3.0, np.float32), 8, 12)
    assert np.all(out[:8] == 1) and np.all(out[12:] == 3)
    ramp = out[8:12, 0, 0]
    assert np.all(np.diff(ramp) > 0) and 1 < ramp[0] < ramp[-1] < 3
    assert np.allclose(np.diff(ramp), np.diff(ramp)[0])


def _short_window_bundle(tmp_path, seconds, overlap):
    bundle = tmp_path / "short"
    shutil.copytree(TINY, bundle)
    cfg = json.loads((bundle / "model.json").read_text())
    cfg["window"].update(seconds=seconds, overlap=overlap)
    (bundle / "model.json").write_text(json.dumps(cfg))
    return load_model(bundle)


def _gliding_tone(seconds, seed=0):
    """A slowly gliding tone whose loudness steps every 3 s: smooth within a window, so a
    seam at a join would stand out (noise makes the tiny random model jitter everywhere)."""
    rng = np.random.default_rng(seed)
    n = int(seconds * 16000)
    t = np.arange(n) / 16000
    freq = 300 + 200 * np.sin(2 * np.pi * 0.05 * t)
    amp = np.repeat(rng.uniform(0.05, 0.5, int(seconds / 3) + 1), 48000)[:n]
    amp = np.convolve(amp, np.ones(8000) / 8000, "same")
    tone = amp * np.sin(2 * np.pi * np.cumsum(freq) / 16000)
    return (tone + 0.01 * rng.standard_normal(n)).astype(np.float32)


def _worst_join(model, wave, monkeypatch):
    """Largest ratio, over the frames where two windows are joined, of the output's speed
    to what the fade can give without a seam: MAX_FADE_GAIN times the faster window's own
    speed there, plus the windows' largest disagreement per point spread over the overlap by the
    linear fade and its mid-fade bump (slope up to 1 + pi over the overlap's length)."""
    chunks = {}
    run = runtime.Model._run_window

    def recording(self, wave_, start, stop, vector):
        chunks[start] = run(self, wave_, start, stop, vector)
        return chunks[start]

    monkeypatch.setattr(runtime.Model, "_run_window", recording)
    kp, _ = model.synthesize(wave, seed=3)
    monkeypatch.setattr(runtime.Model, "_run_window", run)
    assert len(kp) == len(wave) * 15 // 16000
    plan = plan_windows(len(kp), 120, 30, 3)
    assert len(plan) >= 6 and sorted(chunks) == [s for s, _ in plan]
    poses = model.generate(wave, model.resolve_template(seed=3)[0])
    speed = lambda x: np.abs(np.diff(x, axis=0)).mean(axis=(1, 2))  # noqa: E731
    worst = 0.0
    for (s0, e0), (s1, e1) in zip(plan, plan[1:]):
        a, b = chunks[s0][s1 - s0:e0 - s0], chunks[s1][:e0 - s1]  # both over [s1, e0)
        fade = (1 + np.pi) * np.abs(b - a).max(axis=0).mean() / (e0 - s1)
        own = MAX_FADE_GAIN * np.maximum(speed(a), speed(b)) + fade
        out = speed(poses[s1:e0])
        worst = max(worst, float((out / np.maximum(own, 1e-6)).max()))
    return worst


def test_window_joins_have_no_seam(tmp_path, monkeypatch):
    model = _short_window_bundle(tmp_path, seconds=8.0, overlap=2.0)
    wave = _gliding_tone(60.0)
    assert _worst_join(model, wave, monkeypatch) <= 1.0

    # Control: cutting halfway through the overlap instead of fading does show a seam here,
    # so the check above can fail.
    def hard_cut(out, chunk, start, prev_end):
        half = max(0, prev_end - start) // 2
        out[start + half:start + len(chunk)] = chunk[half:]

    monkeypatch.setattr(runtime, "crossfade_into", hard_cut)
    assert _worst_join(model, wave, monkeypatch) > 1.0


def test_audio_shorter_than_a_window_is_one_pass(tmp_path):
    """Below one window the window length does not matter: one pass, identical output."""
    model = _short_window_bundle(tmp_path, seconds=8.0, overlap=2.0)
    wave = _gliding_tone(7.5)
    kp_one, _ = model.synthesize(wave, seed=1)
    long_model = load_model(TINY)
    kp_ref, _ = long_model.synthesize(wave, seed=1)
    assert np.array_equal(kp_one, kp_ref)  # shorter than a window: one pass either way


def test_long_files_stream_like_a_plain_load(tmp_path, monkeypatch):
    import soundfile as sf

    from gesturegen import audio
    from gesturegen.audio import load_audio

    rng = np.random.default_rng(2)
    stereo = (rng.standard_normal((44100 * 7 + 123, 2)) * 0.1).astype(np.float32)
    path = tmp_path / "long.wav"
    sf.write(path, stereo, 44100)
    monkeypatch.setattr(audio, "BLOCK_SECONDS", 2)  # several blocks in a 7 s file
    streamed = audio._read_streaming(str(path))
    plain = load_audio(path)
    assert abs(len(streamed) - len(plain)) <= 1
    n = min(len(streamed), len(plain))
    assert np.abs(streamed[:n] - plain[:n]).max() < 1e-3
    monkeypatch.setattr(audio, "STREAM_SECONDS", 5)  # this file now counts as long
    kp, meta = load_model(TINY).synthesize(path, seed=0)
    assert len(kp) == len(streamed) * 15 // 16000 and meta["audio"]["file"] == "long.wav"
