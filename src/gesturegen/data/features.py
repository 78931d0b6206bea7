"""Prosody from a waveform (energy, onsets, pitch peaks) at pose-frame times, for any speech."""

from __future__ import annotations

import numpy as np

from gesturegen.audio import FPS, SAMPLE_RATE

HOP = 160  # samples between analysis frames (10 ms)
WIN = 640  # samples per analysis window (40 ms): two periods of a 50 Hz voice
ANALYSIS_RATE = SAMPLE_RATE / HOP  # 100 analysis frames per second
F0_MIN, F0_MAX = 70.0, 400.0  # Hz, the pitch search range
SILENCE_DB = 45.0  # dB below the clip's loud level that counts as silence
QUIET_REF_DB = -40.0  # dBFS: a clip's loud level is never taken below this (silence stays silent)
MIN_ONSET_GAP = 0.2  # s between two onsets (one per syllable at most)


def _framed(wave: np.ndarray, win: int) -> np.ndarray:
    pad = np.pad(wave.astype(np.float32), (win // 2, win // 2))
    n = wave.size // HOP + 1
    return np.lib.stride_tricks.sliding_window_view(pad, win)[::HOP][:n]


def frame_energy(wave: np.ndarray, n_frames: int) -> np.ndarray:
    """RMS of each pose frame's own samples (1/15 s windows), (n_frames,) float64."""
    edges = np.round(np.arange(n_frames + 1) * SAMPLE_RATE / FPS).astype(int)
    edges = np.minimum(edges, wave.size)
    sq = np.concatenate([[0.0], np.cumsum(np.asarray(wave, np.float64) ** 2)])
    count = np.maximum(edges[1:] - edges[:-1], 1)
    return np.sqrt((sq[edges[1:]] - sq[edges[:-1]]) / count)


def _peaks(x: np.ndarray, min_gap: int, threshold: float) -> np.ndarray:
    """Indices of local maxima above threshold, greedily keeping the higher of close pairs."""
    if x.size < 3:
        return np.zeros(0, dtype=int)
    cand = np.flatnonzero((x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:]) & (x[1:-1] > threshold)) + 1
    keep: list[int] = []
    for i in cand[np.argsort(-x[cand], kind="stable")]:
        if all(abs(i - j) >= min_gap for j in keep):
            keep.append(int(i))
    return np.array(sorted(keep), dtype=int)


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
    k = np.hanning(width + 2)[1:-1]
    return np.convolve(np.pad(x, width, mode="edge"), k / k.sum(), mode="same")[width:-width]


def _pitch(frames: np.ndarray, voiced: np.ndarray) -> np.ndarray:
    """Autocorrelation f0 in semitones re 100 Hz per analysis frame; NaN where unvoiced."""
    x = frames - frames.mean(axis=1, keepdims=True)
    spec = np.fft.rfft(x * np.hanning(WIN), n=2 * WIN, axis=1)
    ac = np.fft.irfft(np.abs(spec) ** 2, axis=1)[:, :WIN]
    ac /= np.maximum(ac[:, :1], 1e-12)
    lo, hi = int(SAMPLE_RATE / F0_MAX), int(SAMPLE_RATE / F0_MIN)
    lag = lo + np.argmax(ac[:, lo:hi], axis=1)
    strength = ac[np.arange(len(lag)), lag]
    semis = 12.0 * np.log2(SAMPLE_RATE / lag / 100.0)
    return np.where(voiced & (strength > 0.45), semis, np.nan)


def analyse(wave: np.ndarray, n_frames: int) -> dict:
    """Prosodic features of a 16 kHz wave, aligned to `n_frames` pose frames at 15 fps.

    Returns `energy` (n_frames,) RMS per frame, `loudness` (n_frames,) 0..1 (dB above the
    silence floor, relative to the clip's loud level), and events as pose-frame times
    (float frames): `onsets` with `onset_strength` (0..1), `pitch_peaks` with
    `pitch_strength` (semitones above the clip's median).
    """
    wave = np.asarray(wave, dtype=np.float32)
    frames = _framed(wave, WIN)
    rms = np.sqrt(np.mean(frames.astype(np.float64) ** 2, axis=1)) + 1e-7
    db = 20.0 * np.log10(rms)
    ref = max(np.percentile(db, 95), QUIET_REF_DB)  # a silent clip keeps a fixed reference
    loud100 = np.clip((db - ref + SILENCE_DB) / SILENCE_DB, 0.0, 1.0)
    t100 = np.arange(loud100.size) / ANALYSIS_RATE * FPS  # analysis frame times in pose frames
    t_pose = np.arange(n_frames) + 0.5
    loudness = np.interp(t_pose, t100, _smooth(loud100, 5))
    flux = np.maximum(np.diff(_smooth(loud100, 3), prepend=loud100[0]), 0.0)
    flux = _smooth(flux, 5)
    gap = int(MIN_ONSET_GAP * ANALYSIS_RATE)
    onset_idx = _peaks(flux, gap, 0.01)
    # Onset strength: how loud the syllable it starts becomes (peak loudness in the next 150 ms).
    ahead = np.array([loud100[i:i + 15].max() for i in onset_idx] or [], dtype=np.float64)
    semis = _pitch(frames, loud100 > 0.5)
    voiced = np.isfinite(semis)
    pitch_idx = np.zeros(0, dtype=int)
    pitch_str = np.zeros(0)
    if voiced.sum() > 5:
        med = np.median(semis[voiced])
        rel = np.where(voiced, semis - med, -10.0)
        rel_s = _smooth(np.clip(rel, -10.0, 12.0), 7)
        pitch_idx = _peaks(rel_s, int(0.3 * ANALYSIS_RATE), 1.5)
        pitch_str = rel_s[pitch_idx]
    return {
        "energy": frame_energy(wave, n_frames),
        "loudness": loudness,
        "onsets": t100[onset_idx],
        "onset_strength": ahead,
        "pitch_peaks": t100[pitch_idx],
        "pitch_strength": pitch_str,
    }


def summary_features(wave: np.ndarray, n_frames: int) -> np.ndarray:
    """A fixed-length vector of clip-level audio descriptors (for probes and diagnostics)."""
    f = analyse(wave, n_frames)
    dur = n_frames / FPS
    e = f["energy"]
    return np.array([
        np.log(e.mean() + 1e-7), np.log(e.std() + 1e-7), f["loudness"].mean(),
        (f["loudness"] > 0.2).mean(), len(f["onsets"]) / dur, f["onset_strength"].mean()
        if len(f["onsets"]) else 0.0, len(f["pitch_peaks"]) / dur,
        f["pitch_strength"].mean() if len(f["pitch_peaks"]) else 0.0,
    ])
