"""Training options, their checks, the run config, and the process group for torchrun."""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass

import torch

from gesturegen.train import runs
from gesturegen.train.models import NORMS, PRESETS

DEFAULT_EPOCHS = 100  # reference TRAIN.NUM_EPOCHS
DEFAULT_LR = 1e-4  # reference TRAIN.LR (Adam, no weight decay)
RECIPE_LR = {"audio2body": 1e-3,  # Audio2BodyDynamics --lr
             "moglow": 1.5e-3}  # StyleGestures' Adam LR (peak, after the warm-up)
GAN_RECIPES = ("regression", "sdt-bp", "sdt-vae", "frame-bp", "s2g")  # take --motion-gan
DEFAULT_BATCH = 32  # reference TRAIN.BATCH_SIZE (global, split over processes)
KEEP_CHECKPOINTS = 5  # step files kept besides last.pt (0 keeps all)


@dataclass
class TrainOptions:
    """Everything `gesturegen train` takes; None means "the recipe's / the run's default"."""

    recipe: str | None = None
    data: str | None = None
    out: str | None = None
    preset: str = "sdt"
    epochs: int | None = None
    steps: int | None = None
    batch_size: int = DEFAULT_BATCH
    lr: float | None = None  # None: the recipe's (RECIPE_LR, else DEFAULT_LR)
    template_lr_scale: float = 1.0  # reference CLIP_CODE.LR_SCALING
    lr_schedule: str = "multistep"  # 'multistep' (reference MultiStepLR) | 'none'
    device: str = "auto"
    seed: int = 0
    norm: str | None = None  # IN* for generators, BN for the VAE
    hierarchical: bool = True
    template_dim: int = 32
    vae: str | None = None
    motion_gan: float | None = None  # S2G motion discriminator weight; None: s2g 0.1, else 0
    gan_on: str = "motion"  # what it judges: frame differences (reference MOTION) or poses
    resume: str | None = None
    precision: str = "fp32"
    checkpoint_every: int | None = None  # steps; None = every epoch
    keep_checkpoints: int = KEEP_CHECKPOINTS
    threads: int | None = None  # torch intra-op threads (None: torch's default)
    quiet: bool = False
    stop_after: int | None = None  # stop (as if interrupted) after this many steps
    motion_loss: float = 0.0  # weight of the velocity + acceleration L1 (0: the paper's loss)
    kl_weight: float | None = None  # the VAE's KL weight; None: the reference's LAMBDA_VAE_KL
    init: str | None = None  # a run whose model weights start this one (fine-tuning)


def recipe_defaults(o: TrainOptions) -> TrainOptions:
    """Fill the options a recipe decides (None = "the recipe's"); s2g is global-pose."""
    if o.lr is None:
        o.lr = RECIPE_LR.get(o.recipe, DEFAULT_LR)
    if o.motion_gan is None:
        from gesturegen.train.discriminator import LAMBDA_GAN

        o.motion_gan = LAMBDA_GAN if o.recipe == "s2g" else 0.0
    if o.recipe == "s2g":
        o.hierarchical = False  # the reference's voice2pose_s2g.yaml: HIERARCHICAL_POSE False
    return o


