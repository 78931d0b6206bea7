"""Tests for gesturegen.audio: mel parity with torch, frame counts, loading and bad input."""

import numpy as np
import pytest
import soundfile as sf

from gesturegen import audio

LENGTHS = [1067, 16000, 68267, 16000 * 3 + 77]


def _noise(n, seed=0):
    rng = np.random.default_rng(seed)
    # speech-like dynamic range: loud and near-silent parts, so small mel values are exercised
    env = np.where(np.arange(n) % 4000 < 2000, 0.5, 1e-3)
    return (rng.standard_normal(n) * env).astype(np.float32)


def _torch_mel(wave):
    """Independent reference: torch.stft (float64) + librosa's HTK filterbank, norm=None."""
    torch = pytest.importorskip("torch")
    librosa = pytest.importorskip("librosa")
    x = torch.from_numpy(wave.astype(np.float64))
    win = torch.hann_window(400, periodic=True, dtype=torch.float64)
    spec = torch.stft(x, n_fft=512, hop_length=160, win_length=400, window=win, center=True,
                      pad_mode="reflect", return_complex=True).abs() ** 2
    fb = librosa.filters.mel(sr=16000, n_fft=512, n_mels=80, fmin=55, fmax=7500, htk=True,
                             norm=None, dtype=np.float64)
    return (torch.from_numpy(fb) @ spec).numpy()


