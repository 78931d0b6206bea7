"""Reading speech: files, bytes, streams and arrays to validated 16 kHz mono float32 waves
(libsndfile, else the bundled ffmpeg; long files streamed), resampled and downmixed."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import tempfile
import threading
from functools import lru_cache

import numpy as np

# The front end's facts live in gesturegen.frontend; re-exported here, where callers and the
# documented API (gesturegen.audio.mel_spectrogram) have always found them.
from gesturegen.frontend import (CLIP_FRAMES, CLIP_SAMPLES, F_MAX, F_MIN, FPS,  # noqa: F401
                                 HOP_LENGTH, MIN_SAMPLES, N_FFT, N_MELS, SAMPLE_RATE, WIN_LENGTH,
                                 mel_filterbank, mel_spectrogram, num_frames)

FFMPEG_BLOCK = 1 << 16  # bytes read from ffmpeg at a time (1 s of 16 kHz float32)
# Suffixes a folder walk takes as audio (batch, `dataset synth --audio DIR`); anything else
# ffmpeg decodes is taken when named.
AUDIO_SUFFIXES = (".wav", ".flac", ".ogg", ".oga", ".mp3", ".aiff", ".aif", ".opus")
STREAM_SECONDS = 600  # s; longer files are read block-wise so a 1 h file stays in memory once
BLOCK_SECONDS = 30  # s of source audio per block when streaming
MAX_AMPLITUDE = 1e3  # |sample| above this is not speech and overflows the float32 mel
MAX_SECONDS = 4 * 3600  # s; longer input is refused before decoding (4 h is 0.9 GB at 16 kHz)

__all__ = [
    "SAMPLE_RATE", "FPS", "N_FFT", "WIN_LENGTH", "HOP_LENGTH", "F_MIN", "F_MAX", "N_MELS",
    "CLIP_FRAMES", "CLIP_SAMPLES", "MIN_SAMPLES",
    "load_audio", "read_wave", "resample", "ffmpeg_exe", "validate_wave", "num_frames",
    "mel_spectrogram", "mel_filterbank",
]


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


@lru_cache(maxsize=1)
def ffmpeg_exe() -> str:
    """Path of the ffmpeg binary that imageio-ffmpeg ships (no system ffmpeg needed).

    Its shipped binary is taken where it is, as imageio-ffmpeg's own lookup would find it
    first, without the `ffmpeg -version` run that lookup starts with (15-20 ms of every cold
    MP4); $IMAGEIO_FFMPEG_EXE, or anything unusual, goes through imageio-ffmpeg itself."""
    try:
        import imageio_ffmpeg  # runtime dependency, only needed for what libsndfile cannot read
    except ImportError as e:
        raise RuntimeError("imageio-ffmpeg is not installed; pip install imageio-ffmpeg") from e
    try:
        from imageio_ffmpeg._definitions import FNAME_PER_PLATFORM, get_platform

        shipped = os.path.join(os.path.dirname(imageio_ffmpeg.__file__), "binaries",
                               FNAME_PER_PLATFORM[get_platform()])
        if not os.environ.get("IMAGEIO_FFMPEG_EXE") and os.access(shipped, os.X_OK):
            return shipped
    except (ImportError, KeyError, AttributeError):  # another layout: ask imageio-ffmpeg
        pass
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
        import soxr  # only where needed: 16 kHz input (the common case) never pays its import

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


def _read_streaming(path: str) -> np.ndarray:
    """Long files: downmix and resample block by block into one float32 16 kHz array."""
    import soundfile as sf  # lazily, as _read_soundfile
    import soxr

    with sf.SoundFile(path) as f:
        sr, total = f.samplerate, f.frames
        out = np.empty(total * SAMPLE_RATE // sr + 64, dtype=np.float32)
        resampler = (soxr.ResampleStream(sr, SAMPLE_RATE, 1, dtype="float32",
                                         quality="HQ") if sr != SAMPLE_RATE else None)
        n = 0
        block = BLOCK_SECONDS * sr
        while True:
            data = f.read(block, dtype="float32", always_2d=True)
            last = len(data) < block
            mono = data.mean(axis=1, dtype=np.float32) if data.shape[1] > 1 else data[:, 0]
            if resampler is not None:
                mono = resampler.resample_chunk(mono, last=last)
            if n + len(mono) > len(out):
                out = np.concatenate([out, np.empty(len(mono), np.float32)])
            out[n:n + len(mono)] = mono
            n += len(mono)
            if last:
                break
    return validate_wave(out[:n], path)


def _fit_length(wave: np.ndarray, frames: int, rate: int) -> np.ndarray:
    """Trim (or pad by a few samples) a resampled wave so it has the pose frames of its
    source, floor(frames * fps / rate); resampling rounds the length and can add one."""
    if not rate or rate == SAMPLE_RATE:
        return wave
    k = frames * FPS // rate
    lo = -(-k * SAMPLE_RATE // FPS)  # fewest samples giving k frames
    hi = -(-(k + 1) * SAMPLE_RATE // FPS) - 1  # most samples giving k frames
    if len(wave) > hi:
        return wave[:hi]
    return np.pad(wave, (0, lo - len(wave))) if len(wave) < lo else wave


def read_wave(audio_or_path, sample_rate: int | None = None) -> tuple[np.ndarray, str | None]:
    """Audio -> (validated float32 16 kHz mono wave, file name or None).

    A path (any audio or video; "-" is standard input), the file's bytes, a binary file
    object, or a mono array at `sample_rate` Hz [default: 16000].
    """
    if isinstance(audio_or_path, np.ndarray) or isinstance(audio_or_path, (list, tuple)):
        if sample_rate is None:
            wave = validate_wave(audio_or_path, "audio")
        else:
            wave = resample(audio_or_path, sample_rate, "audio")
        return _check_amplitude(wave, "audio"), None
    if sample_rate is not None:
        raise ValueError(f"sample_rate={sample_rate} is for arrays; a file gives its own rate, "
                         f"so leave sample_rate out")
    if isinstance(audio_or_path, (bytes, bytearray, memoryview)) or hasattr(audio_or_path, "read"):
        name = getattr(audio_or_path, "name", None)
        name = os.path.basename(name) if isinstance(name, str) else None
        return _check_amplitude(load_audio(audio_or_path), name or "audio"), name
    if not isinstance(audio_or_path, (str, os.PathLike)):
        raise ValueError(f"audio must be a path, bytes, a binary file object or a 1-D array, "
                         f"got {type(audio_or_path).__name__}")
    path = os.fspath(audio_or_path)
    if path == "-":
        return _check_amplitude(load_audio(path), "standard input"), None
    seconds, frames, rate = 0, 0, 0
    if os.path.isfile(path):  # never probe a FIFO: it can be read only once
        try:
            import soundfile as sf  # lazily, as _read_soundfile

            info = sf.info(path)
            seconds, frames, rate = info.duration, info.frames, info.samplerate
        except Exception:  # not for libsndfile: load_audio decodes it with ffmpeg, streamed
            seconds, frames, rate = 0, 0, 0
    if rate:
        check_duration(frames, rate, path)  # before decoding a day of audio
    wave = _read_streaming(path) if seconds > STREAM_SECONDS else load_audio(path)
    return _check_amplitude(_fit_length(wave, frames, rate), path), os.path.basename(path)


def _check_amplitude(wave: np.ndarray, name: str) -> np.ndarray:
    peak = float(np.max(np.abs(wave)))
    if peak > MAX_AMPLITUDE:
        raise ValueError(f"{name}: audio peaks at {peak:.3g}, far outside the [-1, 1] of "
                         f"speech audio (limit {MAX_AMPLITUDE:g}); normalise the file")
    return wave
