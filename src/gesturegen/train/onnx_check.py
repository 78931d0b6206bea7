"""ONNX helpers shared by export, quantize and flow_export: the exporter calls, sessions,
example feeds and the torch-vs-onnxruntime parity checks (one module, so none imports another
exporter module back)."""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn

from gesturegen import audio
from gesturegen.config import DECODER_FILE, ENCODER_FILE
from gesturegen.sessions import open_session, session_options

OPSET = 18
# Max abs difference of normalized poses, fp32 onnxruntime vs torch, per unit of the largest
# pose value (at least 1): float32 rounding through the network grows with its outputs, and a
# fixed bound refused sound exports of trained models whose poses reach a few units.
PARITY_TOL = 1e-4
PARITY_SECONDS = (4.3, 9.71, 24.0)  # s of random audio; 9.71 s is not a multiple of 160 samples
EXPORT_FRAMES = 64  # frames of the example input the graph is traced with
def example_mel(frames: int = EXPORT_FRAMES, seed: int = 0) -> torch.Tensor:
    n = frames * audio.SAMPLE_RATE // audio.FPS
    wave = np.random.default_rng(seed).standard_normal(n).astype(np.float32) * 0.1
    return torch.from_numpy(audio.mel_spectrogram(wave))[None]


@contextlib.contextmanager
def quiet():
    """Silence the exporter's and quantizer's warnings and progress lines for one call."""
    loggers = [logging.getLogger(), logging.getLogger("torch")]
    levels = [lg.level for lg in loggers]
    try:
        with warnings.catch_warnings(), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            for lg in loggers:
                lg.setLevel(logging.ERROR)
            yield
    finally:
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def onnx_export(module, args, path, input_names, output_names, dynamic_shapes) -> None:
    with quiet():
        torch.onnx.export(module, args, str(path), dynamo=True, opset_version=OPSET,
                          external_data=False, input_names=input_names,
                          output_names=output_names, dynamic_shapes=dynamic_shapes,
                          verbose=False)
    strip_metadata(path)


def strip_metadata(path) -> None:
    """Drop the exporter's per-node debug metadata (FX node text, stack traces): it is most
    of a small model's file and means nothing at inference."""
    import onnx  # lazily: the onnx package loads only when a graph is written

    model = onnx.load(str(path))
    for node in model.graph.node:
        del node.metadata_props[:]
        node.doc_string = ""
    onnx.save(model, str(path))


def onnx_export_traced(module, args, path, input_names, output_names, dynamic_axes) -> None:
    """The TorchScript exporter: it maps nn.LSTM to ONNX's LSTM over a dynamic length."""
    with quiet():
        torch.onnx.export(module, args, str(path), dynamo=False, opset_version=OPSET,
                          input_names=input_names, output_names=output_names,
                          dynamic_axes=dynamic_axes)
    strip_metadata(path)


def generator_feeds(wave: np.ndarray, dim: int, rng) -> dict:
    """onnxruntime inputs for a wave, cropped to whole frames as the runtime does."""
    frames = audio.num_frames(len(wave))
    feeds = {"mel": audio.mel_spectrogram(wave[:frames * audio.SAMPLE_RATE // audio.FPS])[None],
             "num_frames": np.array([frames], dtype=np.int64)}
    if dim:
        feeds["template"] = rng.standard_normal((1, dim)).astype(np.float32)
    return feeds


def random_feeds(seconds: float, dim: int, seed: int) -> dict:
    """Feeds of white noise `seconds` long (parity checks)."""
    rng = np.random.default_rng(seed)
    wave = (rng.standard_normal(int(round(seconds * audio.SAMPLE_RATE))) * 0.1).astype(np.float32)
    return generator_feeds(wave, dim, rng)


def session(path):
    """A plain CPU onnxruntime session of a graph being checked."""
    return open_session(path, session_options(None))


def parity(generator: nn.Module, onnx_path, seconds=PARITY_SECONDS, seed=0) -> dict:
    """Run torch and onnxruntime on random audio of each length; max abs diff per length."""
    sess = session(onnx_path)
    dim = int(getattr(generator, "template_dim", 0))
    out = {"seconds": list(seconds), "max_abs_diff": [], "max_abs_ref": [], "frames": []}
    for i, s in enumerate(seconds):
        feeds = random_feeds(s, dim, seed + i)
        got = sess.run(["poses"], feeds)[0]
        with torch.no_grad():
            tpl = torch.from_numpy(feeds["template"]) if dim else None
            ref = generator(torch.from_numpy(feeds["mel"]), int(feeds["num_frames"][0]), tpl)
        ref = ref.numpy()
        if got.shape != ref.shape or got.shape[1] != int(feeds["num_frames"][0]):
            raise RuntimeError(f"{onnx_path}: onnxruntime gives shape {got.shape}, torch "
                               f"{ref.shape} for {s} s of audio")
        out["max_abs_diff"].append(float(np.abs(got - ref).max()))
        out["max_abs_ref"].append(float(np.abs(ref).max()))
        out["frames"].append(int(got.shape[1]))
    return out


def parity_limit(report: dict) -> float:
    """The largest max abs difference `parity`'s report may show: PARITY_TOL per unit of the
    largest reference pose value, and never less than PARITY_TOL."""
    return PARITY_TOL * max([1.0, *report.get("max_abs_ref", [])])


def vae_parity(vae: nn.Module, folder, seed=0, encoder_file: str = ENCODER_FILE) -> float:
    """Max abs difference of encoder mu (and decoder poses when exported), ORT vs torch."""
    rng = np.random.default_rng(seed)
    poses = rng.standard_normal((3, EXPORT_FRAMES, 2, 121)).astype(np.float32)
    mu = session(Path(folder) / encoder_file).run(["mu"], {"poses": poses})[0]
    with torch.no_grad():
        worst = float(np.abs(mu - vae.encoder(torch.from_numpy(poses))[0].numpy()).max())
        if encoder_file == ENCODER_FILE and (Path(folder) / DECODER_FILE).is_file():
            code = rng.standard_normal((3, vae.code_dim)).astype(np.float32)
            got = session(Path(folder) / DECODER_FILE).run(["poses"], {"code": code})[0]
            ref = vae.decoder(torch.from_numpy(code)).numpy()
            worst = max(worst, float(np.abs(got - ref).max()))
    return worst


