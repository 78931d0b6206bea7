"""Training options without torch: recipes, presets, norms, defaults, recipe -> template kind,
the TrainOptions dataclass and its checks (the CLI imports these; the rest of train needs torch)."""

from __future__ import annotations

import os
from dataclasses import dataclass

from gesturegen.config import CONFIG_FILE as BUNDLE_CONFIG  # what makes a folder a model bundle

RUN_CONFIG = "config.json"  # the file that makes a folder a training run
CHECKPOINTS = "checkpoints"  # a run's checkpoint folder
LAST_CHECKPOINT = "last.pt"  # in it, the latest checkpoint (what --resume and --init take)
GAN_INPUTS = ("motion", "pose")  # what the discriminator judges: frame differences or poses
RECIPES = ("vae", "regression", "sdt-bp", "sdt-vae", "frame-bp", "s2g", "audio2body", "moglow")
# How each recipe conditions the generator: runtime template kind and generator input kind.
TEMPLATE_KIND = {"vae": "vae", "regression": "none", "sdt-bp": "bp", "sdt-vae": "vae",
                 "frame-bp": "frame-bp", "s2g": "none", "audio2body": "none", "moglow": "none"}
# Width multipliers over the paper-size channel counts (models.Preset); topology is unchanged.
PRESET_WIDTHS = {"sdt": 1.0,  # the paper: 7,075,122 / 3,164,018 parameters
                 "small": 0.25,  # trains on 2 CPU cores
                 "tiny": 0.0625}  # tests
PRESET_NAMES = tuple(PRESET_WIDTHS)
NORMS = ("BN", "IN", "IN*")
# The template VAE's last encoder layer. "reference": conv -> norm -> LeakyReLU, as the paper's
# code, so mu and logvar come out batch-normalised: the code's noise (std exp(logvar / 2), about
# 1) is as large as mu's spread, and a short run's decoder learns to ignore much of the code.
# "linear": a plain conv with bias, mu and logvar free (docs/results.md (l)).
VAE_HEADS = ("reference", "linear")
# The pose L1 of the VAE and the SDT recipes. "l1": the reference's, every number of the
# model's (hierarchical, normalised) pose alike. There a wrist is 2 of 242 numbers though it
# carries its 21 finger points, so the arms' posture is a few % of the loss: a VAE's codes
# learnt the face (head yaw R^2 0.93) and not the clip's stance (R^2 0.02-0.05 of its mean
# wrist positions). "pixel": each number weighed by the pixels it moves (recipes.pixel_weights).
POSE_LOSSES = ("l1", "pixel")
POSE_LOSS_RECIPES = ("vae", "regression", "sdt-bp", "sdt-vae", "frame-bp")
LAMBDA_GAN = 0.1  # reference VOICE2POSE.POSE_DISCRIMINATOR.LAMBDA_GAN of the s2g config
DEFAULT_EPOCHS = 100  # reference TRAIN.NUM_EPOCHS
DEFAULT_LR = 1e-4  # reference TRAIN.LR (Adam, no weight decay)
RECIPE_LR = {"audio2body": 1e-3,  # Audio2BodyDynamics --lr
             "moglow": 1.5e-3}  # StyleGestures' Adam LR (peak, after the warm-up)
GAN_RECIPES = ("regression", "sdt-bp", "sdt-vae", "frame-bp", "s2g")  # take --motion-gan
ENERGY_RECIPES = GAN_RECIPES  # the SDT generator's recipes take --frame-energy too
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
    gan_audio: bool = False  # the discriminator also hears the loudness and onsets per frame
    resume: str | None = None
    precision: str = "fp32"
    checkpoint_every: int | None = None  # steps; None = every epoch
    keep_checkpoints: int = KEEP_CHECKPOINTS
    threads: int | None = None  # torch intra-op threads (None: torch's default)
    quiet: bool = False
    stop_after: int | None = None  # stop (as if interrupted) after this many steps
    motion_loss: float = 0.0  # weight of the velocity + acceleration L1 (0: the paper's loss)
    mouth_loss: float = 0.0  # weight of an extra L1 on the lip points (0: the paper's loss)
    energy_loss: float = 0.0  # weight of the clip motion-statistics L1 (0: the paper's loss)
    coupling_loss: float = 0.0  # weight of the L1 of the hands' velocity correlation
    speed_loss: float = 0.0  # weight of the L1 between each clip's sorted speeds and the truth's
    lip_gap_loss: float = 0.0  # weight of the L1 on the inner lips' opening
    timing_loss: float = 0.0  # weight of 1 - r of the wrists' speed curves against the truth's
    kl_weight: float | None = None  # the VAE's KL weight; None: the reference's LAMBDA_VAE_KL
    vae_head: str = "reference"  # the VAE encoder's mu / logvar layer (VAE_HEADS)
    pose_loss: str = "l1"  # the pose L1's weighting (POSE_LOSSES)
    template_noise: float = 0.0  # sdt-vae: Gaussian noise on each template, x its per-dim std
    init: str | None = None  # a run or model bundle whose weights start this one (fine-tuning)
    frame_energy: bool = False  # SDT generators: the mel's loudness at the frame rate as input


