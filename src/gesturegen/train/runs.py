"""The run folder: config.json, atomic checkpoints, metrics.jsonl, templates.npy, load_run."""

from __future__ import annotations

import json
import os
import re

import numpy as np
import torch

from gesturegen.config import (CONFIG_FILE, DECODER_FILE, ENCODER_FILE, GENERATOR_FILE,
                               ModelConfig)
from gesturegen.train.audio2body import build_audio2body
from gesturegen.train.models import PRESETS, build_generator, build_template_vae
from gesturegen.train.moglow import build_moglow
from gesturegen.train.options import (CHECKPOINTS, LAST_CHECKPOINT, RECIPES,  # noqa: F401
                                      RUN_CONFIG, TEMPLATE_KIND)
from gesturegen.writers import atomic_path

RUN_FORMAT = "gesturegen-train-run"
RUN_VERSION = 1
CKPT_FORMAT = "gesturegen-checkpoint"
BASELINE_KINDS = {"audio2body": build_audio2body, "moglow": build_moglow}  # model.kind -> builder
CKPT_RE = re.compile(r"^step_(\d{7,})\.pt$")


def config_path(run_dir) -> str:
    return os.path.join(os.fspath(run_dir), RUN_CONFIG)


def read_config(run_dir) -> dict:
    """config.json of a run folder, checked for format and version."""
    path = config_path(run_dir)
    if not os.path.isfile(path):
        raise ValueError(f"{run_dir}: not a training run (no config.json); give the folder "
                         "`gesturegen train -o` wrote")
    try:
        with open(path, encoding="utf-8") as f:
            config = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: unreadable run config ({e})") from e
    if config.get("format") != RUN_FORMAT or config.get("version") != RUN_VERSION:
        raise ValueError(f"{path}: not a gesturegen run config of version {RUN_VERSION}")
    return config


def write_json(path, obj) -> None:
    with atomic_path(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(obj, f, indent=1)
            f.write("\n")


def record_budget(run_dir, steps, epochs) -> None:
    """Store a resume's new --steps/--epochs in config.json: the run's total from then on."""
    config = read_config(run_dir)
    options = config["options"]
    if (options.get("steps"), options.get("epochs")) != (steps, epochs):
        options["steps"], options["epochs"] = steps, epochs
        write_json(config_path(run_dir), config)


def build_model(config: dict):
    """The module a run trains (generator or VAE), freshly initialised from its config."""
    m = config["model"]
    if m["kind"] in BASELINE_KINDS:
        return BASELINE_KINDS[m["kind"]](m["preset"])
    if m["kind"] == "vae":
        return build_template_vae(m["preset"], norm=m["norm"], code_dim=m["template_dim"],
                                  head=m.get("head", "reference"))
    template = {"none": None, "frame-bp": "frame"}.get(config["template"]["kind"], "clip")
    return build_generator(m["preset"], template_dim=m["template_dim"], norm=m["norm"],
                           template=template, frame_energy=m.get("frame_energy", False))


def is_bundle(folder) -> bool:
    """A model bundle's folder (model.json), not a run's (config.json)."""
    return (os.path.isfile(os.path.join(os.fspath(folder), CONFIG_FILE))
            and not os.path.isfile(config_path(folder)))


def _onnx_weights(path, prefix: str = "") -> dict:
    """The initializers of an ONNX graph as torch tensors, by name, `prefix` put before each."""
    import onnx  # lazily: slow to import, needed only to start a run from a bundle
    from onnx import numpy_helper

    return {prefix + i.name: torch.from_numpy(numpy_helper.to_array(i).copy())
            for i in onnx.load(os.fspath(path)).graph.initializer}


def bundle_generator_state(folder) -> tuple[dict, int]:
    """A model bundle's fp32 generator as a state dict, and the steps it was trained for.

    The export names each ONNX weight after its torch parameter (prefixed `generator.` by
    the export wrapper); instance norms carry none, so the graph holds the whole state of
    an IN / IN* generator."""
    cfg = ModelConfig.load(os.path.join(os.fspath(folder), CONFIG_FILE))
    if cfg.model_kind != "generator" or cfg.quantize != "none" or cfg.norm == "BN":
        raise ValueError(f"{folder}: a {cfg.quantize} {cfg.model_kind} bundle with {cfg.norm} "
                         f"norms; only an fp32 one-pass generator without batch norms (which "
                         f"the export folds away) can start a run: start from its run")
    prefix = "generator."
    state = {name[len(prefix):]: value for name, value in
             _onnx_weights(os.path.join(os.fspath(folder), GENERATOR_FILE)).items()
             if name.startswith(prefix)}
    if not state:
        raise ValueError(f"{folder}: its generator graph names no torch weights; start from "
                         f"the run it was exported from instead")
    return state, int((cfg.training or {}).get("steps") or 0)


def bundle_vae(folder) -> tuple:
    """A model bundle's template VAE as a TemplateVAE in eval mode, and the bundle's config.

    The export folds each batch norm into its conv (weight and `weight_bias`), so each norm
    here is the identity plus that bias: exact in eval mode, the only mode a fixed-template
    run uses its VAE in. Width and head are read off the weights."""
    folder = os.fspath(folder)
    cfg = ModelConfig.load(os.path.join(folder, CONFIG_FILE))
    if cfg.template_kind != "vae":
        raise ValueError(f"{folder}: has no template VAE (template kind {cfg.template_kind})")
    weights = {**_onnx_weights(os.path.join(folder, ENCODER_FILE)),
               **_onnx_weights(os.path.join(folder, DECODER_FILE), "decoder.")}
    width = weights["encoder.blocks.0.conv.weight"].shape[0]  # the encoder's ch(256)
    preset = next((p.name for p in PRESETS.values() if p.ch(256) == width), None)
    if preset is None:
        raise ValueError(f"{folder}: its template VAE has {width} channels, no preset's")
    head = "linear" if "encoder.blocks.6.bias" in weights else "reference"
    vae = build_template_vae(preset, norm="BN", code_dim=cfg.template_dim, head=head).eval()
    state = vae.state_dict()  # fresh norms: weight 1, running mean 0
    for key, value in state.items():
        if ".norm." not in key:
            state[key] = weights[key]
        elif key.endswith(".bias"):
            state[key] = weights[key.rsplit(".norm.", 1)[0] + ".conv.weight_bias"]
        elif key.endswith("running_var"):  # so that x / sqrt(var + eps) is x
            state[key] = torch.full_like(value, 1 - vae.encoder.blocks[0].norm.eps)
    vae.load_state_dict(state)
    return vae, cfg


def checkpoint_dir(run_dir) -> str:
    return os.path.join(os.fspath(run_dir), CHECKPOINTS)


def save_checkpoint(run_dir, state: dict, step: int) -> str:
    """Write checkpoints/step_XXXXXXX.pt and last.pt atomically; return the step file."""
    folder = checkpoint_dir(run_dir)
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, f"step_{step:07d}.pt")
    state = dict(state, format=CKPT_FORMAT, step=step)
    for target in (path, os.path.join(folder, LAST_CHECKPOINT)):
        with atomic_path(target) as tmp:
            torch.save(state, tmp)
    return path


