"""TTS speech streams and recording-like augmentation: engines, determinism, SNR, band, reverb."""

import numpy as np
import pytest

from gesturegen.audio import SAMPLE_RATE
from gesturegen.data import augment as aug
from gesturegen.data import tts
from gesturegen.data.generate import make_synthetic
from gesturegen.data.sdt import read_rows

SECONDS = 2


def _have(engine):
    return engine in tts.installed()


@pytest.mark.parametrize("engine", tts.ENGINES)
def test_each_engine_speaks_and_repeats(engine):
    if not _have(engine):
        pytest.skip(f"{engine} is not installed")
    n = SECONDS * SAMPLE_RATE
    wave, info = tts.speech_stream(n, np.random.default_rng(3), ("en",), (engine,))
    again, info2 = tts.speech_stream(n, np.random.default_rng(3), ("en",), (engine,))
    assert wave.dtype == np.float32 and wave.ndim == 1 and wave.size >= n
    assert np.all(np.isfinite(wave)) and 0.3 < np.max(np.abs(wave)) <= 0.8 + 1e-6
    # Speech, not silence: a good share of 20 ms frames carries energy.
    frames = wave[: wave.size // 320 * 320].reshape(-1, 320)
    assert (np.sqrt(np.mean(frames ** 2, axis=1)) > 0.01).mean() > 0.3
    assert info["engine"] == engine and info["language"] == "en"
    assert info["voice"] and info["rate"] is not None
    assert info == info2 and wave.tobytes() == again.tobytes()


def test_rate_changes_duration():
    engine = next((e for e in ("flite", "festival") if _have(e)), None)
    if engine is None:
        pytest.skip("neither flite nor festival is installed")
    import tempfile
    from pathlib import Path

    say = tts._flite if engine == "flite" else tts._festival
    voice = tts.installed()[engine][0]
    with tempfile.TemporaryDirectory() as tmp:
        slow = say("The weather is strange today.", voice, 1.3, 110, Path(tmp))
        fast = say("The weather is strange today.", voice, 0.8, 110, Path(tmp))
    assert slow.size > 1.3 * fast.size


def test_mandarin_only_through_espeak_and_clear_errors(monkeypatch):
    if _have("flite"):
        with pytest.raises(ValueError, match="no TTS engine for languages cmn"):
            tts.speech_stream(SAMPLE_RATE, np.random.default_rng(0), ("cmn",), ("flite",))
    with pytest.raises(ValueError, match="unknown TTS engine"):
        tts.choices(("en",), ("sam",))
    with pytest.raises(ValueError, match="unknown TTS engine.*language"):
        tts.choices(("fr",))
    monkeypatch.setattr(tts, "installed", lambda: {})
    with pytest.raises(ValueError, match="installed: none"):
        tts.speech_stream(SAMPLE_RATE, np.random.default_rng(0))


def _speechlike(seconds=3.0, seed=0):
    """Amplitude-modulated harmonics with pauses: power and band content like speech."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * SAMPLE_RATE)) / SAMPLE_RATE
    f0 = 120 + 20 * np.sin(2 * np.pi * 0.5 * t)
    phase = 2 * np.pi * np.cumsum(f0) / SAMPLE_RATE
    x = sum(np.sin(h * phase) / h for h in range(1, 30))
    env = np.clip(np.sin(2 * np.pi * 3 * t + rng.uniform(0, 6)), 0, None)
    return (0.5 * x * env / np.max(np.abs(x * env))).astype(np.float32)


def _snr_db(clean, noisy):
    clean = clean.astype(np.float64)
    return 10 * np.log10(np.mean(clean ** 2) / np.mean((noisy.astype(np.float64) - clean) ** 2))


@pytest.mark.parametrize("kind", aug.NOISES)
def test_noise_snr_is_the_asked_one(kind):
    x = _speechlike().astype(np.float64)
    for seed, snr_db in enumerate((10.0, 20.0, 30.0)):
        y = aug.add_noise(x, np.random.default_rng(seed), snr_db, kind)
        assert abs(_snr_db(x, y) - snr_db) < 1.0
    x32 = x.astype(np.float32)
    only_noise = {"reverb": 0, "noise": 1, "phone": 0, "gain": 0}
    for seed in range(4):
        y, info = aug.augment(x32, np.random.default_rng(seed), only_noise)
        assert aug.SNR_DB[0] <= info["snr_db"] <= aug.SNR_DB[1] and info["noise"] in aug.NOISES
        assert abs(_snr_db(x32, y) - info["snr_db"]) < 1.0


def _band_power(x, lo, hi):
    spec = np.abs(np.fft.rfft(x.astype(np.float64))) ** 2
    f = np.fft.rfftfreq(x.size, 1 / SAMPLE_RATE)
    return spec[(f >= lo) & (f < hi)].sum()


def test_telephone_band_removes_low_and_high():
    x = (0.1 * np.random.default_rng(1).standard_normal(2 * SAMPLE_RATE)).astype(np.float32)
    y, info = aug.augment(x, np.random.default_rng(0), {"reverb": 0, "noise": 0, "phone": 1,
                                                        "gain": 0})
    assert info["phone"] and y.size == x.size
    inside = _band_power(y, 500, 3000) / _band_power(x, 500, 3000)
    assert 0.8 < inside < 1.25  # the band passes, within 1 dB
    for lo, hi in ((20, 280), (3450, 8000)):
        assert _band_power(y, lo, hi) < 1e-3 * _band_power(x, lo, hi)  # 30 dB down or more


def test_reverb_lengthens_the_tail():
    x = np.zeros(SAMPLE_RATE, np.float32)
    x[:3200] = _speechlike(0.2)
    y, info = aug.augment(x, np.random.default_rng(5), {"reverb": 1, "noise": 0, "phone": 0,
                                                        "gain": 0})
    assert aug.RT60_S[0] <= info["rt60"] <= aug.RT60_S[1]
    tail = slice(3200 + 800, 3200 + 3200)  # 50-200 ms after the sound stopped
    assert np.sum(x[tail] ** 2) == 0 and np.sum(y[tail] ** 2) > 1e-4 * np.sum(y ** 2)
    assert np.corrcoef(x[:3200], y[:3200])[0, 1] > 0.5  # the direct path is kept


def test_gain_never_clips_and_is_deterministic():
    x = _speechlike() * np.float32(1.9)  # peak 0.95
    for seed in range(20):
        y, info = aug.augment(x, np.random.default_rng(seed), {"gain": 1, "noise": 1,
                                                               "reverb": 1})
        assert np.max(np.abs(y)) <= 1.0 and np.all(np.isfinite(y))
        assert aug.GAIN_DB[0] - 1e-9 <= info["gain_db"] <= aug.GAIN_DB[1]
        again, _ = aug.augment(x, np.random.default_rng(seed), {"gain": 1, "noise": 1,
                                                                "reverb": 1})
        assert again.tobytes() == y.tobytes()
    quiet, info = aug.augment(x, np.random.default_rng(0), {"gain": 1, "noise": 0, "reverb": 0,
                                                            "phone": 0})
    assert np.allclose(quiet, x * 10 ** (info["gain_db"] / 20), atol=1e-6)
    silent, info = aug.augment(np.zeros(800, np.float32), np.random.default_rng(0))
    assert not np.any(silent) and aug.describe(info) == ""
    with pytest.raises(ValueError, match="unknown augmentation step"):
        aug.augment(x, np.random.default_rng(0), {"echo": 1})


def test_dataset_tts_augment_keeps_motion_and_records_it(tmp_path):
    if not tts.installed():
        pytest.skip("no TTS engine installed")
    make_synthetic(tmp_path / "a", 3, seed=4, audio="tts", languages=("en",), jobs=1)
    make_synthetic(tmp_path / "b", 3, seed=4, audio="tts", languages=("en",), jobs=1,
                   augment=True)
    rows_a, rows_b = read_rows(tmp_path / "a" / "synth"), read_rows(tmp_path / "b" / "synth")
    assert "augment" not in rows_a[0] and all(r["voice"] == rows_b[0]["voice"] for r in rows_b)
    assert rows_b[0]["voice"].split(":")[0] in tts.ENGINES
    assert any(r["augment"] for r in rows_b)
    for ra, rb in zip(rows_a, rows_b):
        a = np.load(tmp_path / "a" / "synth" / ra["pose_fn"])
        b = np.load(tmp_path / "b" / "synth" / rb["pose_fn"])
        assert np.array_equal(a["pose"], b["pose"])  # the motion follows the clean speech
        assert a["audio"].shape == b["audio"].shape
        assert (rb["augment"] == "") == np.array_equal(a["audio"], b["audio"])


def test_committed_real_speech_matches_its_record():
    import json
    from pathlib import Path

    from gesturegen.audio import load_audio

    folder = Path(__file__).resolve().parents[1] / "examples" / "real_speech"
    entries = json.loads((folder / "sources.json").read_text())
    assert entries
    for e in entries:
        wave = load_audio(folder / e["output"])
        assert abs(wave.size / SAMPLE_RATE - e["seconds"]) < 0.01
        assert 0.1 < np.max(np.abs(wave)) <= 1.0 and e["license"] and e["version"]


def test_cli_augment_and_tts_errors(tmp_path, monkeypatch):
    from click.testing import CliRunner

    import gesturegen.cli

    def run(*args):
        return CliRunner().invoke(gesturegen.cli.main, ["-q", "dataset", "synth", *map(str, args)])

    result = run("-o", tmp_path, "--clips", 2, "-j", 1, "--augment")
    assert result.exit_code == 0, result.output
    rows = read_rows(tmp_path / "synth")
    assert [r["language"] for r in rows] == ["babble"] * 2 and all("augment" in r for r in rows)
    monkeypatch.setattr(tts, "installed", lambda: {})
    result = run("-o", tmp_path / "b", "--clips", 2, "--audio", "tts")
    assert result.exit_code == 1 and result.output.startswith("error: no TTS engine")


def test_a_session_pauses_between_phrases_like_real_talk():
    # A stand-in engine: each call says its text as one second of tone per sentence.
    calls = []

    def say(text):
        n = text.count(".") + text.count("?") + text.count("!")
        calls.append(n)
        return np.full(n * SAMPLE_RATE, 0.5, np.float32)

    from gesturegen.data.espeak import speak_session

    wave = speak_session(120 * SAMPLE_RATE, np.random.default_rng(0), "en", say, "tone")
    assert set(calls) <= {1, 2, 3} and len(set(calls)) == 3  # phrases of 1-3 sentences
    silent = np.concatenate([[False], wave == 0, [False]]).astype(np.int8)
    starts, ends = np.flatnonzero(np.diff(silent) == 1), np.flatnonzero(np.diff(silent) == -1)
    pauses = (ends - starts) / SAMPLE_RATE
    assert len(pauses) == len(calls)  # one pause after every phrase
    assert pauses.min() >= 0.15 and pauses.max() <= 2.5
    long = (pauses >= 0.8).mean()  # long pauses, in which hands rest and the mouth shuts
    assert 0.15 < long < 0.55, long