def recipe_defaults(o: TrainOptions) -> TrainOptions:
    """Fill the options a recipe decides (None = "the recipe's"); s2g is global-pose."""
    if o.lr is None:
        o.lr = RECIPE_LR.get(o.recipe, DEFAULT_LR)
    if o.motion_gan is None:
        o.motion_gan = LAMBDA_GAN if o.recipe == "s2g" else 0.0
    if o.recipe == "s2g":
        o.hierarchical = False  # the reference's voice2pose_s2g.yaml: HIERARCHICAL_POSE False
    return o


def check_options(o: TrainOptions) -> None:
    """Raise ValueError for any option that cannot work, before anything is written."""
    if o.recipe not in RECIPES:
        raise ValueError(f"unknown recipe {o.recipe!r}; choose one of {', '.join(RECIPES)}")
    if o.preset not in PRESET_NAMES:
        raise ValueError(f"unknown preset {o.preset!r}; choose one of {', '.join(PRESET_NAMES)}")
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
    for name in ("motion_loss", "mouth_loss", "energy_loss", "coupling_loss", "speed_loss",
                 "lip_gap_loss", "timing_loss"):
        if not getattr(o, name) >= 0:
            raise ValueError(f"--{name.replace('_', '-')} must be 0 or more, got "
                             f"{getattr(o, name)}")
    if o.kl_weight is not None and not o.kl_weight >= 0:
        raise ValueError(f"--kl-weight must be 0 or more, got {o.kl_weight}")
    if o.kl_weight is not None and o.recipe != "vae":
        raise ValueError(f"--kl-weight goes with --recipe vae, not {o.recipe}")
    if o.vae_head not in VAE_HEADS:
        raise ValueError(f"unknown --vae-head {o.vae_head!r}; choose one of {', '.join(VAE_HEADS)}")
    if not o.template_noise >= 0:
        raise ValueError(f"--template-noise must be 0 or more, got {o.template_noise}")
    if o.template_noise and o.recipe != "sdt-vae":
        raise ValueError(f"--template-noise goes with --recipe sdt-vae, not {o.recipe}")
    if o.vae_head != "reference" and o.recipe != "vae":
        raise ValueError(f"--vae-head goes with --recipe vae, not {o.recipe}")
    if o.pose_loss not in POSE_LOSSES:
        raise ValueError(f"unknown --pose-loss {o.pose_loss!r}; choose one of "
                         f"{', '.join(POSE_LOSSES)}")
    if o.pose_loss != "l1" and o.recipe not in POSE_LOSS_RECIPES:
        raise ValueError(f"--pose-loss goes with --recipe {', '.join(POSE_LOSS_RECIPES)}, "
                         f"not {o.recipe}")
    if o.init and not o.resume and not (
            os.path.isfile(os.path.join(o.init, CHECKPOINTS, LAST_CHECKPOINT))
            or os.path.isfile(os.path.join(o.init, BUNDLE_CONFIG))):
        raise ValueError(f"--init {o.init}: no run with a checkpoint there ({CHECKPOINTS}/"
                         f"{LAST_CHECKPOINT}) and no model bundle ({BUNDLE_CONFIG}); give a "
                         f"finished or interrupted run folder, or a model folder")
    if o.frame_energy and o.recipe not in ENERGY_RECIPES:
        raise ValueError(f"--frame-energy goes with the SDT generator recipes "
                         f"({', '.join(ENERGY_RECIPES)}), not {o.recipe}")
    if o.gan_on not in GAN_INPUTS:
        raise ValueError(f"--gan-on takes {' or '.join(GAN_INPUTS)}, not {o.gan_on!r}")
    if o.precision not in ("fp32", "bf16"):
        raise ValueError(f"unknown precision {o.precision!r}; use fp32 or bf16")
    if o.lr_schedule not in ("multistep", "none"):
        raise ValueError(f"unknown LR schedule {o.lr_schedule!r}; use multistep or none")
    if o.motion_gan is not None and o.motion_gan < 0:
        raise ValueError(f"--motion-gan must be 0 (off) or a positive weight, got {o.motion_gan}")
    if o.gan_audio and not o.motion_gan:
        raise ValueError("--gan-audio conditions the motion discriminator: give --motion-gan W")
    if o.motion_gan and o.recipe not in GAN_RECIPES:
        raise ValueError(f"--motion-gan goes with the SDT generator recipes "
                         f"({', '.join(GAN_RECIPES)}), not {o.recipe}")
    if o.recipe == "sdt-vae" and not o.vae:
        raise ValueError("recipe sdt-vae needs --vae RUN, a run of `--recipe vae`")
    if o.norm is not None and o.recipe in ("audio2body", "moglow"):
        raise ValueError(f"--norm does not apply to {o.recipe} (an LSTM model without norms)")
    if o.vae and o.recipe != "sdt-vae":
        raise ValueError(f"--vae only goes with --recipe sdt-vae, not {o.recipe}")
    if not o.data:
        raise ValueError("give --data DIR/<speaker>, a speaker folder in the SDT layout")
    if not os.path.isfile(os.path.join(o.data, "processed_137.csv")):
        raise ValueError(f"{o.data}: no processed_137.csv; give a speaker folder in the SDT "
                         "layout (e.g. one `gesturegen dataset synth` wrote)")