def check_options(o: TrainOptions) -> None:
    """Raise ValueError for any option that cannot work, before anything is written."""
    if o.recipe not in runs.RECIPES:
        raise ValueError(f"unknown recipe {o.recipe!r}; choose one of {', '.join(runs.RECIPES)}")
    if o.preset not in PRESETS:
        raise ValueError(f"unknown preset {o.preset!r}; choose one of {', '.join(PRESETS)}")
    if o.norm is not None and o.norm not in NORMS:
        raise ValueError(f"unknown norm {o.norm!r}; choose one of {', '.join(NORMS)}")
    if o.epochs is not None and o.steps is not None:
        raise ValueError("give --epochs or --steps, not both")
    for name in ("epochs", "steps", "checkpoint_every", "stop_after"):
        value = getattr(o, name)
        if value is not None and value < 1:
            raise ValueError(f"--{name.replace('_', '-')} must be at least 1, got {value}")
    if o.batch_size < 1 or o.template_dim < 1 or not o.lr > 0 or not o.template_lr_scale > 0:
        raise ValueError("--batch-size, --template-dim, --lr and the LR scale must be positive")
    if not o.motion_loss >= 0:
        raise ValueError(f"--motion-loss must be 0 or more, got {o.motion_loss}")
    if o.kl_weight is not None and not o.kl_weight >= 0:
        raise ValueError(f"--kl-weight must be 0 or more, got {o.kl_weight}")
    if o.kl_weight is not None and o.recipe != "vae":
        raise ValueError(f"--kl-weight goes with --recipe vae, not {o.recipe}")
    if o.precision not in ("fp32", "bf16"):
        raise ValueError(f"unknown precision {o.precision!r}; use fp32 or bf16")
    if o.lr_schedule not in ("multistep", "none"):
        raise ValueError(f"unknown LR schedule {o.lr_schedule!r}; use multistep or none")
    if o.motion_gan is not None and o.motion_gan < 0:
        raise ValueError(f"--motion-gan must be 0 (off) or a positive weight, got {o.motion_gan}")
    if o.gan_on not in ("motion", "pose"):
        raise ValueError(f"--gan-on takes motion or pose, not {o.gan_on!r}")
    if o.motion_gan and o.recipe not in GAN_RECIPES:
        raise ValueError(f"--motion-gan goes with the SDT generator recipes "
                         f"({', '.join(GAN_RECIPES)}), not {o.recipe}")
    if o.recipe == "sdt-vae" and not o.vae:
        raise ValueError("recipe sdt-vae needs --vae RUN, a run of `--recipe vae`")
    if o.norm is not None and o.recipe in ("audio2body", "moglow"):
        raise ValueError(f"--norm does not apply to {o.recipe} (an LSTM model without norms)")
    if o.init and o.resume:
        raise ValueError("--init starts a new run from another run's weights; --resume "
                         "continues a run: give one of them")
    if o.init and not os.path.isfile(os.path.join(runs.checkpoint_dir(o.init), "last.pt")):
        raise ValueError(f"--init {o.init}: no run with a checkpoint there "
                         "(checkpoints/last.pt); give a finished or interrupted run folder")
    if o.vae and o.recipe != "sdt-vae":
        raise ValueError(f"--vae only goes with --recipe sdt-vae, not {o.recipe}")
    if not o.data:
        raise ValueError("give --data DIR/<speaker>, a speaker folder in the SDT layout")
    if not os.path.isfile(os.path.join(o.data, "processed_137.csv")):
        raise ValueError(f"{o.data}: no processed_137.csv; give a speaker folder in the SDT "
                         "layout (e.g. one `gesturegen dataset synth` wrote)")


def check_new_run_dir(out) -> None:
    """A fresh run goes into a missing or empty folder; anything else is refused."""
    if not out:
        raise ValueError("give -o RUN, the folder the run is written to")
    if os.path.exists(out) and (not os.path.isdir(out) or os.listdir(out)):
        raise ValueError(f"{out}: exists and is not empty; pick a new folder, or continue "
                         f"that run with --resume {out}")


def options_for_resume(o: TrainOptions) -> TrainOptions:
    """The stored run's options, with only the step/epoch budget and device open to change."""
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
    kind = runs.TEMPLATE_KIND[o.recipe]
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
                  "num_parameters": num_params},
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
    import torch.distributed as dist

    if not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        if device.type == "cuda":
            torch.cuda.set_device(device)
        dist.init_process_group(backend)
    return Dist(dist.get_rank(), dist.get_world_size(), local_rank, device)


def check_precision(precision: str, device: torch.device) -> None:
    if precision == "bf16" and device.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise ValueError("--precision bf16: this GPU has no bfloat16; use fp32")
