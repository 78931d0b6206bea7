"""The one audio front end: sample rate, frame rate, clip sizes and the numpy mel spectrogram
the generators were trained on (torchaudio's MelSpectrogram); bundles are checked against it."""

from __future__ import annotations

from functools import lru_cache

import math

import numpy as np

SAMPLE_RATE = 16000  # Hz, what the generator was trained on
FPS = 15  # pose frames per second
N_FFT = 512  # samples per FFT (32 ms)
WIN_LENGTH = 400  # samples in the Hann window (25 ms), zero-padded to N_FFT
HOP_LENGTH = 160  # samples between mel frames (10 ms)
F_MIN = 55.0  # Hz, lowest mel filter edge
F_MAX = 7500.0  # Hz, highest mel filter edge
N_MELS = 80  # mel bands
CLIP_FRAMES = 64  # pose frames in one training clip (4.27 s)
CLIP_SAMPLES = 68267  # audio samples in one SDT pack clip (64 / 15 s at 16 kHz, rounded up)
# The reference crops/pads every clip's audio to parse_audio_length(68267): a whole number
# of pose frames' worth of samples, int(64 * 16000 / 15).
CLIP_AUDIO = CLIP_FRAMES * SAMPLE_RATE // FPS  # 68266 samples
MIN_SAMPLES = -(-SAMPLE_RATE // FPS)  # 1067 samples: the shortest input that gives one frame
# Digital silence (runs of exact zeros) is given the dither of a 16-bit recording: a constant
# input comes out of the generator's instance norms looking like average speech (a window of
# zeros opened the mouth), while the quietest room tone it was trained on reads as silence.
DITHER_LSB = 1.0 / 32768  # one step of 16-bit audio
DITHER_MIN_RUN = HOP_LENGTH  # zeros in a row (10 ms) that count as digital silence


def frame_rms(audio, num_frames: int, fps: float = 15.0, sample_rate: int = SAMPLE_RATE):
    """RMS of each pose frame's own samples [round(i sr/fps), round((i+1) sr/fps)), for the
    frames the audio covers (at most num_frames)."""
    wave = check_mono(audio)
    n = min(int(num_frames), int(math.floor(wave.size * fps / sample_rate)))
    if n <= 0:
        return np.zeros(0)
    edges = np.round(np.arange(n + 1) * (sample_rate / fps)).astype(np.int64)
    energy = np.add.reduceat(np.square(wave[:edges[-1]], dtype=np.float32), edges[:-1],
                             dtype=np.float64)
    return np.sqrt(energy / np.diff(edges))


SILENCE_DB = 30.0  # dB under the input's 95th-percentile frame RMS: silent
SILENCE_FLOOR = 1e-3  # frame RMS (-60 dBFS) below which a frame is silent at any level


def silent_frames(rms: np.ndarray) -> np.ndarray:
    """Which frames are silent, from their RMS (``frame_rms``): below max(P95 x 10^(-30/20),
    1e-3), 30 dB under the input's loud level or under -60 dBFS whatever the level (noise at
    10-30 dB SNR is then not silence). Non-finite RMS values are left out of the P95."""
    rms = np.asarray(rms, dtype=np.float64)
    finite = rms[np.isfinite(rms)]
    if finite.size == 0:
        return np.zeros(rms.shape, dtype=bool)
    loud = _percentile(finite, 95.0)
    return rms < max(loud * 10.0 ** (-SILENCE_DB / 20.0), SILENCE_FLOOR)


def _percentile(x: np.ndarray, q: float) -> float:
    """np.percentile(x, q) of a non-empty 1-D array (its default linear method), by partition:
    numpy's own imports numpy.ma on its first call, about 20 ms of a cold synth on 2 cores."""
    pos = (x.size - 1) * q / 100.0
    lo = int(np.floor(pos))
    hi = min(lo + 1, x.size - 1)
    part = np.partition(x, (lo, hi))
    return float(part[lo] + (part[hi] - part[lo]) * (pos - lo))


def check_mono(audio) -> np.ndarray:
    """A mono float32 wave of finite samples (ValueError otherwise)."""
    wave = np.asarray(audio, dtype=np.float32)
    if wave.ndim != 1:
        raise ValueError(f"audio: expected a mono wave (n,), got shape {wave.shape}; load it "
                         f"with gesturegen.audio.load_audio")
    if not np.all(np.isfinite(wave)):
        raise ValueError("audio: the wave holds NaN or Inf samples")
    return wave


def dither_digital_silence(wave: np.ndarray, in_place: bool = False) -> np.ndarray:
    """The wave with each run of DITHER_MIN_RUN or more exact zeros replaced by triangular
    (TPDF) dither of +-1 DITHER_LSB peak (-98 dBFS RMS), the same noise for the same input.
    Speech is never touched; a wave without such a run is returned as it is, and one with
    them is copied first unless `in_place` (an hour of audio is 230 MB)."""
    wave = np.asarray(wave, dtype=np.float32)
    runs = _zero_runs(wave)
    if not runs:
        return wave
    out, rng = (wave if in_place else wave.copy()), np.random.default_rng(0)
    for a, b in runs:
        out[a:b] = (rng.random(b - a) - rng.random(b - a)) * DITHER_LSB
    return out


def _zero_runs(wave: np.ndarray) -> list[tuple[int, int]]:
    """[a, b) of each run of at least DITHER_MIN_RUN exact zeros.

    Such a run holds a whole aligned block of DITHER_MIN_RUN // 3 samples even where it ends
    in the last, partial block, so only all-zero blocks are looked for (a chunk at a time:
    an hour of speech needs no temporaries of its size), then each is grown to its run."""
    block = DITHER_MIN_RUN // 3
    whole = wave.size // block * block
    chunk = block * 65536
    found = [np.flatnonzero(~np.any(wave[s:min(s + chunk, whole)].reshape(-1, block), axis=1))
             + s // block for s in range(0, whole, chunk)]
    found = np.concatenate(found) if found else np.zeros(0, np.int64)
    if not found.size:
        return []
    breaks = np.flatnonzero(np.diff(found) > 1)  # consecutive zero blocks make one stretch
    runs = []
    for first, last in zip(found[np.r_[0, breaks + 1]], found[np.r_[breaks, found.size - 1]]):
        a, b = int(first) * block, (int(last) + 1) * block
        left = np.flatnonzero(wave[max(0, a - block):a])  # fewer than a block of zeros
        a = max(0, a - block) + int(left[-1]) + 1 if left.size else max(0, a - block)
        right = np.flatnonzero(wave[b:b + block])
        b = b + int(right[0]) if right.size else min(wave.size, b + block)
        if b - a >= DITHER_MIN_RUN:
            runs.append((a, b))
    return runs


def pad_or_trim(wave, length: int) -> np.ndarray:
    """A float32 wave cropped, or zero-padded at the end, to `length` samples (the
    reference's crop_pad_audio; the runtime's padding of short input with silence)."""
    wave = np.asarray(wave, dtype=np.float32)
    if wave.size >= length:
        return wave[:length]
    return np.pad(wave, (0, length - wave.size))


def num_frames(n_samples: int, sample_rate: int = SAMPLE_RATE, fps: int = FPS) -> int:
    """Pose frames for n_samples of audio: floor(n * fps / sr), in integers (no float error)."""
    return int(n_samples) * int(fps) // int(sample_rate)


def _hz_to_mel(f):
    return 2595.0 * np.log10(1.0 + np.asarray(f, dtype=np.float64) / 700.0)  # HTK


def _mel_to_hz(m):
    return 700.0 * (10.0 ** (np.asarray(m, dtype=np.float64) / 2595.0) - 1.0)


@lru_cache(maxsize=4)
def mel_filterbank(sample_rate: int = SAMPLE_RATE, n_fft: int = N_FFT, n_mels: int = N_MELS,
                   f_min: float = F_MIN, f_max: float = F_MAX) -> np.ndarray:
    """(n_mels, n_fft//2+1) triangular HTK filters, unnormalised, as torchaudio's melscale_fbanks."""
    all_freqs = np.linspace(0.0, sample_rate // 2, n_fft // 2 + 1)
    f_pts = _mel_to_hz(np.linspace(_hz_to_mel(f_min), _hz_to_mel(f_max), n_mels + 2))
    f_diff = np.diff(f_pts)
    slopes = f_pts[None, :] - all_freqs[:, None]  # (n_freqs, n_mels + 2)
    down = -slopes[:, :-2] / f_diff[:-1]
    up = slopes[:, 2:] / f_diff[1:]
    fb = np.maximum(0.0, np.minimum(down, up))
    fb.setflags(write=False)  # cached and shared: keep callers from editing it
    return fb.T


@lru_cache(maxsize=1)
def _fb_bands() -> tuple[np.ndarray, np.ndarray]:
    """The filterbank as (bins, weights), each (width, N_MELS): band m's j-th FFT bin and its
    float32 weight, zero-padded to the widest band (15 of the 257 bins)."""
    fb = mel_filterbank()
    rows = [np.flatnonzero(row) for row in fb]
    width = max(1, max(r.size for r in rows))
    bins = np.zeros((width, fb.shape[0]), np.intp)
    weights = np.zeros((width, fb.shape[0]), np.float32)
    for m, r in enumerate(rows):
        bins[:r.size, m], weights[:r.size, m] = r, fb[m, r]
    return bins, weights


def _apply_filterbank(power: np.ndarray) -> np.ndarray:
    """(T, N_FFT // 2 + 1) power to (N_MELS, T) mel, summed in a fixed order without BLAS.

    A BLAS matmul's rounding depends on its thread count and on the CPU's kernel, so the same
    audio would give other keypoints (by a rounding step) in a one-thread worker or on another
    node. The filters are 98 % zeros; the banded sum costs 2-3 ms per 10 s of audio where
    the matmul took 0.5 ms, under 1 % of a synthesis."""
    bins, weights = _fb_bands()
    mel = np.zeros((power.shape[0], weights.shape[1]), np.float32)
    for b, w in zip(bins, weights):
        mel += power[:, b] * w
    return np.ascontiguousarray(mel.T)


@lru_cache(maxsize=1)
def _window() -> np.ndarray:
    """Periodic Hann of WIN_LENGTH zero-padded, centred, to N_FFT (what torch.stft does)."""
    n = np.arange(WIN_LENGTH)
    hann = 0.5 - 0.5 * np.cos(2.0 * np.pi * n / WIN_LENGTH)
    win = np.zeros(N_FFT, dtype=np.float32)
    left = (N_FFT - WIN_LENGTH) // 2
    win[left:left + WIN_LENGTH] = hann
    win.setflags(write=False)
    return win


def mel_spectrogram(wave) -> np.ndarray:
    """Power mel (N_MELS, n // HOP_LENGTH + 1) float32, equal to torchaudio's MelSpectrogram.

    Centred frames with reflect padding of N_FFT // 2 on each side. torch refuses input of
    n <= 256 samples (the pad must be shorter than the input); here numpy's reflect pad
    repeats the reflection instead, so short input still gives n // 160 + 1 frames. Real
    inputs are at least MIN_SAMPLES long (validate_wave), where both agree exactly.
    """
    wave = np.asarray(wave, dtype=np.float32)
    if wave.ndim != 1 or wave.size == 0:
        raise ValueError(f"mel_spectrogram: expected a non-empty 1-D wave, got shape {wave.shape}")
    pad = N_FFT // 2
    padded = np.pad(wave, pad, mode="reflect")
    n_out = wave.size // HOP_LENGTH + 1
    frames = np.lib.stride_tricks.sliding_window_view(padded, N_FFT)[::HOP_LENGTH][:n_out]
    # float32 throughout (numpy >= 2 has a float32 FFT): ~2x faster than float64, and still
    # within ~1e-6 of a float64 reference, far inside torchaudio's own float32 error.
    spec = np.fft.rfft(frames * _window(), axis=-1)
    power = spec.real ** 2 + spec.imag ** 2  # (T, N_FFT // 2 + 1)
    return _apply_filterbank(power.astype(np.float32, copy=False))
