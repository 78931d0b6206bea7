"""Bundle loading and checks, onnxruntime sessions, reading audio, windowed synthesize."""

from __future__ import annotations

import os
import sys
from functools import lru_cache
from pathlib import Path

import numpy as np

from gesturegen import audio, flow, skeleton, templates
from gesturegen.config import (CONFIG_FILE, DECODER_FILE, ENCODER_FILE, GENERATOR_FILE,
                               TEMPLATES_FILE, ModelConfig, check_hashes, file_sha256)
# Re-exported: callers have always found the resolver here.
from gesturegen.registry import (bundled_models, find_models,  # noqa: F401
                                 model_search_path, resolve_model_dir)
from gesturegen.sessions import usable_optimized
from gesturegen.windows import crossfade_into, plan_windows  # re-exported: part of the API

DEFAULT_MODEL = "default"
STREAM_SECONDS = 600  # s; longer files are read block-wise so a 1 h file stays in memory once
BLOCK_SECONDS = 30  # s of source audio per block when streaming
EXAMPLE_CLIP_STD = 8.0  # normalized example poses are clipped to +-8 std
MAX_AMPLITUDE = 1e3  # |sample| above this is not speech and overflows the float32 mel
EDGE_FRAMES = 9  # frames of mirrored audio run past each end of the input, then cut (0.6 s)
CONVERT_FRAMES = 4096  # frames converted to pixels at a time (about 9 MB of temporaries)

__all__ = ["Model", "load_model", "bundled_models", "find_models", "model_search_path", "plan_windows", "crossfade_into"]


def session_options(threads: int | None):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.intra_op_num_threads = int(threads) if threads else (os.cpu_count() or 1)
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    # Memory patterns are planned per input shape; windows of changing length then pile up
    # blocks (~120 MB more at 30 s paper size) for no measurable speed-up.
    opts.enable_mem_pattern = False
    opts.log_severity_level = 3  # errors only: the graph warnings mean nothing to a user
    return opts


@lru_cache(maxsize=16)
def _session(path: str, mtime_ns: int, threads: int | None):
    import onnxruntime as ort

    opts = session_options(threads)
    opt = usable_optimized(path, lambda: _file_sha256(path, mtime_ns))
    if opt is not None:  # optimised at export for this CPU: skip re-optimising every start
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
        try:
            return ort.InferenceSession(str(opt), opts, providers=["CPUExecutionProvider"])
        except Exception:  # a damaged optimised file: the plain graph below still works
            opts = session_options(threads)
    try:
        return ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own exception types
        raise RuntimeError(f"{path}: onnxruntime cannot load this model ({e}); the bundle may "
                           f"be damaged or need a newer onnxruntime") from e


def get_session(path: Path, threads: int | None = None):
    """One cached onnxruntime session per (file, version on disk, thread count)."""
    return _session(str(path), path.stat().st_mtime_ns, threads)


@lru_cache(maxsize=8)
def _file_sha256(path: str, mtime_ns: int) -> str:
    return file_sha256(path)


