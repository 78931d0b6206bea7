"""Resuming a run, the new-run checks, the run config, and the process group for torchrun."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

import torch

from gesturegen.train import runs
# Re-exported: the loop and the tests take the options from here.
from gesturegen.train.options import (DEFAULT_EPOCHS, TEMPLATE_KIND, TrainOptions,  # noqa: F401
                                      check_options, recipe_defaults)

def check_new_run_dir(out) -> None:
    """A fresh run goes into a missing or empty folder; anything else is refused."""
    if not out:
        raise ValueError("give -o RUN, the folder the run is written to")
    if os.path.exists(out) and (not os.path.isdir(out) or os.listdir(out)):
        raise ValueError(f"{out}: exists and is not empty; pick a new folder, or continue "
                         f"that run with --resume {out}")


def options_for_resume(o: TrainOptions) -> TrainOptions:
    """The stored run's options, with only the step/epoch budget and device open to change.
    A run started with --init keeps it (where it came from); its own weights are resumed."""
    if o.init:
        raise ValueError("--init starts a new run from another run's weights; --resume "
                         "continues a run: give one of them")
    config = runs.read_config(o.resume)
    runs.last_checkpoint(o.resume)
    stored = config["options"]
    if o.recipe is not None and o.recipe != stored["recipe"]:
        raise ValueError(f"{o.resume}: is a {stored['recipe']} run; resume it with "
                         f"--recipe {stored['recipe']} (or without --recipe)")
    if o.out and os.path.abspath(o.out) != os.path.abspath(o.resume):
        raise ValueError(f"--resume continues {o.resume} in place; drop -o {o.out}")
    merged = TrainOptions(**{k: v for k, v in stored.items()
                             if k in {f.name for f in dataclasses.fields(TrainOptions)}})
    merged.resume = merged.out = o.resume
    merged.data = o.data or merged.data
    merged.device, merged.quiet, merged.stop_after = o.device, o.quiet, o.stop_after
    merged.threads = o.threads
    if o.epochs is not None or o.steps is not None:
        merged.epochs, merged.steps = o.epochs, o.steps
    return merged


def model_norm(o: TrainOptions) -> str:
    if o.recipe in ("audio2body", "moglow"):
        return "none"  # LSTM models: no normalisation layers
    return o.norm or ("BN" if o.recipe in ("vae", "s2g") else "IN*")


def model_kind(recipe: str) -> str:
    """The `model.kind` of config.json: which module the run's weights belong to."""
    return recipe if recipe in ("vae", "audio2body", "moglow") else "generator"


def run_config(o: TrainOptions, stats, train_set, val_set, model, num_params, vae_cfg) -> dict:
    """config.json: all that rebuilds the model and says where it came from."""
    kind = TEMPLATE_KIND[o.recipe]
    options = dataclasses.asdict(o)
    for transient in ("resume", "quiet", "stop_after", "device", "threads"):
        options.pop(transient)
    return {
        "format": runs.RUN_FORMAT, "version": runs.RUN_VERSION, "recipe": o.recipe,
        "preset": o.preset, "norm": model_norm(o), "hierarchical": o.hierarchical,
        "template": {"kind": kind, "dim": o.template_dim if kind != "none" else 0,
                     "num": len(train_set) if kind != "none" else 0},
        "model": {"kind": model_kind(o.recipe), "preset": o.preset,
                  "norm": model_norm(o), "template_dim": o.template_dim,
                  "num_parameters": num_params,
                  **({"head": o.vae_head} if o.recipe == "vae" else {}),
                  **({"frame_energy": True} if o.frame_energy else {})},
        "num_parameters": num_params,
        "stats": stats,
        "data": {"path": os.path.abspath(o.data), "num_train": len(train_set),
                 "num_val": len(val_set), "train_fingerprint": train_set.fingerprint()},
        "vae": vae_cfg,
        "seed": o.seed, "sample_rate": 16000, "fps": 15, "clip_frames": 64,
        "options": options,
    }


@dataclass
class Dist:
    """This process's place in a torchrun group (rank 0 of 1 without torchrun)."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")

    @property
    def main(self) -> bool:
        return self.rank == 0


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda":
        if not torch.cuda.is_available():
            raise ValueError("--device cuda: no CUDA device visible to torch; use cpu or auto")
        return torch.device("cuda", local_rank)
    if name != "cpu":
        raise ValueError(f"unknown device {name!r}; use auto, cpu or cuda")
    return torch.device("cpu")


def init_distributed(device_name: str) -> Dist:
    """Join the torchrun group (gloo on CPU, nccl on GPU) if WORLD_SIZE says there is one."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = resolve_device(device_name, local_rank)
    if world <= 1:
        return Dist(device=device)
    import torch.distributed as dist  # only under torchrun

    if not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        if device.type == "cuda":
            torch.cuda.set_device(device)
        dist.init_process_group(backend)
    return Dist(dist.get_rank(), dist.get_world_size(), local_rank, device)


def check_precision(precision: str, device: torch.device) -> None:
    if precision == "bf16" and device.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise ValueError("--precision bf16: this GPU has no bfloat16; use fp32")