@pytest.mark.parametrize("n", LENGTHS)
def test_mel_matches_torch_stft(n):
    wave = _noise(n, seed=n)
    ours = audio.mel_spectrogram(wave)
    ref = _torch_mel(wave)
    assert ours.dtype == np.float32
    assert ours.shape == ref.shape == (80, n // 160 + 1)
    # per element, relative to the element itself, with a floor of 1e-6 of the peak so that
    # values at float32 rounding noise level do not dominate
    err = np.abs(ours - ref) / np.maximum(np.abs(ref), 1e-6 * ref.max())
    assert err.max() < 1e-4


def test_mel_filterbank_shape_and_edges():
    fb = audio.mel_filterbank()
    assert fb.shape == (80, 257)
    assert np.all(fb >= 0) and np.all(fb.max(axis=1) > 0)  # every band is non-empty
    freqs = np.linspace(0, 8000, 257)
    used = freqs[fb.sum(axis=0) > 0]
    assert used.min() > 55 and used.max() < 7500


@pytest.mark.parametrize("n", [1, 100, 256, 257, 1066])
def test_mel_short_input_keeps_frame_count(n):
    mel = audio.mel_spectrogram(_noise(n))
    assert mel.shape == (80, n // 160 + 1)
    assert np.all(np.isfinite(mel))


def test_mel_rejects_empty_and_2d():
    with pytest.raises(ValueError):
        audio.mel_spectrogram(np.zeros(0, np.float32))
    with pytest.raises(ValueError):
        audio.mel_spectrogram(np.zeros((2, 2000), np.float32))


def test_num_frames_integer_rule():
    assert audio.num_frames(0) == 0
    assert audio.num_frames(1066) == 0 and audio.num_frames(1067) == 1
    assert audio.num_frames(audio.CLIP_SAMPLES) == audio.CLIP_FRAMES
    assert audio.num_frames(16000 * 24) == 360
    assert audio.num_frames(44100 * 10, sample_rate=44100) == 150
    for n in range(0, 200000, 997):
        f = audio.num_frames(n)
        assert f * 16000 <= n * 15 < (f + 1) * 16000
    # huge inputs stay exact where float division would round
    big = 10 ** 15 + 1066
    assert audio.num_frames(big) == big * 15 // 16000


def test_constants():
    assert audio.MIN_SAMPLES == 1067
    assert audio.num_frames(audio.MIN_SAMPLES - 1) == 0
    assert audio.CLIP_SAMPLES == int(np.ceil(audio.CLIP_FRAMES * 16000 / 15))


@pytest.mark.parametrize("ext,subtype", [(".wav", "PCM_16"), (".flac", "PCM_16"),
                                         (".ogg", "VORBIS")])
def test_load_stereo_44k(tmp_path, ext, subtype):
    sr, seconds = 44100, 1.5
    t = np.arange(int(sr * seconds)) / sr
    left = 0.5 * np.sin(2 * np.pi * 440 * t)
    stereo = np.stack([left, -0.25 * left], axis=1)  # downmix = (0.5 - 0.125) / 2 * sin
    path = tmp_path / f"speech{ext}"
    sf.write(path, stereo, sr, subtype=subtype)
    wave = audio.load_audio(path)
    assert wave.dtype == np.float32 and wave.ndim == 1
    assert abs(wave.size - 16000 * seconds) <= 1
    assert audio.num_frames(wave.size) == int(seconds * 15)
    # downmixed amplitude 0.1875 (lossy ogg is looser)
    peak = np.abs(wave[2000:-2000]).max()
    assert abs(peak - 0.1875) < (0.02 if ext == ".ogg" else 2e-3)


def test_load_mp3_where_supported(tmp_path):
    if "MP3" not in sf.available_formats():
        pytest.skip("libsndfile built without MP3")
    path = tmp_path / "speech.mp3"
    sf.write(path, 0.3 * np.sin(np.arange(22050 * 2) / 7.0), 22050, format="MP3")
    wave = audio.load_audio(path)
    # MP3 frames pad the end a little; the length is 2 s plus at most one codec frame
    assert wave.dtype == np.float32 and 32000 <= wave.size <= 32000 + 2000


def test_load_16k_mono_passthrough(tmp_path):
    wave = _noise(20000)
    path = tmp_path / "a.wav"
    sf.write(path, wave, 16000, subtype="FLOAT")
    np.testing.assert_array_equal(audio.load_audio(str(path)), wave)


def _bad_files(tmp):
    sr = 16000
    (tmp / "empty.wav").write_bytes(b"")
    (tmp / "text.wav").write_text("this is not audio\n" * 50)
    sf.write(tmp / "short.wav", np.zeros(1000, np.float32), sr)  # 1/16 s < 1/15 s
    sf.write(tmp / "short48k.wav", np.zeros(3199, np.float32), 48000)
    nan = np.zeros(4000, np.float32)
    nan[100] = np.nan
    sf.write(tmp / "nan.wav", nan, sr, subtype="FLOAT")
    inf = np.zeros(4000, np.float32)
    inf[7] = np.inf
    sf.write(tmp / "inf.wav", inf, sr, subtype="FLOAT")
    sf.write(tmp / "zero.wav", np.zeros((0, 1), np.float32), sr)
    (tmp / "folder.wav").mkdir()
    return ["missing.wav", "empty.wav", "text.wav", "short.wav", "short48k.wav", "nan.wav",
            "inf.wav", "zero.wav", "folder.wav"]


def test_load_bad_inputs_name_the_file(tmp_path):
    for name in _bad_files(tmp_path):
        with pytest.raises(ValueError, match=name):
            audio.load_audio(tmp_path / name)


def test_validate_wave():
    ok = audio.validate_wave(np.zeros(1067, np.float64), "x")
    assert ok.dtype == np.float32
    for bad, what in [(np.zeros(1066), "shorter"), (np.full(2000, np.nan), "NaN"),
                      (np.zeros((2, 2000)), "mono"), (np.array(["a"] * 2000), "numbers")]:
        with pytest.raises(ValueError, match=what):
            audio.validate_wave(bad, "clip.wav")


def test_digital_silence_gets_16_bit_dither_and_nothing_else_does():
    from gesturegen.frontend import DITHER_LSB, DITHER_MIN_RUN, dither_digital_silence

    rng = np.random.default_rng(1)
    wave = rng.uniform(-0.5, 0.5, 4000).astype(np.float32)
    wave[100:100 + DITHER_MIN_RUN] = 0  # digital silence, just long enough
    wave[1000:1000 + DITHER_MIN_RUN - 1] = 0  # one zero short of it: kept
    wave[2000:4000] = 0  # to the very end
    wave[0] = 0  # a lone zero at the start: speech
    out = dither_digital_silence(wave)
    changed = out != wave
    assert changed[100:100 + DITHER_MIN_RUN].all() and changed[2000:].all()
    assert changed.sum() == DITHER_MIN_RUN + 2000  # speech and the short run are untouched
    assert 0 < np.abs(out[changed]).max() <= DITHER_LSB
    assert abs(np.abs(out[2000:]).mean() / DITHER_LSB - 1 / 3) < 0.03  # triangular: E|x| = 1/3
    np.testing.assert_array_equal(dither_digital_silence(wave), out)  # the same every time
    np.testing.assert_array_equal(dither_digital_silence(out), out)  # no zero runs left
    speech = rng.uniform(-0.5, 0.5, 500).astype(np.float32)
    assert dither_digital_silence(speech) is speech  # nothing to do: no copy
    assert dither_digital_silence(wave) is not wave and wave[2000] == 0  # a copy, unless asked
    assert dither_digital_silence(wave, in_place=True) is wave and wave[2000] != 0


def test_zero_runs_are_found_as_a_plain_scan_finds_them():
    from gesturegen.frontend import DITHER_MIN_RUN, _zero_runs

    def plain(w):  # sample by sample
        runs, i = [], 0
        while i < len(w):
            j = i
            while j < len(w) and w[j] == 0:
                j += 1
            if j - i >= DITHER_MIN_RUN:
                runs.append((i, j))
            i = max(j, i + 1)
        return runs

    rng = np.random.default_rng(0)
    for _ in range(200):  # runs at the start, the end, across blocks, touching, lone zeros
        n = int(rng.integers(1, 2000))
        w = rng.uniform(-1, 1, n).astype(np.float32)
        for _ in range(int(rng.integers(0, 6))):
            a = int(rng.integers(0, n))
            w[a:a + int(rng.integers(1, 3 * DITHER_MIN_RUN))] = 0
        w[rng.random(n) < 0.1] = 0
        assert _zero_runs(w) == plain(w)