def _read_streaming(path: str) -> np.ndarray:
    """Long files: downmix and resample block by block into one float32 16 kHz array."""
    import soundfile as sf
    import soxr

    with sf.SoundFile(path) as f:
        sr, total = f.samplerate, f.frames
        out = np.empty(total * audio.SAMPLE_RATE // sr + 64, dtype=np.float32)
        resampler = (soxr.ResampleStream(sr, audio.SAMPLE_RATE, 1, dtype="float32",
                                         quality="HQ") if sr != audio.SAMPLE_RATE else None)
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
    return audio.validate_wave(out[:n], path)


def _fit_length(wave: np.ndarray, frames: int, rate: int) -> np.ndarray:
    """Trim (or pad by a few samples) a resampled wave so it has the pose frames of its
    source, floor(frames * fps / rate); resampling rounds the length and can add one."""
    if not rate or rate == audio.SAMPLE_RATE:
        return wave
    k = frames * audio.FPS // rate
    lo = -(-k * audio.SAMPLE_RATE // audio.FPS)  # fewest samples giving k frames
    hi = -(-(k + 1) * audio.SAMPLE_RATE // audio.FPS) - 1  # most samples giving k frames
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
            wave = audio.validate_wave(audio_or_path, "audio")
        else:
            wave = audio.resample(audio_or_path, sample_rate, "audio")
        return _check_amplitude(wave, "audio"), None
    if sample_rate is not None:
        raise ValueError(f"sample_rate={sample_rate} is for arrays; a file gives its own rate, "
                         f"so leave sample_rate out")
    if isinstance(audio_or_path, (bytes, bytearray, memoryview)) or hasattr(audio_or_path, "read"):
        name = getattr(audio_or_path, "name", None)
        name = os.path.basename(name) if isinstance(name, str) else None
        return _check_amplitude(audio.load_audio(audio_or_path), name or "audio"), name
    if not isinstance(audio_or_path, (str, os.PathLike)):
        raise ValueError(f"audio must be a path, bytes, a binary file object or a 1-D array, "
                         f"got {type(audio_or_path).__name__}")
    path = os.fspath(audio_or_path)
    if path == "-":
        return _check_amplitude(audio.load_audio(path), "standard input"), None
    seconds, frames, rate = 0, 0, 0
    if os.path.isfile(path):  # never probe a FIFO: it can be read only once
        try:
            import soundfile as sf

            info = sf.info(path)
            seconds, frames, rate = info.duration, info.frames, info.samplerate
        except Exception:  # not for libsndfile: load_audio decodes it with ffmpeg, streamed
            seconds, frames, rate = 0, 0, 0
    if rate:
        audio.check_duration(frames, rate, path)  # before decoding a day of audio
    wave = _read_streaming(path) if seconds > STREAM_SECONDS else audio.load_audio(path)
    return _check_amplitude(_fit_length(wave, frames, rate), path), os.path.basename(path)


def _check_amplitude(wave: np.ndarray, name: str) -> np.ndarray:
    peak = float(np.max(np.abs(wave)))
    if peak > MAX_AMPLITUDE:
        raise ValueError(f"{name}: audio peaks at {peak:.3g}, far outside the [-1, 1] of "
                         f"speech audio (limit {MAX_AMPLITUDE:g}); normalise the file")
    return wave


class Model:
    """A loaded bundle: generator (+ template VAE) sessions, config and templates."""

    def __init__(self, folder, threads: int | None = None):
        self.folder = Path(folder)
        self.threads = threads
        self.config = ModelConfig.load(self.folder / CONFIG_FILE)
        self._check_files()
        check_hashes(self.folder, self.config)
        self.templates = self._load_templates()
        self._generator = get_session(self.folder / GENERATOR_FILE, threads)
        self._inputs = {i.name: i.shape for i in self._generator.get_inputs()}
        self.flow = (flow.FlowSampler(self._generator, get_session(
            self.folder / flow.FEATURES_FILE, threads), self.config.flow)
            if self.config.model_kind == "flow" else None)  # an autoregressive flow bundle
        self._check_inputs()

    def _check_inputs(self) -> None:
        """The generator's inputs must be what model.json says it takes."""
        path, cfg = self.folder / GENERATOR_FILE, self.config
        missing = ({"z", "cond", "h", "c"} if self.flow else {"mel", "num_frames"}) \
            - set(self._inputs)
        if missing:
            raise ValueError(f"{path}: generator lacks inputs {sorted(missing)}; re-export it "
                             f"with `gesturegen export`")
        if self.flow:
            return  # a flow step takes no template
        takes = "template" in self._inputs
        if takes != (cfg.template_kind != "none"):
            raise ValueError(f"{path}: the generator {'takes' if takes else 'takes no'} "
                             f"template but {CONFIG_FILE} says template kind "
                             f"{cfg.template_kind!r}; the bundle is inconsistent: re-export it")
        dim = self._inputs["template"][-1] if takes else None
        if isinstance(dim, int) and dim != cfg.template_dim:
            raise ValueError(f"{path}: the generator takes {dim}-d templates but {CONFIG_FILE} "
                             f"says dim {cfg.template_dim}; re-export the bundle")

    def _check_files(self) -> None:
        need = [GENERATOR_FILE]
        if self.config.template_kind == "vae":
            need += [ENCODER_FILE, DECODER_FILE]
        if self.config.num_templates:
            need.append(TEMPLATES_FILE)
        if self.config.model_kind == "flow":
            need.append(flow.FEATURES_FILE)
        missing = [f for f in need if not (self.folder / f).is_file()]
        if missing:
            raise ValueError(f"{self.folder}: model bundle is missing {', '.join(missing)} "
                             f"(model.json says template kind {self.config.template_kind!r}); "
                             f"re-export the bundle")

    def _load_templates(self):
        path = self.folder / TEMPLATES_FILE
        if not path.is_file():
            return None
        try:
            rows = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError) as e:  # pickles, NPZs, empty or cut files
            raise ValueError(f"{path}: not a plain .npy array of templates ({e}); re-export "
                             f"the bundle") from e
        if not isinstance(rows, np.ndarray) or not np.issubdtype(rows.dtype, np.floating):
            getattr(rows, "close", lambda: None)()  # an NPZ holds its file open
            raise ValueError(f"{path}: not a .npy float array of templates; re-export the bundle")
        rows = rows.astype(np.float32)
        if rows.ndim != 2 or rows.shape[1] != self.config.template_dim:
            raise ValueError(f"{path}: templates must be (N, {self.config.template_dim}), "
                             f"got {rows.shape}")
        return rows

    @property
    def name(self) -> str:
        return self.config.name

    @property
    def sha256(self) -> str:
        path = self.folder / GENERATOR_FILE
        return _file_sha256(str(path), path.stat().st_mtime_ns)

    # -- templates -------------------------------------------------------------------------

    def encode_template(self, poses: np.ndarray) -> np.ndarray:
        """Normalized model-space clips (B, 64, 2, 121) -> encoder mu (B, dim)."""
        path = self.folder / ENCODER_FILE
        if not path.is_file():
            raise templates.TemplateError(f"model {self.name!r} has no template encoder "
                                          f"({ENCODER_FILE}); --template-from needs a VAE model")
        sess = get_session(path, self.threads)
        mu = sess.run(["mu"], {"poses": np.ascontiguousarray(poses, dtype=np.float32)})[0]
        return mu.reshape(len(poses), -1)

    def decode_template(self, code: np.ndarray) -> np.ndarray:
        """Template codes (B, dim) -> the VAE decoder's 64-frame clips (B, 64, 2, 121)."""
        sess = get_session(self.folder / DECODER_FILE, self.threads)
        return sess.run(["poses"], {"code": np.ascontiguousarray(code, dtype=np.float32)})[0]

    def resolve_template(self, seed=None, template=None, template_index=None,
                         template_mix=None, template_from=None) -> tuple:
        """The one place template options are resolved -> (vector (dim,) or None, meta)."""
        cfg = self.config
        given = [x is not None for x in (template, template_index, template_mix, template_from)]
        if sum(given) > 1 or (any(given) and seed is not None):
            raise templates.TemplateError("give at most one of seed, template, template_index, "
                                          "template_mix, template_from")
        if cfg.template_kind == "none":
            if any(given):
                raise templates.TemplateError(f"model {self.name!r} takes no template")
            return None, {"mode": "none"}
        if template is not None:
            vec = np.asarray(template, dtype=np.float32).reshape(-1)
            if vec.shape != (cfg.template_dim,):
                raise templates.TemplateError(f"template must have {cfg.template_dim} values, "
                                              f"got {vec.size}")
            meta = {"mode": "vector"}
        elif template_index is not None:
            vec, meta = templates.from_index(self.templates, template_index), {
                "mode": "index", "index": int(template_index)}
        elif template_mix is not None:
            pairs = (templates.parse_mix(template_mix) if isinstance(template_mix, str)
                     else list(template_mix))
            vec = templates.mix(self.templates, pairs)
            meta = {"mode": "mix", "mix": [[int(k), float(w)] for k, w in pairs]}
        elif template_from is not None:
            vec, meta = self._template_from(template_from)
        else:
            seed = 0 if seed is None else int(seed)
            # N(0, I), not templates.sample's fit to the learned templates: on the bundled
            # default that fit moves seed 0's hands off the canvas (see models/README.md).
            vec = templates.sample(seed, cfg.template_dim)
            meta = {"mode": "sample", "seed": seed}
        meta["vector"] = [round(float(v), 6) for v in vec]
        return vec, meta

    def _template_from(self, source) -> tuple:
        if self.config.template_kind != "vae":  # an encoder of a bp bundle maps elsewhere
            raise templates.TemplateError(
                f"model {self.name!r} has {self.config.template_kind} templates, which no "
                f"encoder maps examples into; --template-from needs a VAE model")
        if isinstance(source, (str, os.PathLike)):
            from gesturegen.writers import read_keypoints

            keypoints, _ = read_keypoints(source)
            name = os.path.basename(os.fspath(source))
        else:
            keypoints, name = np.asarray(source, dtype=np.float32), None
        if keypoints.ndim != 3 or keypoints.shape[1:] != (137, 3):
            raise ValueError(f"{name or 'example'}: keypoints must be (F, 137, 3), "
                             f"got {keypoints.shape}")
        if len(keypoints) < templates.CLIP_FRAMES:
            raise ValueError(
                f"{name or 'example'}: a template example needs at least "
                f"{templates.CLIP_FRAMES} frames, this clip has {len(keypoints)}")
        if not np.any(keypoints[:, skeleton.NECK, 2] > 0):
            raise ValueError(f"{name or 'example'}: no frame of this clip has a detected "
                             f"person (neck confidence 0 throughout); give a clip with one")
        poses = keypoints_to_model_space(keypoints, self.config)
        vec = templates.from_example(poses, self.encode_template)
        meta = {"mode": "example", "example": name, "example_frames": len(keypoints)}
        return vec, meta

    # -- generation ------------------------------------------------------------------------

    def _run(self, wave: np.ndarray, frames: int, vector) -> np.ndarray:
        """One window: wave -> (frames, 2, 121) normalized poses."""
        cfg = self.config
        need = max(frames, cfg.window.min_frames)
        usable = need * cfg.sample_rate // int(cfg.fps)  # reference crop: int(F * sr / fps)
        if len(wave) < usable:  # short input: pad with silence, keep the first `frames`
            wave = np.pad(wave, (0, usable - len(wave)))
        feeds = {"mel": audio.mel_spectrogram(wave[:usable])[None],
                 "num_frames": np.array([need], dtype=np.int64)}
        if "template" in self._inputs:
            feeds["template"] = np.asarray(vector, dtype=np.float32).reshape(1, -1)
        poses = self._generator.run(["poses"], feeds)[0][0, :frames]
        if not np.all(np.isfinite(poses)):  # a damaged model, or input out of range
            raise ValueError(f"{self.folder / GENERATOR_FILE}: the generator returned NaN or "
                             f"Inf poses for this audio; check the input and the bundle")
        return poses

    def _run_window(self, wave: np.ndarray, start: int, stop: int, vector) -> np.ndarray:
        """Frames [start, stop) from one pass over [start - EDGE_FRAMES, stop + EDGE_FRAMES),
        then cut: the UNet's zero padding disturbs a pass's outermost frames (the wrists
        moved 2-3x their median speed in the last 2-3), so those frames fall outside the
        window. Around a window is the input's own audio; past the input's ends, its mirror
        (keeping the speech or the silence it starts and ends with)."""
        cfg = self.config
        fps, sr = int(cfg.fps), cfg.sample_rate
        pad, frames = EDGE_FRAMES * sr // fps, stop - start
        a, b = start * sr // fps, stop * sr // fps
        if len(wave) <= pad or (EDGE_FRAMES * sr) % fps:  # too short to mirror: as it is
            return self._run(wave[a:], frames, vector)
        before = wave[a - pad:a] if a >= pad else np.concatenate([wave[pad - a:0:-1], wave[:a]])
        rest = len(wave) - b  # samples after the window
        after = wave[b:b + pad] if rest >= pad else np.concatenate(
            [wave[b:], wave[-2:-(pad - rest) - 2:-1]])
        seg = np.concatenate([before, wave[a:b], after])
        return self._run(seg, frames + 2 * EDGE_FRAMES, vector)[EDGE_FRAMES:EDGE_FRAMES + frames]

    def generate(self, wave: np.ndarray, vector, progress: bool = False) -> np.ndarray:
        """Whole wave -> (F, 2, 121) normalized poses, windowed and cross-faded if long."""
        cfg = self.config
        total = audio.num_frames(len(wave), cfg.sample_rate, int(cfg.fps))
        fps, sr = int(cfg.fps), cfg.sample_rate
        align = fps // np.gcd(sr, fps)  # frames per whole number of samples (3 at 16 kHz/15)
        windows = plan_windows(total, int(round(cfg.window.seconds * fps)),
                               int(round(cfg.window.overlap * fps)), align)
        if len(windows) == 1:
            return self._run_window(wave, 0, total, vector)
        out = np.empty((total, 2, cfg.num_landmarks), dtype=np.float32)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=len(windows), unit="window", file=sys.stderr, leave=False)
        prev_end = 0
        for start, stop in windows:
            chunk = self._run_window(wave, start, stop, vector)
            crossfade_into(out, chunk, start, prev_end)
            prev_end = stop
            if bar is not None:
                bar.update(1)
        if bar is not None:
            bar.close()
        return out

    def synthesize(self, audio_or_path, seed=None, template=None, template_index=None,
                   template_mix=None, template_from=None, size=None, progress=False,
                   sample_rate=None, temperature=None):
        """Speech -> (keypoints, meta): one gesture track, F = floor(seconds * fps) frames.

        audio_or_path: a path to any audio or video file ffmpeg decodes ("-" reads standard
            input), the file's bytes, a binary file object, or a mono array (see sample_rate).
        seed: draw the template from N(0, I) with this seed [default: 0 when no other
            template option is given].
        template: an int K = learned template K (as `template_index`); a sequence of
            `template_dim` numbers = that vector itself.
        template_index: learned template K (a row of templates.npy).
        template_mix: "K:W,K:W" or [(K, W), ...]: weighted mix of learned templates.
        template_from: a keypoint file or a (F >= 64, 137, 3) array to gesture like (the
            model's template encoder maps it into its template space; VAE models only).
        size: (width, height) canvas of the output [default: the model's canvas].
        progress: show a bar on stderr for audio longer than one window.
        sample_rate: the rate of an array given as audio, in Hz [default: 16000]; it is
            resampled to 16 kHz. Files carry their own rate.
        temperature: flow models only: the scale of the latent noise `seed` draws.

        Returns keypoints (F, 137, 3) float32 (x, y in pixels of the canvas, c = 1 for points
        the model makes, 0 with x = y = 0 for the rest) and meta {"fps", "canvas": {"width",
        "height"}, "audio": {"file", "duration", "sample_rate"}, "model": {"name", "sha256"},
        "template": {"mode", "vector", and "seed" | "index" | "mix" | "example"}}, which
        `gesturegen.save` and the writers store beside the frames.
        """
        if isinstance(template, (int, np.integer)) and not isinstance(template, bool):
            if template_index is not None:
                raise templates.TemplateError("give template=K or template_index=K, not both")
            template, template_index = None, int(template)
        # Options first: a bad template fails before an hour of audio is decoded.
        vector, tmeta = self.resolve_template(seed, template, template_index, template_mix,
                                              template_from)
        wave, file_name = read_wave(audio_or_path, sample_rate)
        if self.flow is not None:
            poses, tmeta = self.flow.generate(wave, seed, temperature,
                                              self.config.window.min_frames)
        elif temperature is not None:
            raise templates.TemplateError(f"model {self.name!r} is not a flow; it takes no "
                                          f"temperature")
        else:
            poses = self.generate(wave, vector, progress=progress)
        duration = round(len(wave) / audio.SAMPLE_RATE, 4)
        del wave  # an hour of audio is 230 MB: free it before the keypoints are made
        canvas = tuple(size) if size is not None else self.config.canvas
        keypoints = np.empty((len(poses), 137, 3), dtype=np.float32)
        for s in range(0, len(poses), CONVERT_FRAMES):  # chunks bound the temporaries
            keypoints[s:s + CONVERT_FRAMES] = model_space_to_keypoints(
                poses[s:s + CONVERT_FRAMES], self.config, canvas)
        meta = {
            "fps": float(self.config.fps),
            "canvas": {"width": int(canvas[0]), "height": int(canvas[1])},
            "audio": {"file": file_name, "duration": duration,
                      "sample_rate": audio.SAMPLE_RATE},
            "model": {"name": self.name, "sha256": self.sha256},
            "template": tmeta,
        }
        return keypoints, meta


def model_space_to_keypoints(poses: np.ndarray, cfg: ModelConfig, canvas=None) -> np.ndarray:
    """(F, 2, 121) normalized -> (F, 137, 3) pixels: denormalize, to global, scale, place neck.

    A canvas other than the model's scales the figure uniformly and keeps it centred."""
    rel = skeleton.denormalize(poses, cfg.mean, cfg.std)
    if cfg.hierarchical:
        rel = skeleton.to_global(rel)
    rel = rel * np.float32(cfg.scale_factor)
    anchor = np.asarray(cfg.anchor, dtype=np.float32)
    if canvas is not None and tuple(canvas) != tuple(cfg.canvas):
        k = min(canvas[0] / cfg.canvas[0], canvas[1] / cfg.canvas[1])
        centre_old = np.asarray(cfg.canvas, np.float32) / 2
        anchor = np.asarray(canvas, np.float32) / 2 + (anchor - centre_old) * k
        rel = rel * np.float32(k)
    pose = skeleton.to_absolute(rel.astype(np.float32), anchor)
    return skeleton.frames_major(pose).astype(np.float32, copy=False)


def _shoulder_width(xy: np.ndarray) -> np.ndarray:
    """Neck-relative global (..., 2, 121) -> shoulder distance (121 indices 1 and 4)."""
    return np.linalg.norm(xy[..., :, 1] - xy[..., :, 4], axis=-1)


def keypoints_to_model_space(keypoints: np.ndarray, cfg: ModelConfig) -> np.ndarray:
    """(F, 137, 3) pixels of anyone -> (F, 2, 121) normalized model space for the encoder.

    The clip is rescaled so its median shoulder width matches the model's mean pose (so a clip
    of any size and framing works). Points with c = 0 (and a part whose root is missing) are
    set to 0, the mean, as the encoder has no notion of missing points; values are clipped
    to +-8 std so one wrong detection cannot dominate.
    """
    pose = skeleton.channels_first(np.asarray(keypoints, dtype=np.float32))
    rel, _ = skeleton.to_relative(pose)
    conf = rel[:, 2, :] > 0
    neck_ok = pose[:, 2, skeleton.NECK] > 0
    conf &= neck_ok[:, None]
    xy = rel[:, :2, :]
    width = _shoulder_width(xy)[conf[:, 1] & conf[:, 4]]
    mean_global = cfg.mean_2x121
    if cfg.hierarchical:
        mean_global = skeleton.to_global(mean_global)
    target = float(_shoulder_width(mean_global))
    if width.size and np.median(width) > 1e-3:
        xy = xy * np.float32(target / np.median(width))
    else:  # no shoulders seen: assume the clip is in the model's own output scale
        xy = xy / np.float32(cfg.scale_factor)
    if cfg.hierarchical:
        xy = skeleton.to_hierarchical(xy)
        conf[:, skeleton.FACE_121] &= conf[:, [skeleton.HEAD_ROOT]]
        conf[:, skeleton.HAND_LEFT_121] &= conf[:, [skeleton.HAND_ROOT_LEFT]]
        conf[:, skeleton.HAND_RIGHT_121] &= conf[:, [skeleton.HAND_ROOT_RIGHT]]
    norm = skeleton.normalize(xy, cfg.mean, cfg.std)
    norm[~np.repeat(conf[:, None, :], 2, axis=1)] = 0.0
    # A wrong detection can sit hundreds of std away; keep it from dominating the template.
    return np.clip(norm, -EXAMPLE_CLIP_STD, EXAMPLE_CLIP_STD)


@lru_cache(maxsize=4)
def _cached_model(folder: str, mtime_ns: int, threads):
    return Model(folder, threads)


def load_model(name_or_dir=DEFAULT_MODEL, threads: int | None = None) -> Model:
    """A bundled model by name ('default') or a bundle folder; cached per folder and threads."""
    folder = resolve_model_dir(name_or_dir)
    cfg_path = folder / CONFIG_FILE
    if not cfg_path.is_file():
        raise ValueError(f"{folder}: not a model bundle (no {CONFIG_FILE}); make one with "
                         f"`gesturegen export RUN -o {folder}`")
    return _cached_model(str(folder), cfg_path.stat().st_mtime_ns, threads)
