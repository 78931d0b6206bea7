"""Flow bundles (MoGlow): autoregressive sampling in numpy around a one-step ONNX graph.

A flow bundle's generator.onnx is one sampling step, (z (1, 242), cond (1, C), h, c) ->
(pose (1, 242), h_out, c_out), with the LSTM states of every coupling explicit and the 1x1
convolutions' inverses folded in; flow_features.onnx maps (mel, num_frames) to the audio
features (1, F, A). The condition of frame t is the previous `pose_context` poses (oldest
first) followed by the audio features of frames t - audio_past .. t + audio_future, zeros
outside the sequence (zero is the mean pose). model.json's `flow` holds these sizes.
"""

from __future__ import annotations

import numpy as np

from gesturegen import audio
from gesturegen.config import FLOW_FEATURES_FILE
from gesturegen.frontend import pad_or_trim

FEATURES_FILE = FLOW_FEATURES_FILE  # the name lives with the other bundle files
FLOW_KEYS = ("steps", "lstm_layers", "hidden", "pose_context", "audio_past", "audio_future",
             "audio_features", "pose_channels")


def latent_noise(seed, frames: int, channels: int, temperature: float) -> np.ndarray:
    """(frames, channels) float32 N(0, temperature^2) draws: the one place a seed becomes z."""
    rng = np.random.default_rng(0 if seed is None else int(seed))
    return (rng.standard_normal((frames, channels)) * float(temperature)).astype(np.float32)


def check_flow_config(flow: dict, source: str = "model.json") -> None:
    """ValueError naming the first missing or non-positive entry of model.json's `flow`."""
    for key in FLOW_KEYS:
        value = flow.get(key)
        if not isinstance(value, int) or value < (0 if key.startswith("audio_") else 1):
            raise ValueError(f"{source}: flow.{key} must be a non-negative integer, got "
                             f"{value!r}; re-export the bundle with `gesturegen export`")


class FlowSampler:
    """Runs a flow bundle's step graph frame by frame; states and history live in numpy."""

    def __init__(self, step_session, features_session, flow: dict):
        check_flow_config(flow)
        self.step, self.features, self.f = step_session, features_session, dict(flow)

    def sample_poses(self, mel: np.ndarray, frames: int, eps: np.ndarray) -> np.ndarray:
        """(1, 80, T) mel, F, latent noise (F, 242) -> (F, 2, 121) normalised poses."""
        f = self.f
        feats = self.features.run(["features"], {
            "mel": np.ascontiguousarray(mel, dtype=np.float32),
            "num_frames": np.array([frames], dtype=np.int64)})[0][0]
        feats = np.pad(feats, ((f["audio_past"], f["audio_future"]), (0, 0)))
        window = f["audio_past"] + 1 + f["audio_future"]
        ch, ctx = f["pose_channels"], f["pose_context"]
        poses = np.zeros((ctx + frames, ch), dtype=np.float32)  # starts at the mean pose
        shape = (f["steps"], f["lstm_layers"], 1, f["hidden"])
        h, c = np.zeros(shape, np.float32), np.zeros(shape, np.float32)
        for t in range(frames):
            cond = np.concatenate([poses[t:t + ctx].ravel(), feats[t:t + window].ravel()])
            x, h, c = self.step.run(["pose", "h_out", "c_out"], {
                "z": eps[t:t + 1], "cond": cond[None].astype(np.float32), "h": h, "c": c})
            poses[ctx + t] = x[0]
        return poses[ctx:].reshape(frames, 2, ch // 2)

    def generate(self, wave: np.ndarray, seed=None, temperature=None, min_frames: int = 64,
                 sample_rate: int = audio.SAMPLE_RATE, fps: int = audio.FPS):
        """A whole wave -> ((F, 2, 121) normalised poses, meta): one pass, no windows."""
        temperature = float(self.f.get("temperature", 1.0) if temperature is None
                            else temperature)
        if not temperature >= 0:
            raise ValueError(f"temperature must be 0 or more, got {temperature}")
        frames = audio.num_frames(len(wave), sample_rate, fps)
        need = max(frames, min_frames)  # short audio: padded with silence, as the runtime does
        usable = need * sample_rate // fps
        mel = audio.mel_spectrogram(pad_or_trim(wave, usable))[None]
        seed = 0 if seed is None else int(seed)
        eps = latent_noise(seed, need, self.f["pose_channels"], temperature)
        poses = self.sample_poses(mel, need, eps)[:frames]
        return poses, {"mode": "flow", "seed": seed, "temperature": temperature}
