"""Audio front end: load and resample speech, frame counts, and the numpy mel spectrogram."""

from __future__ import annotations

import io
import os
import subprocess
import tempfile
import threading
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
FFMPEG_BLOCK = 1 << 16  # bytes read from ffmpeg at a time (1 s of 16 kHz float32)
MAX_SECONDS = 4 * 3600  # s; longer input is refused before decoding (4 h is 0.9 GB at 16 kHz)

__all__ = [
    "SAMPLE_RATE", "FPS", "N_FFT", "WIN_LENGTH", "HOP_LENGTH", "F_MIN", "F_MAX", "N_MELS",
    "CLIP_FRAMES", "CLIP_SAMPLES", "MIN_SAMPLES",
    "load_audio", "resample", "ffmpeg_exe", "validate_wave", "num_frames", "mel_spectrogram", "mel_filterbank",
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


def ffmpeg_exe() -> str:
    """Path of the ffmpeg binary that imageio-ffmpeg ships (no system ffmpeg needed)."""
    try:
        import imageio_ffmpeg  # runtime dependency, only needed for what libsndfile cannot read
    except ImportError as e:
        raise RuntimeError("imageio-ffmpeg is not installed; pip install imageio-ffmpeg") from e
    try:
        return imageio_ffmpeg.get_ffmpeg_exe()
    except RuntimeError as e:
        raise RuntimeError(f"imageio-ffmpeg found no ffmpeg binary: {e}") from e


def _ffmpeg_decode(source, name: str, data: bytes | None = None) -> np.ndarray:
    """Decode any audio or video ffmpeg reads to 16 kHz mono float32, read as a stream.

    `source` is a path, or "pipe:0" with `data` (bytes) or a file object's descriptor fed to
    ffmpeg's stdin. ffmpeg downmixes and resamples (soxr) itself, so the whole file at its
    own rate and channel count is never in memory: only the 64 kB/s result is.
    """
    stdin = subprocess.PIPE if data is not None else (source if not isinstance(
        source, (str, bytes)) else subprocess.DEVNULL)
    url = source if isinstance(source, str) else "pipe:0"
    cmd = [ffmpeg_exe(), "-hide_banner", "-loglevel", "error", "-i", url, "-map", "0:a:0",
           "-ac", "1", "-ar", str(SAMPLE_RATE), "-af", "aresample=resampler=soxr",
           "-f", "f32le", "pipe:1"]
    with tempfile.TemporaryFile() as err:
        proc = subprocess.Popen(cmd, stdin=stdin, stdout=subprocess.PIPE, stderr=err)
        feeder = None
        if data is not None:  # a thread feeds stdin so neither pipe can fill up and stall
            feeder = threading.Thread(target=_feed, args=(proc.stdin, data), daemon=True)
            feeder.start()
        buf = bytearray()
        try:
            while True:
                block = proc.stdout.read(FFMPEG_BLOCK)
                if not block:
                    break
                buf += block
                check_duration(len(buf) // 4, SAMPLE_RATE, name)  # a stream has no header
        finally:
            proc.stdout.close()
            rc = proc.wait()
            if feeder is not None:
                feeder.join()
        if rc != 0:
            err.seek(0)
            lines = err.read().decode("utf-8", "replace").strip().splitlines()
            reason = lines[-1] if lines else f"exit status {rc}"
            raise ValueError(f"{name}: not readable as audio or video ({reason})"
                             f"{truncation_note(url) if url != 'pipe:0' else ''}; give a "
                             f"file with an audio stream that ffmpeg decodes")
    wave = np.frombuffer(buf, dtype=np.float32, count=len(buf) // 4)
    if wave.size == 0:
        raise ValueError(f"{name}: holds no audio samples")
    return wave


def _feed(pipe, data: bytes) -> None:
    try:
        pipe.write(data)
    except (BrokenPipeError, OSError):
        pass  # ffmpeg stopped reading; its exit status says why
    finally:
        try:
            pipe.close()
        except OSError:
            pass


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


def _read_soundfile(source, name: str):
    """(frames, channels) float32 and rate through libsndfile, or None if it cannot read it."""
    import soundfile as sf  # runtime dependency; imported here to keep `import gesturegen` light

    try:
        data, sr = sf.read(source, dtype="float32", always_2d=True)
    except (sf.LibsndfileError, RuntimeError, TypeError):
        return None  # not a format libsndfile knows: ffmpeg gets the next try
    return data, int(sr)


def _check_path(path: str) -> None:
    if not os.path.exists(path):
        raise ValueError(f"{path}: audio file not found")
    if os.path.isdir(path):
        raise ValueError(f"{path}: is a folder, expected an audio file")
    if os.path.isfile(path) and os.path.getsize(path) == 0:
        raise ValueError(f"{path}: audio file is empty (0 bytes)")


def _to_mono_16k(data: np.ndarray, sr: int, name: str) -> np.ndarray:
    """(frames, channels) at sr -> validated 16 kHz mono float32 (soxr HQ)."""
    import soxr

    if data.size == 0:
        raise ValueError(f"{name}: audio file holds no samples")
    check_duration(data.shape[0], sr, name)  # before resampling multiplies it
    if not np.all(np.isfinite(data)):
        raise ValueError(f"{name}: audio has NaN or Inf samples; re-export the file")
    # Check length before resampling so a tiny file gets the duration message, not a soxr error.
    if data.shape[0] * FPS < sr:
        raise ValueError(
            f"{name}: audio is {data.shape[0] / sr:.4f} s long, shorter than one pose frame "
            f"(1/{FPS} s){truncation_note(name)}; give a longer file")
    mono = data.mean(axis=1, dtype=np.float32) if data.shape[1] > 1 else data[:, 0]
    if sr != SAMPLE_RATE:
        mono = soxr.resample(mono, sr, SAMPLE_RATE, quality="HQ")
    return validate_wave(mono, name)


def resample(wave, sample_rate: int, name: str = "audio") -> np.ndarray:
    """A mono wave at `sample_rate` Hz -> validated float32 at 16 kHz."""
    wave = np.asarray(wave)
    if wave.ndim != 1:
        raise ValueError(f"{name}: expected a mono 1-D wave, got shape {wave.shape}; downmix first")
    if int(sample_rate) <= 0:
        raise ValueError(f"{name}: sample_rate must be a positive number of Hz, got {sample_rate}")
    if int(sample_rate) == SAMPLE_RATE:
        return validate_wave(wave, name)
    if not np.issubdtype(wave.dtype, np.number):
        raise ValueError(f"{name}: audio samples must be numbers, got dtype {wave.dtype}")
    return _to_mono_16k(np.asarray(wave, np.float32)[:, None], int(sample_rate), name)


def load_audio(source, name: str | None = None) -> np.ndarray:
    """Audio as float32 mono at 16 kHz (downmixed, soxr HQ resampled), validated.

    `source` is a path (any audio or video file: libsndfile first, else the bundled ffmpeg;
    a FIFO or device is read once, by ffmpeg), the file's bytes, or a binary file object
    (`sys.stdin.buffer` works). `name` is what errors call it [default: the path].
    """
    if isinstance(source, (bytes, bytearray, memoryview)):
        name = name or "audio bytes"
        data = bytes(source)
        if not data:
            raise ValueError(f"{name}: empty (0 bytes)")
        got = _read_soundfile(io.BytesIO(data), name)
        return _to_mono_16k(*got, name) if got else validate_wave(
            _ffmpeg_decode("pipe:0", name, data=data), name)
    if hasattr(source, "read"):
        return _load_file_object(source, name or getattr(source, "name", None) or "audio stream")
    if isinstance(source, str) and source == "-":
        import sys

        if sys.stdin is None or sys.stdin.isatty():  # nothing piped in: waiting would hang
            raise ValueError("standard input is a terminal, not audio; pipe a file in, e.g. "
                             "cat speech.wav | gesturegen synth - -o speech.json")
        return _load_file_object(sys.stdin.buffer, name or "standard input")
    path = os.fspath(source)
    name = name or path
    _check_path(path)
    if not os.path.isfile(path):  # a FIFO or device: opened once, by ffmpeg, never re-read
        return validate_wave(_ffmpeg_decode(path, name), name)
    got = _read_soundfile(path, name)
    return _to_mono_16k(*got, name) if got else validate_wave(_ffmpeg_decode(path, name), name)


def _load_file_object(f, name: str) -> np.ndarray:
    if isinstance(f, io.TextIOBase):
        raise ValueError(f"{name}: opened in text mode; open audio in binary mode ('rb')")
    if not isinstance(f, io.IOBase) and not hasattr(f, "fileno"):
        data = f.read()
        if isinstance(data, str):
            raise ValueError(f"{name}: gives text; give audio as bytes or a binary file")
        return load_audio(data, name)
    seekable = getattr(f, "seekable", lambda: False)()
    if seekable:
        start = f.tell()
        got = _read_soundfile(f, name)
        if got:
            return _to_mono_16k(*got, name)
        f.seek(start)
    try:
        fd = f.fileno()
    except (OSError, AttributeError, io.UnsupportedOperation):
        fd = None
    if fd is None:  # an in-memory stream: its bytes
        return load_audio(f.read(), name)
    if seekable:
        os.lseek(fd, f.tell(), os.SEEK_SET)  # ffmpeg reads the descriptor, not Python's buffer
    return validate_wave(_ffmpeg_decode(fd, name), name)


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
