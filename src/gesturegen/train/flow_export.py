"""MoGlow -> flow bundle graphs: one sampling step and the audio features, checked against torch.

Both graphs go through the TorchScript exporter, which maps nn.LSTM onto ONNX's LSTM with
explicit initial states. The check runs one step on random inputs (pose and states within
PARITY_TOL) and a whole seeded sample of SAMPLE_FRAMES frames through the runtime's numpy
loop against torch's own sampler (within SAMPLE_TOL_PX pixels).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from gesturegen import flow
from gesturegen.config import GENERATOR_FILE, ModelConfig
from gesturegen.skeleton import model_space_to_keypoints
from gesturegen.train.moglow import (COND_DIM, POSE_CHANNELS, POSE_CONTEXT, FeatureGraph, MoGlow,
                                    StepGraph)
from gesturegen.train.onnx_check import (EXPORT_FRAMES, OPSET, PARITY_TOL, example_mel,
                                         onnx_export_traced, random_feeds, session)

SAMPLE_FRAMES = 64  # frames of the seeded sample compared in pixels
SAMPLE_TOL_PX = 1e-3  # px, runtime numpy loop vs torch sampler at the model's canvas


def export_graphs(model: MoGlow, folder) -> None:
    """generator.onnx (the step) and flow_features.onnx into `folder`."""
    model = model.eval()
    h, c = model.zero_state(1)
    step_inputs = (torch.zeros(1, POSE_CHANNELS), torch.zeros(1, COND_DIM), h, c)
    onnx_export_traced(StepGraph(model).eval(), step_inputs, Path(folder) / GENERATOR_FILE,
                        ["z", "cond", "h", "c"], ["pose", "h_out", "c_out"], None)
    nf = torch.tensor([EXPORT_FRAMES], dtype=torch.int64)
    onnx_export_traced(FeatureGraph(model).eval(), (example_mel(), nf),
                        Path(folder) / flow.FEATURES_FILE, ["mel", "num_frames"], ["features"],
                        {"mel": {2: "T"}, "features": {1: "F"}})


def step_parity(model: MoGlow, folder, seed: int = 0) -> float:
    """Max abs difference of (pose, h, c), onnxruntime vs torch, over two steps from the start
    state: the mean-pose context, standard-normal audio features and latent noise (inputs of
    the size sampling meets; far larger ones only measure float32 rounding of huge poses)."""
    rng = np.random.default_rng(seed)
    sess = session(Path(folder) / GENERATOR_FILE)
    inverses = [conv.inverse_weight() for conv in model.convs]
    h, c = (t.numpy() for t in model.zero_state(1))
    context = np.zeros(POSE_CONTEXT * POSE_CHANNELS, np.float32)
    worst = 0.0
    for _ in range(2):
        audio = rng.standard_normal(COND_DIM - context.size).astype(np.float32)
        feeds = {"z": rng.standard_normal((1, POSE_CHANNELS)).astype(np.float32),
                 "cond": np.concatenate([context, audio])[None], "h": h, "c": c}
        got = sess.run(["pose", "h_out", "c_out"], feeds)
        with torch.no_grad():
            ref = [t.numpy() for t in model.reverse_step(
                *(torch.from_numpy(feeds[k]) for k in ("z", "cond", "h", "c")), inverses)]
        worst = max([worst] + [float(np.abs(g - r).max()) for g, r in zip(got, ref)])
        context = np.concatenate([context[POSE_CHANNELS:], ref[0][0]])  # torch's step goes on
        h, c = ref[1], ref[2]
    return worst


def sample_parity(model: MoGlow, folder, cfg: ModelConfig, seed: int = 0,
                  temperature: float = 1.0) -> float:
    """Max abs pixel difference of a seeded SAMPLE_FRAMES sample: runtime loop vs torch."""
    sampler = flow.FlowSampler(session(Path(folder) / GENERATOR_FILE),
                               session(Path(folder) / flow.FEATURES_FILE), cfg.flow)
    mel = random_feeds(SAMPLE_FRAMES / 15, 0, seed)["mel"]
    eps = flow.latent_noise(seed, SAMPLE_FRAMES, POSE_CHANNELS, temperature)
    got = sampler.sample_poses(mel, SAMPLE_FRAMES, eps)
    ref = model.sample(torch.from_numpy(mel), SAMPLE_FRAMES, torch.from_numpy(eps)[None])
    px = [model_space_to_keypoints(p, cfg)[..., :2] for p in (got, ref[0].numpy())]
    return float(np.abs(px[0] - px[1]).max())


def write_flow_graphs(tmp: Path, model: MoGlow, cfg: ModelConfig, check: bool) -> dict:
    """Export both graphs into the bundle folder, fill cfg's flow entries, check parity."""
    cfg.model_kind, cfg.flow = "flow", model.flow_config()
    export_graphs(model, tmp)
    report = {"opset": OPSET, "torch": torch.__version__, "exporter": "torch.onnx torchscript"}
    if check:
        step = step_parity(model, tmp)
        px = sample_parity(model, tmp, cfg)
        report["parity"] = {"step_max_abs_diff": step, "sample_max_abs_px": px,
                            "sample_frames": SAMPLE_FRAMES}
        if step > PARITY_TOL or not px <= SAMPLE_TOL_PX:
            raise RuntimeError(f"flow export parity check failed: one step differs by "
                               f"{step:.2e} (limit {PARITY_TOL:g}), a {SAMPLE_FRAMES}-frame "
                               f"sample by {px:.2e} px (limit {SAMPLE_TOL_PX:g})")
    return report
