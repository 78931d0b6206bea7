"""Quantized generators: int8 static QDQ or bf16 weights, measured against fp32 in pixels."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from gesturegen import audio
from gesturegen.config import ModelConfig
from gesturegen.skeleton import model_space_to_keypoints
from gesturegen.train.onnx_check import (PARITY_SECONDS, generator_feeds, quiet, random_feeds,
                                         session)

CALIBRATION_CLIPS = 16  # clips of 4.3 s calibrate int8 activation ranges
# Leading Conv2d layers kept fp32: on 24 s of held-out real speech (paper size, 720p) int8
# of every Conv but the first was 0.91 px mean off fp32, of the Conv2d layers but the first
# 0.86 px, but the first two 0.76 px, for about a tenth of the work.
FP32_CONV2D = 2
# Activation ranges clip the top 0.001 % of values: 0.66 px mean on the same clips, 0.76 px
# with min/max ranges.
CALIB_PERCENTILE = 99.999
QUANT_MAX_PX = 1.0  # mean keypoint difference at 720p a quantized export may have

log = logging.getLogger("gesturegen.export")


def pixel_difference(cfg: ModelConfig, onnx_a, onnx_b, seconds=PARITY_SECONDS, seed=0) -> dict:
    """Mean and max keypoint distance (px at the model's canvas, 720p) between two graphs."""
    sa, sb = session(onnx_a), session(onnx_b)
    dim = cfg.template_dim if cfg.template_kind != "none" else 0
    dists = []
    for i, s in enumerate(seconds):
        feeds = random_feeds(s, dim, seed + 100 + i)
        ka = model_space_to_keypoints(sa.run(["poses"], feeds)[0][0], cfg)
        kb = model_space_to_keypoints(sb.run(["poses"], feeds)[0][0], cfg)
        dists.append(np.linalg.norm(ka[..., :2] - kb[..., :2], axis=-1).ravel())
    d = np.concatenate(dists)
    return {"mean_px": float(d.mean()), "max_px": float(d.max()), "p99_px": float(
        np.percentile(d, 99))}


def _speechlike_feeds(cfg: ModelConfig, count: int = 8, seed: int = 1234):
    """Calibration inputs: noise with a 2-6 Hz syllable-like envelope, one clip (4.3 s) each."""
    rng = np.random.default_rng(seed)
    t = np.arange(audio.CLIP_SAMPLES) / audio.SAMPLE_RATE
    dim = cfg.template_dim if cfg.template_kind != "none" else 0
    for _ in range(count):
        env = (0.5 + 0.5 * np.sin(2 * np.pi * rng.uniform(2, 6) * t + rng.uniform(0, 6))) ** 2
        wave = rng.standard_normal(len(t)) * rng.uniform(0.02, 0.3) * env
        yield generator_feeds(wave.astype(np.float32), dim, rng)


def speech_feeds(cfg: ModelConfig, paths, count: int = CALIBRATION_CLIPS, seed: int = 1234):
    """Calibration inputs from recorded speech: up to `count` clips (4.3 s, one window of
    training) cut at even steps from the files, each with a random template. Files shorter
    than a clip are passed over: the graph runs on at least a clip's frames."""
    rng = np.random.default_rng(seed)
    dim = cfg.template_dim if cfg.template_kind != "none" else 0
    clips = []
    for path in paths:
        wave = audio.load_audio(path)
        n = len(wave) // audio.CLIP_SAMPLES
        clips += [wave[i * audio.CLIP_SAMPLES:(i + 1) * audio.CLIP_SAMPLES] for i in range(n)]
    if not clips:
        raise ValueError(f"no calibration audio: give speech files of "
                         f"{audio.CLIP_SAMPLES / audio.SAMPLE_RATE:.1f} s or more")
    step = max(1, len(clips) / count)
    for k in range(min(count, len(clips))):
        yield generator_feeds(clips[int(k * step)], dim, rng)


def _to_bf16(src, dst) -> None:
    """Store large float weights as bfloat16 (half the file) with a Cast back to float32;
    onnxruntime folds the casts at load, so compute stays fp32."""
    import onnx  # lazily: slow to import, needed only here
    from onnx import helper, numpy_helper

    model = onnx.load(str(src))
    graph = model.graph
    casts, inits = [], []
    for init in list(graph.initializer):
        if init.data_type != onnx.TensorProto.FLOAT or int(np.prod(init.dims)) < 1024:
            continue
        bits = numpy_helper.to_array(init).astype(np.float32).view(np.uint32)
        rounded = ((bits + 0x7FFF + ((bits >> 16) & 1)) >> 16).astype(np.uint16)  # nearest-even
        t = helper.make_tensor(init.name + "_bf16", onnx.TensorProto.BFLOAT16, list(init.dims),
                               rounded.tobytes(), raw=True)
        inits.append(t)
        casts.append(helper.make_node("Cast", [t.name], [init.name], to=onnx.TensorProto.FLOAT))
        graph.initializer.remove(init)
    graph.initializer.extend(inits)
    for node in reversed(casts):
        graph.node.insert(0, node)
    onnx.save(model, str(dst))


def _int8_convs(onnx_path) -> list[str]:
    """The Conv nodes worth int8: the audio encoder's Conv2d layers (4-D weights, 97 % of
    the work) but the first FP32_CONV2D; the 1D UNet's convs stay fp32."""
    import onnx  # lazily: slow to import, needed only here

    graph = onnx.load(str(onnx_path)).graph
    ndim = {i.name: len(i.dims) for i in graph.initializer}
    conv2d = [n.name for n in graph.node if n.op_type == "Conv" and ndim.get(n.input[1]) == 4]
    return conv2d[min(FP32_CONV2D, len(conv2d) - 1):]


def quantize_generator(src, dst, kind: str, cfg: ModelConfig, calibration=None) -> None:
    """int8: static QDQ (per-channel int8 weights, uint8 activations) calibrated on the speech
    files `calibration` (else speech-like noise), on the Conv2d layers _int8_convs picks;
    bf16: bfloat16 weight storage.

    The first Conv sees the raw power mel, whose range spans decades: uint8 activations there
    cost ~3x the pixel error of all other layers together, for ~1% of the work."""
    if kind == "bf16":
        return _to_bf16(src, dst)
    if kind != "int8":
        raise ValueError(f"unknown quantization {kind!r}; use none, int8 or bf16")
    # lazily: slow to import, needed only here
    from onnxruntime.quantization import (CalibrationDataReader, CalibrationMethod,
                                          QuantFormat, QuantType, quantize_static)
    from onnxruntime.quantization.shape_inference import quant_pre_process

    class Reader(CalibrationDataReader):
        def __init__(self):
            self.it = (speech_feeds(cfg, calibration) if calibration else
                       _speechlike_feeds(cfg))

        def get_next(self):
            return next(self.it, None)

    pre = Path(dst).with_name("generator_pre.onnx")
    with quiet():
        quant_pre_process(str(src), str(pre), skip_symbolic_shape=True)
        quantize_static(str(pre), str(dst), Reader(), quant_format=QuantFormat.QDQ,
                        per_channel=True, activation_type=QuantType.QUInt8,
                        weight_type=QuantType.QInt8, nodes_to_quantize=_int8_convs(pre),
                        calibrate_method=CalibrationMethod.Percentile,
                        extra_options={"CalibPercentile": CALIB_PERCENTILE})
    pre.unlink()


def quantize_in_place(gen_path: Path, cfg: ModelConfig, kind: str, force: bool,
                      calibration=None) -> dict:
    """Quantize generator.onnx, measure it against fp32 in pixels; refuse > 1 px mean."""
    fp32 = gen_path.with_name("generator_fp32.onnx")
    os.replace(gen_path, fp32)
    quantize_generator(fp32, gen_path, kind, cfg, calibration)
    q = dict(pixel_difference(cfg, fp32, gen_path), kind=kind)
    log.info("%s vs fp32: mean %.3f px, max %.3f px at %dx%d", kind, q["mean_px"],
             q["max_px"], *cfg.canvas)
    if q["mean_px"] > QUANT_MAX_PX and not force:
        os.replace(fp32, gen_path)
        raise ValueError(f"{kind} export is {q['mean_px']:.2f} px off fp32 on average "
                         f"(limit {QUANT_MAX_PX} px at {cfg.canvas[1]}p); no bundle written. "
                         f"Use --quantize none, or --force to write it anyway")
    fp32.unlink()
    return q
