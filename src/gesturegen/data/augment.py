"""Make clean synthetic speech sound recorded: room reverb, background noise, telephone, gain."""

from __future__ import annotations

import numpy as np

from gesturegen.audio import SAMPLE_RATE

# Chance of each step; they run in this order, as sound meets a room, a line and a mic.
P_DEFAULT = {"reverb": 0.4, "noise": 0.5, "phone": 0.15, "gain": 0.8}
RT60_S = (0.2, 0.8)  # reverberation time: 60 dB decay of the impulse response
DRR_DB = (0.0, 12.0)  # direct-to-reverberant energy ratio of the impulse response
SNR_DB = (10.0, 30.0)  # speech power over noise power, both over the whole wave
GAIN_DB = (-12.0, 6.0)
NOISES = ("white", "pink", "brown", "bursts")
PHONE_BAND_HZ = (300.0, 3400.0)
PHONE_RATE = 8000  # the line's sample rate
PEAK = 0.99  # a gain that would pass this peak is lowered to it instead of clipping


def _spectral_noise(n: int, rng: np.random.Generator, exponent: float) -> np.ndarray:
    """Gaussian noise with power spectrum ~ 1/f**exponent (0 white, 1 pink, 2 brown)."""
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, 1.0 / SAMPLE_RATE)
    f[0] = f[1] if n > 1 else 1.0
    return np.fft.irfft(spec / f ** (exponent / 2), n)


def room_tone(n: int, rng: np.random.Generator, top_db: float) -> tuple[np.ndarray, str]:
    """A recording with nobody speaking: white to brown noise at 25 to 3 dB under `top_db`
    dBFS, or (one time in ten) digital silence; and what it is."""
    if rng.random() < 0.1:
        return np.zeros(n, np.float32), "digital silence"
    exponent, level = rng.uniform(0.0, 2.0), rng.uniform(top_db - 25.0, top_db - 3.0)
    noise = _spectral_noise(n, rng, exponent)
    noise *= 10 ** (level / 20) / max(float(np.sqrt(np.mean(noise ** 2))), 1e-12)
    return noise.astype(np.float32), f"room tone 1/f^{exponent:.2f} at {level:.0f} dBFS"


