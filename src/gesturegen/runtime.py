"""Bundle loading and checks, onnxruntime sessions, reading audio, windowed synthesize."""

from __future__ import annotations

import sys
from functools import lru_cache
from pathlib import Path

import numpy as np

from gesturegen import audio, flow, lips, skeleton, templates
from gesturegen.audio import read_wave
from gesturegen.config import (CONFIG_FILE, DECODER_FILE, ENCODER_FILE, GENERATOR_FILE,
                               TEMPLATES_FILE, ModelConfig, check_hashes)
from gesturegen.frontend import dither_digital_silence, frame_rms, pad_or_trim, silent_frames
# Re-exported: callers have always found the resolver here.
from gesturegen.registry import (bundled_models, find_models,  # noqa: F401
                                 model_search_path, resolve_model_dir)
from gesturegen.sessions import cached_sha256, get_session
from gesturegen.windows import crossfade_into, plan_windows  # re-exported: part of the API
from gesturegen.windows import long_pauses

DEFAULT_MODEL = "default"
EDGE_FRAMES = 9  # frames of mirrored audio run past each end of the input, then cut (0.6 s)
PAUSE_FADE = 8  # frames (0.53 s) over which a take moves into and out of such a pause
PAUSE_MARGIN = 3  # frames (0.2 s) at each end of a pause left to the speech around it
CONVERT_FRAMES = 4096  # frames converted to pixels at a time (about 9 MB of temporaries)

