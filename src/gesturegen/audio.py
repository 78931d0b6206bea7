"""Audio front end: load and resample speech, frame counts, and the numpy mel spectrogram."""

from __future__ import annotations

import os
from functools import lru_cache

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
CLIP_SAMPLES = 68267  # audio samples in one training clip (64 / 15 s at 16 kHz, rounded up)
MIN_SAMPLES = -(-SAMPLE_RATE // FPS)  # 1067 samples: the shortest input that gives one frame
MAX_SECONDS = 4 * 3600  # s; longer input is refused before decoding (4 h is 0.9 GB at 16 kHz)

__all__ = [
    "SAMPLE_RATE", "FPS", "N_FFT", "WIN_LENGTH", "HOP_LENGTH", "F_MIN", "F_MAX", "N_MELS",
    "CLIP_FRAMES", "CLIP_SAMPLES", "MIN_SAMPLES",
    "load_audio", "validate_wave", "num_frames", "mel_spectrogram", "mel_filterbank",
]


def num_frames(n_samples: int, sample_rate: int = SAMPLE_RATE, fps: int = FPS) -> int:
    """Pose frames for n_samples of audio: floor(n * fps / sr), in integers (no float error)."""
    return int(n_samples) * int(fps) // int(sample_rate)


def validate_wave(wave, name: str = "audio") -> np.ndarray:
    """Check a mono wave is 1-D, finite and at least one pose frame long; return it as float32."""
    wave = np.asarray(wave)
    if wave.ndim != 1:
        raise ValueError(f"{name}: expected a mono 1-D wave, got shape {wave.shape}; downmix first")
    if not np.issubdtype(wave.dtype, np.number):
        raise ValueError(f"{name}: audio samples must be numbers, got dtype {wave.dtype}")
    wave = np.ascontiguousarray(wave, dtype=np.float32)
    if not np.all(np.isfinite(wave)):
        bad = int(np.count_nonzero(~np.isfinite(wave)))
        raise ValueError(f"{name}: audio has {bad} NaN or Inf samples; re-export the file")
    if num_frames(wave.size) < 1:
        raise ValueError(
            f"{name}: audio is {wave.size / SAMPLE_RATE:.4f} s long, shorter than one pose frame "
            f"(1/{FPS} s = {MIN_SAMPLES} samples at {SAMPLE_RATE} Hz); give a longer file")
    return wave


def check_duration(frames: int, sample_rate: int, name: str) -> None:
    """Refuse audio longer than MAX_SECONDS before it is decoded and resampled."""
    if frames > MAX_SECONDS * sample_rate:
        raise ValueError(
            f"{name}: audio is {frames / sample_rate / 3600:.1f} h long ({frames} samples at "
            f"{sample_rate} Hz), over the limit of {MAX_SECONDS / 3600:g} h; cut it into parts")


def truncation_note(path: str) -> str:
    """' (the file is truncated: ...)' for a RIFF/WAV whose header promises more bytes than
    the file holds, else ''; tells a cut-off download from a really short recording."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(12)
        size = os.path.getsize(path)
    except OSError:
        return ""
    if len(head) < 12 or head[:4] not in (b"RIFF", b"RF64") or head[8:12] != b"WAVE":
        return ""
    promised = int.from_bytes(head[4:8], "little") + 8
    if head[:4] == b"RIFF" and promised > size:
        return (f" (the file is truncated: its header promises {promised} bytes, the file "
                f"has {size}; re-copy or re-export it)")
    return ""


def _read(path: str) -> tuple[np.ndarray, int]:
    """Read any file libsndfile understands as (frames, channels) float32 plus its rate."""
    import soundfile as sf  # runtime dependency; imported here to keep `import gesturegen` light

    if not os.path.exists(path):
        raise ValueError(f"{path}: audio file not found")
    if os.path.isdir(path):
        raise ValueError(f"{path}: is a folder, expected an audio file")
    if os.path.getsize(path) == 0:
        raise ValueError(f"{path}: audio file is empty (0 bytes)")
    try:
        data, sr = sf.read(path, dtype="float32", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, TypeError) as e:
        reason = getattr(e, "error_string", None) or str(e)  # libsndfile's text, without the path
        raise ValueError(f"{path}: not readable as audio ({reason}){truncation_note(path)}; "
                         f"use wav, flac, ogg or mp3") from e
    return data, int(sr)


def load_audio(path) -> np.ndarray:
    """Load an audio file as float32 mono at 16 kHz (downmixed, soxr HQ resampled), validated."""
    import soxr

    path = os.fspath(path)
    data, sr = _read(path)
    if data.size == 0:
        raise ValueError(f"{path}: audio file holds no samples")
    check_duration(data.shape[0], sr, path)  # before resampling multiplies it
    if not np.all(np.isfinite(data)):
        raise ValueError(f"{path}: audio has NaN or Inf samples; re-export the file")
    # Check length before resampling so a tiny file gets the duration message, not a soxr error.
    if data.shape[0] * FPS < sr:
        raise ValueError(
            f"{path}: audio is {data.shape[0] / sr:.4f} s long, shorter than one pose frame "
            f"(1/{FPS} s){truncation_note(path)}; give a longer file")
    mono = data.mean(axis=1, dtype=np.float32) if data.shape[1] > 1 else data[:, 0]
    if sr != SAMPLE_RATE:
        mono = soxr.resample(mono, sr, SAMPLE_RATE, quality="HQ")
    return validate_wave(mono, path)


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
def _fb32() -> np.ndarray:
    return np.ascontiguousarray(mel_filterbank(), dtype=np.float32)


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
    return np.ascontiguousarray(_fb32() @ power.T, dtype=np.float32)