def _bursts(n: int, rng: np.random.Generator) -> np.ndarray:
    """Babble-like noise without other speech to sum: speech-band (200-3500 Hz) noise in
    bursts of 0.1-0.4 s at a syllable-like rate, from 3 overlapping pseudo-talkers."""
    spec = np.fft.rfft(rng.standard_normal(n))
    f = np.fft.rfftfreq(n, 1.0 / SAMPLE_RATE)
    band = np.fft.irfft(spec * ((f >= 200) & (f <= 3500)) / np.maximum(f, 200) ** 0.5, n)
    env = np.zeros(n)
    for _ in range(3):
        t = int(rng.integers(0, SAMPLE_RATE // 4))
        while t < n:
            length = int(rng.uniform(0.1, 0.4) * SAMPLE_RATE)
            seg = np.hanning(length)[: max(0, min(length, n - t))]
            env[t:t + seg.size] += rng.uniform(0.3, 1.0) * seg
            t += length + int(rng.uniform(0.02, 0.3) * SAMPLE_RATE)
    return band * env


def add_noise(wave: np.ndarray, rng: np.random.Generator, snr_db: float,
              kind: str) -> np.ndarray:
    """`wave` plus noise of `kind` (NOISES) scaled to `snr_db` over the whole wave's power."""
    n = wave.size
    if kind == "bursts":
        noise = _bursts(n, rng)
    else:
        noise = _spectral_noise(n, rng, {"white": 0.0, "pink": 1.0, "brown": 2.0}[kind])
    p_signal = float(np.mean(np.square(wave, dtype=np.float64)))
    p_noise = float(np.mean(np.square(noise))) or 1.0
    return wave + noise * np.sqrt(p_signal / p_noise / 10 ** (snr_db / 10))


def room_response(rng: np.random.Generator, rt60: float, drr_db: float) -> np.ndarray:
    """A synthetic room impulse response: a unit direct path, then exponentially decaying
    noise (60 dB down after rt60 seconds) from 1-5 ms on, with `drr_db` of direct over tail."""
    n = int(1.2 * rt60 * SAMPLE_RATE)
    t = np.arange(n) / SAMPLE_RATE
    tail = rng.standard_normal(n) * 10.0 ** (-3.0 * t / rt60)
    tail[: int(rng.uniform(0.001, 0.005) * SAMPLE_RATE)] = 0.0
    tail *= np.sqrt(10 ** (-drr_db / 10) / float(np.sum(tail ** 2)))
    tail[0] = 1.0
    return tail


def reverb(wave: np.ndarray, ir: np.ndarray) -> np.ndarray:
    """`wave` convolved with `ir` (FFT), cut to the input's length, at the input's RMS."""
    size = 1 << int(np.ceil(np.log2(wave.size + ir.size - 1)))
    out = np.fft.irfft(np.fft.rfft(wave, size) * np.fft.rfft(ir, size), size)[: wave.size]
    rms_in, rms_out = np.sqrt(np.mean(wave ** 2)), np.sqrt(np.mean(out ** 2))
    return out * (rms_in / rms_out if rms_out > 0 else 1.0)


def telephone(wave: np.ndarray) -> np.ndarray:
    """A telephone line: down to 8 kHz (soxr), band-pass 300-3400 Hz, back to 16 kHz."""
    import soxr  # the runtime's resampler; imported here as audio.py does

    narrow = soxr.resample(wave.astype(np.float64), SAMPLE_RATE, PHONE_RATE, quality="HQ")
    spec = np.fft.rfft(narrow)
    f = np.fft.rfftfreq(narrow.size, 1.0 / PHONE_RATE)
    lo, hi = PHONE_BAND_HZ
    # Zero outside the band, with 50 Hz cosine ramps just inside its edges (no ringing).
    gain = np.clip(np.minimum((f - lo) / 50.0, (hi - f) / 50.0), 0.0, 1.0)
    narrow = np.fft.irfft(spec * (0.5 - 0.5 * np.cos(np.pi * gain)), narrow.size)
    back = soxr.resample(narrow, PHONE_RATE, SAMPLE_RATE, quality="HQ")
    return np.pad(back, (0, max(0, wave.size - back.size)))[: wave.size]


def augment(wave: np.ndarray, rng: np.random.Generator, p: dict | None = None
            ) -> tuple[np.ndarray, dict]:
    """Each step of P_DEFAULT (overridden by `p`) with its chance: reverb, noise, telephone,
    gain; the wave never passes PEAK (it is scaled down, never clipped). Returns the float32
    wave and what was done: dict(rt60, drr_db, noise, snr_db, phone, gain_db), None = not done.
    The same rng state gives the same bytes."""
    chance = {**P_DEFAULT, **(p or {})}
    bad = sorted(set(chance) - set(P_DEFAULT))
    if bad:
        raise ValueError(f"unknown augmentation step(s) {bad}: use {', '.join(P_DEFAULT)}")
    x = np.asarray(wave, dtype=np.float64)
    info = {"rt60": None, "drr_db": None, "noise": None, "snr_db": None, "phone": False,
            "gain_db": None}
    if not np.any(x):  # silence stays silence: no power to set an SNR or a gain against
        return x.astype(np.float32), info
    if rng.random() < chance["reverb"]:
        info["rt60"], info["drr_db"] = float(rng.uniform(*RT60_S)), float(rng.uniform(*DRR_DB))
        x = reverb(x, room_response(rng, info["rt60"], info["drr_db"]))
    if rng.random() < chance["noise"]:
        info["noise"] = NOISES[rng.integers(len(NOISES))]
        info["snr_db"] = float(rng.uniform(*SNR_DB))
        x = add_noise(x, rng, info["snr_db"], info["noise"])
    if rng.random() < chance["phone"]:
        info["phone"] = True
        x = telephone(x)
    gain = 10 ** (float(rng.uniform(*GAIN_DB)) / 20) if rng.random() < chance["gain"] else 1.0
    peak = float(np.max(np.abs(x)))
    gain = min(gain, PEAK / peak) if peak > 0 else gain
    if gain != 1.0:
        info["gain_db"] = 20 * float(np.log10(gain))
    return (x * gain).astype(np.float32), info


def describe(info: dict) -> str:
    """One short text of what augment() did, for a CSV cell ('' when nothing)."""
    parts = []
    if info.get("rt60") is not None:
        parts.append(f"reverb:{info['rt60']:.2f}s/drr{info['drr_db']:.0f}dB")
    if info.get("noise"):
        parts.append(f"noise:{info['noise']}@{info['snr_db']:.1f}dB")
    if info.get("phone"):
        parts.append("phone")
    if info.get("gain_db") is not None:
        parts.append(f"gain:{info['gain_db']:+.1f}dB")
    return " ".join(parts)