__all__ = ["Model", "load_model", "bundled_models", "find_models", "model_search_path", "plan_windows", "crossfade_into"]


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
        return cached_sha256(str(path), path.stat().st_mtime_ns)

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
        """Template options -> (vector (dim,) or None, meta); see templates.resolve."""
        return templates.resolve(self.config, self.name, self.templates, self.encode_template,
                                 seed=seed, template=template, template_index=template_index,
                                 template_mix=template_mix, template_from=template_from)

    # -- generation ------------------------------------------------------------------------

    def _run(self, wave: np.ndarray, frames: int, vector) -> np.ndarray:
        """One window: wave -> (frames, 2, 121) normalized poses."""
        cfg = self.config
        need = max(frames, cfg.window.min_frames)
        usable = need * cfg.sample_rate // int(cfg.fps)  # reference crop: int(F * sr / fps)
        # short input is padded with silence (the first `frames` are kept)
        feeds = {"mel": audio.mel_spectrogram(pad_or_trim(wave, usable))[None],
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

    def generate(self, wave: np.ndarray, vector, progress: bool = False,
                 silent: np.ndarray | None = None) -> np.ndarray:
        """Whole wave -> (F, 2, 121) normalized poses, windowed and cross-faded if long;
        `silent`: its frames' silence (_silent_frames), when the caller has it."""
        cfg = self.config
        total = audio.num_frames(len(wave), cfg.sample_rate, int(cfg.fps))
        fps, sr = int(cfg.fps), cfg.sample_rate
        align = fps // np.gcd(sr, fps)  # frames per whole number of samples (3 at 16 kHz/15)
        windows = plan_windows(total, int(round(cfg.window.seconds * fps)),
                               int(round(cfg.window.overlap * fps)), align)
        if len(windows) == 1:
            out = self._run_window(wave, 0, total, vector)
        else:
            out = self._run_windows(wave, windows, vector, progress)
        self._render_pauses(wave, out, vector, silent)
        return out

    def _run_windows(self, wave: np.ndarray, windows: list, vector, progress: bool) -> np.ndarray:
        """The windows' passes, each cross-faded into the one before."""
        total = windows[-1][1]
        out = np.empty((total, 2, self.config.num_landmarks), dtype=np.float32)
        bar = None
        if progress:
            from tqdm import tqdm  # lazily: only a shown progress bar needs it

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

    def _silent_frames(self, wave: np.ndarray, frames: int) -> np.ndarray:
        """(frames,) bool: which output frames the audio leaves silent (frontend.silent_frames)."""
        silent = np.zeros(frames, dtype=bool)
        rms = frame_rms(wave, frames, int(self.config.fps), self.config.sample_rate)
        silent[:len(rms)] = silent_frames(rms)
        return silent

    def _render_pauses(self, wave: np.ndarray, out: np.ndarray, vector, silent=None) -> None:
        """Render each pause of `window.pause_seconds` or more as silence on its own, faded in
        and out of the take over PAUSE_FADE frames, in place (0 s: never, the default).

        Models learn from short clips (4.27 s) whose pauses are under a second and whose
        quiet clips are silent throughout; in a window with speech around it, the middle of a
        pause of seconds slowly opens the mouth (docs/results.md (m)). A pass over silence
        alone is a quiet clip's input, which gives a shut mouth and a calm body. The pass
        hears the runtime's digital silence (its dither), not the pause's own audio: after
        the audio encoder's instance norms a noise's level is gone and only its kind is left,
        and a telephone line's noise alone opened the mouth where the quiet clips' room tone
        does not. The speech passes keep PAUSE_MARGIN frames at each end, where a mouth
        closes after speech and opens before it."""
        cfg = self.config
        if not cfg.window.pause_seconds > 0:
            return
        fps, sr = int(cfg.fps), cfg.sample_rate
        if silent is None:
            silent = self._silent_frames(wave, len(out))
        for a, b in long_pauses(silent, int(round(cfg.window.pause_seconds * fps)), PAUSE_MARGIN):
            fade_in = 0 if a == 0 else PAUSE_FADE
            fade_out = 0 if b == len(out) else PAUSE_FADE
            if b - a < fade_in + fade_out + 1:
                continue
            after = out[b - fade_out:b].copy()  # the take as it was, to fade back into
            silence = dither_digital_silence(np.zeros((b - a) * sr // fps + 1, np.float32),
                                             in_place=True)
            crossfade_into(out, self._run_window(silence, 0, b - a, vector), a, a + fade_in)
            if fade_out:
                crossfade_into(out, after, b - fade_out, b)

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
        # in place where the wave is ours, not the caller's array
        wave = dither_digital_silence(wave, in_place=not (
            isinstance(audio_or_path, np.ndarray) and np.shares_memory(wave, audio_or_path)))
        if self.flow is None and temperature is not None:
            raise templates.TemplateError(f"model {self.name!r} is not a flow; it takes no "
                                          f"temperature")
        # which frames are silent, once: the pause pass and the lips both ask (1.2 s an hour)
        window = self.config.window
        silent = (self._silent_frames(wave, audio.num_frames(len(wave), self.config.sample_rate,
                                                             int(self.config.fps)))
                  if window.shut_lips or (self.flow is None and window.pause_seconds > 0)
                  else None)
        if self.flow is not None:
            poses, tmeta = self.flow.generate(wave, seed, temperature, window.min_frames)
        else:
            poses = self.generate(wave, vector, progress=progress, silent=silent)
        duration = round(len(wave) / audio.SAMPLE_RATE, 4)
        del wave  # an hour of audio is 230 MB: free it before the keypoints are made
        canvas = tuple(size) if size is not None else self.config.canvas
        keypoints = np.empty((len(poses), 137, 3), dtype=np.float32)
        for s in range(0, len(poses), CONVERT_FRAMES):  # chunks bound the temporaries
            keypoints[s:s + CONVERT_FRAMES] = skeleton.model_space_to_keypoints(
                poses[s:s + CONVERT_FRAMES], self.config, canvas)
        if window.shut_lips:
            lips.shut_lips(keypoints, lips.closure(silent))
        meta = {
            "fps": float(self.config.fps),
            "canvas": {"width": int(canvas[0]), "height": int(canvas[1])},
            "audio": {"file": file_name, "duration": duration,
                      "sample_rate": audio.SAMPLE_RATE},
            "model": {"name": self.name, "sha256": self.sha256},
            "template": tmeta,
        }
        return keypoints, meta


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