def load_checkpoint(path, map_location="cpu") -> dict:
    """A checkpoint dict (weights only, nothing pickled beyond tensors and containers)."""
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except (OSError, RuntimeError, EOFError) as e:
        raise ValueError(f"{path}: unreadable checkpoint ({e})") from e
    if not isinstance(state, dict) or state.get("format") != CKPT_FORMAT:
        raise ValueError(f"{path}: not a gesturegen checkpoint")
    return state


def last_checkpoint(run_dir) -> str:
    path = os.path.join(checkpoint_dir(run_dir), LAST_CHECKPOINT)
    if not os.path.isfile(path):
        raise ValueError(f"{run_dir}: has no checkpoint (checkpoints/last.pt): it stopped "
                         "before its first one; delete the folder and start the run again")
    return path


def save_templates(run_dir, templates) -> None:
    """templates.npy: (N, D) clip templates ((N, D, F) for frame-wise ones), float32."""
    array = np.asarray(templates, dtype=np.float32)
    with atomic_path(os.path.join(os.fspath(run_dir), "templates.npy")) as tmp:
        with open(tmp, "wb") as f:
            np.save(f, array)


class MetricsLog:
    """metrics.jsonl: one JSON object a line, appended and flushed as training goes."""

    def __init__(self, run_dir, resume_step: int | None = None):
        self.path = os.path.join(os.fspath(run_dir), "metrics.jsonl")
        self.elapsed = 0.0  # s of training before this process (a resumed run's clock)
        if resume_step is not None and os.path.exists(self.path):
            self._truncate(resume_step)

    def _truncate(self, step: int) -> None:
        """Drop lines past the resumed step so a resumed run's log reads as one run."""
        with open(self.path, encoding="utf-8") as f:
            keep = [ln for ln in f if ln.strip() and json.loads(ln).get("step", 0) <= step]
        times = [json.loads(ln)["time"] for ln in keep if '"time"' in ln]
        self.elapsed = float(times[-1]) if times else 0.0
        with atomic_path(self.path) as tmp:
            with open(tmp, "w", encoding="utf-8") as f:
                f.writelines(keep)

    def write(self, **record) -> None:
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(record) + "\n")


def read_metrics(run_dir) -> list:
    path = os.path.join(os.fspath(run_dir), "metrics.jsonl")
    with open(path, encoding="utf-8") as f:
        return [json.loads(ln) for ln in f if ln.strip()]


def _vae_from_state(vae_config: dict, state_dict):
    vae = build_template_vae(vae_config["preset"], norm=vae_config["norm"],
                             code_dim=vae_config["template_dim"],
                             head=vae_config.get("head", "reference"))
    vae.load_state_dict(state_dict)
    return vae.eval()


def load_run(run_dir, checkpoint=None):
    """(config, model in eval mode, extras) of a run folder, for export and evaluation.

    extras: `templates` (np.ndarray (N, D) or (N, D, F), or None), `vae` (a TemplateVAE in
    eval mode: the run itself for a VAE run, the fixed-template VAE of an sdt-vae run, else
    None), `step`, `checkpoint` (path).
    """
    config = read_config(run_dir)
    path = os.fspath(checkpoint) if checkpoint else last_checkpoint(run_dir)
    state = load_checkpoint(path)
    model = build_model(config)
    try:
        model.load_state_dict(state["model"])
    except (KeyError, RuntimeError) as e:
        raise ValueError(f"{path}: weights do not fit the model config.json describes "
                         f"({str(e).splitlines()[0]})") from e
    model.eval()
    templates = state.get("templates")
    extras = {
        "templates": None if templates is None else templates.float().cpu().numpy(),
        "vae": None, "step": int(state["step"]), "checkpoint": path,
    }
    if config["model"]["kind"] == "vae":
        extras["vae"] = model
    elif "vae" in state and config.get("vae"):
        extras["vae"] = _vae_from_state(config["vae"], state["vae"])
    return config, model, extras
