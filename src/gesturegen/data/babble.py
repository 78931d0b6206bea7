"""Babble: numpy formant synthesis of speech-like audio (syllables, pitch contour, pauses)."""

from __future__ import annotations

import numpy as np

from gesturegen.audio import SAMPLE_RATE

CTRL_HOP = 128  # samples between control/STFT frames (8 ms)
N_FFT = 512  # samples per synthesis frame (32 ms); hop = N_FFT / 4, Hann OLA sums to 2
# Vowel formants F1, F2, F3 in Hz (adult male averages, Peterson & Barney style).
VOWELS = np.array([
    [730, 1090, 2440],  # a
    [270, 2290, 3010],  # i
    [300, 870, 2240],  # u
    [530, 1840, 2480],  # e
    [570, 840, 2410],  # o
    [660, 1720, 2410],  # ae
    [490, 1350, 1690],  # er
], dtype=np.float64)
BANDWIDTHS = np.array([80.0, 110.0, 160.0])  # Hz, formant bandwidths
FORMANT_GAINS = np.array([1.0, 0.6, 0.3])  # relative formant peak amplitudes


def _timeline(n_ctrl: int, rng: np.random.Generator) -> dict:
    """Syllables and pauses as control tracks at SAMPLE_RATE / CTRL_HOP frames per second."""
    rate = SAMPLE_RATE / CTRL_HOP
    amp = np.zeros(n_ctrl)
    noise = np.zeros(n_ctrl)
    semis = np.zeros(n_ctrl)  # pitch offset from the voice's base, semitones
    formants = np.tile(VOWELS[0], (n_ctrl, 1))
    t = int(rng.uniform(0.0, 0.5) * rate)
    while t < n_ctrl:
        n_syl = int(rng.integers(3, 11))
        phrase_start = t
        phrase_len = 0
        for _ in range(n_syl):
            stressed = rng.random() < 0.3
            dur = int(rng.uniform(0.12, 0.3) * (1.3 if stressed else 1.0) * rate)
            t0, t1 = t, min(t + dur, n_ctrl)
            if t0 >= n_ctrl:
                break
            if rng.random() < 0.7:  # consonant onset: a noise burst before the vowel
                c_len = int(rng.uniform(0.02, 0.09) * rate)
                noise[t0:min(t0 + c_len, n_ctrl)] = rng.uniform(0.2, 0.6)
                t0 = min(t0 + c_len // 2, n_ctrl)
            if t1 > t0:
                u = np.linspace(0.0, 1.0, t1 - t0)
                gain = (2.0 if stressed else 1.0) * rng.uniform(0.6, 1.0)
                amp[t0:t1] = np.maximum(amp[t0:t1], gain * np.sin(np.pi * u) ** 0.6)
                semis[t0:t1] += (rng.uniform(2.0, 5.0) if stressed else 0.0) * np.sin(np.pi * u)
                formants[t0:t1] = VOWELS[rng.integers(len(VOWELS))] * rng.uniform(0.92, 1.08)
            t = t1
            phrase_len = t - phrase_start
        if phrase_len > 0:  # declination: pitch falls ~4 semitones over a phrase
            end = min(phrase_start + phrase_len, n_ctrl)
            semis[phrase_start:end] += np.linspace(2.0, -2.0, end - phrase_start)
        t += int(rng.uniform(0.12, 0.9) * rate)  # pause between phrases
    return {"amp": amp, "noise": noise, "semis": semis, "formants": formants}


def _frames(x: np.ndarray, n_frames: int) -> np.ndarray:
    return np.lib.stride_tricks.sliding_window_view(x, N_FFT)[::CTRL_HOP][:n_frames]


def _overlap_add(frames: np.ndarray, length: int) -> np.ndarray:
    """Sum frames at hop N_FFT/4 (four interleaved blocks, no Python loop over frames)."""
    n_frames = frames.shape[0]
    out = np.zeros((n_frames + 3) * CTRL_HOP)
    for j in range(N_FFT // CTRL_HOP):
        block = frames[:, j * CTRL_HOP:(j + 1) * CTRL_HOP].reshape(-1)
        out[j * CTRL_HOP:j * CTRL_HOP + block.size] += block
    return out[:length]


def babble(n_samples: int, rng: np.random.Generator) -> np.ndarray:
    """`n_samples` of speech-like float32 audio at 16 kHz; deterministic for a given rng state."""
    n_ctrl = n_samples // CTRL_HOP + N_FFT // CTRL_HOP + 1
    tl = _timeline(n_ctrl, rng)
    female = rng.random() < 0.5
    base_f0 = rng.uniform(170.0, 240.0) if female else rng.uniform(90.0, 140.0)
    fscale = 1.15 if female else 1.0  # shorter vocal tract, higher formants
    # Slow pitch wander plus the syllable accents, in semitones.
    wander = np.cumsum(rng.normal(0.0, 0.08, n_ctrl))
    f0_ctrl = base_f0 * 2.0 ** ((tl["semis"] + wander - wander.mean()) / 12.0)
    n_total = n_ctrl * CTRL_HOP + N_FFT
    f0 = np.interp(np.arange(n_total), np.arange(n_ctrl) * CTRL_HOP, f0_ctrl)
    phase = np.cumsum(f0 / SAMPLE_RATE)
    pulses = 2.0 * (phase % 1.0) - 1.0  # sawtooth glottal source, -6 dB/octave harmonics
    noise = rng.standard_normal(n_total)
    window = np.hanning(N_FFT + 1)[:-1]
    voiced = np.fft.rfft(_frames(pulses, n_ctrl) * window, axis=-1)
    unvoiced = np.fft.rfft(_frames(noise, n_ctrl) * window, axis=-1)
    freqs = np.fft.rfftfreq(N_FFT, 1.0 / SAMPLE_RATE)
    fm = tl["formants"] * fscale  # (n_ctrl, 3)
    env = (FORMANT_GAINS / (1.0 + ((freqs[:, None, None] - fm[None]) / BANDWIDTHS) ** 2)).sum(-1)
    env = env.T + 0.02  # (n_ctrl, bins), small floor between formants
    fric = 1.0 / (1.0 + np.exp(-(freqs - 3000.0) / 400.0))  # consonant noise is high-passed
    spec = (voiced * env * tl["amp"][:, None] * 0.05
            + unvoiced * fric * tl["noise"][:, None] * 0.02)
    out = _overlap_add(np.fft.irfft(spec, n=N_FFT, axis=-1), n_samples + N_FFT) / 2.0
    out = out[N_FFT // 2:N_FFT // 2 + n_samples]
    out += rng.normal(0.0, 1e-4, n_samples)  # room-noise floor: no exact digital silence
    peak = np.max(np.abs(out)) or 1.0
    return (out * (rng.uniform(0.3, 0.8) / peak)).astype(np.float32)
