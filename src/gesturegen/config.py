"""The model bundle's `model.json` as one dataclass: what the runtime needs to run a model."""

from __future__ import annotations

import json
import math
import re
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from gesturegen import frontend
from gesturegen.frontend import CLIP_FRAMES
from gesturegen.files import atomic_path, cached_sha256
from gesturegen.files import sha256 as file_sha256  # re-exported: the tests' name

FORMAT = "gesturegen-model"
FORMAT_VERSION = 1  # bump on any change the runtime of an older version could misread

CONFIG_FILE = "model.json"
GENERATOR_FILE = "generator.onnx"
ENCODER_FILE = "template_encoder.onnx"
DECODER_FILE = "template_decoder.onnx"
TEMPLATES_FILE = "templates.npy"
FLOW_FEATURES_FILE = "flow_features.onnx"  # a flow bundle's audio features graph
# A pose encoder for FTD only (the paper's FGD encoder an SDT-BP checkpoint carries): it
# maps into no template space, so the runtime never uses it for --template-from.
FTD_ENCODER_FILE = "ftd_encoder.onnx"

TEMPLATE_KINDS = ("bp", "vae", "none")
# Where a seed's template is drawn: N(0, I), a Gaussian fitted to the learned templates, or one
# of the learned templates (where the generator's templates live when they do not match the
# VAE prior; gesturegen.templates).
SEED_SAMPLINGS = ("normal", "fitted", "learned")
MODEL_KINDS = ("generator", "flow")  # generator.onnx: one pass, or one step of a flow
QUANTIZE_KINDS = ("none", "int8", "bf16")
NUM_STATS = 242  # 2 x 121: x row then y row, the reference's reshape(2, 121)
BUNDLE_FILES = (GENERATOR_FILE, ENCODER_FILE, DECODER_FILE, TEMPLATES_FILE,
                FLOW_FEATURES_FILE, FTD_ENCODER_FILE)  # the hashed ones
# Bounds on what a bundle may ask of the runtime; far beyond any real model, well below
# what would exhaust memory or overflow float32.
MAX_FPS = 60  # frames/s
MAX_WINDOW_SECONDS = 600.0  # s per generator pass
MIN_WINDOW_SECONDS = 1.0  # s
MAX_PIXELS = 1e5  # px, bound on |mean|, std and the anchor
MAX_SCALE = 100.0
MAX_CANVAS = 8192  # px per side of any canvas or frame (a 100000 px square would be 15 GB)
MAX_TEMPLATE_DIM = 1024
_SHA256 = re.compile(r"^[0-9a-f]{64}$")


@dataclass
class MelConfig:
    """torchaudio MelSpectrogram parameters the generator was trained on (power, no log); the
    defaults are the one front end's (gesturegen.frontend), and a bundle must match them."""

    n_fft: int = frontend.N_FFT
    win_length: int = frontend.WIN_LENGTH
    hop_length: int = frontend.HOP_LENGTH
    f_min: float = frontend.F_MIN
    f_max: float = frontend.F_MAX
    n_mels: int = frontend.N_MELS
    power: float = 2.0
    mel_scale: str = "htk"
    norm: str | None = None
    center: bool = True
    pad_mode: str = "reflect"


@dataclass
class WindowConfig:
    """How long audio is cut: windows of `seconds`, consecutive ones overlapping by `overlap`."""

    seconds: float = 30.0  # s per window: the reference demo's 24 s runs in one pass
    overlap: float = 2.0  # s shared by neighbours, cross-faded linearly
    min_frames: int = CLIP_FRAMES  # shorter audio is padded with silence to this many frames
    # s: silence this long is rendered as silence on its own (runtime.Model._render_pauses);
    # 0 = never, as the reference implementation, whose checkpoints never heard quiet clips
    pause_seconds: float = 0.0
    # shut the lips in the frames heard as silent (gesturegen.lips); off for the reference's
    # checkpoints, whose output is kept as their code gives it
    shut_lips: bool = False


@dataclass
class ModelConfig:
    """Everything in `model.json`. Per-call options that are None fall back to these values."""

    name: str
    mean: list[float]  # (242,) normalisation mean of the model's pose form, stored pixels
    std: list[float]  # (242,)
    scale_factor: float = 1.0  # stored pixels -> output pixels (the reference's convention)
    hierarchical: bool = True  # model space is the parted form (face/hands relative to roots)
    format_version: int = FORMAT_VERSION
    sample_rate: int = frontend.SAMPLE_RATE  # Hz
    fps: float = float(frontend.FPS)  # frames per second
    mel: MelConfig = field(default_factory=MelConfig)
    layout: str = "openpose-137"
    num_landmarks: int = 121
    canvas: tuple[int, int] = (1280, 720)  # (width, height) px
    anchor: tuple[float, float] = (640.0, 300.0)  # where the neck goes on the canvas, px
    template_kind: str = "bp"  # bp | vae | none
    model_kind: str = "generator"  # generator | flow (see gesturegen.flow)
    flow: dict = field(default_factory=dict)  # a flow's sizes and default temperature
    template_dim: int = 32
    num_templates: int = 0  # rows of templates.npy
    seed_sampling: str = "normal"  # SEED_SAMPLINGS; "normal" for bundles that do not say
    preset: str = "sdt"
    norm: str = "IN*"
    quantize: str = "none"  # none | int8 | bf16
    window: WindowConfig = field(default_factory=WindowConfig)
    training: dict = field(default_factory=dict)  # data and recipe summary, free form
    metrics: dict = field(default_factory=dict)  # evaluation figures, free form
    export: dict = field(default_factory=dict)  # exporter versions, parity figures
    description: str = ""
    files: dict = field(default_factory=dict)  # bundle file name -> sha256 (empty: unchecked)

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise ValueError naming the first field that is out of range."""
        if self.format_version != FORMAT_VERSION:
            raise ValueError(
                f"model format version {self.format_version} is not supported by this "
                f"gesturegen (it reads version {FORMAT_VERSION}); re-export the model with "
                f"`gesturegen export` or upgrade gesturegen")
        if len(self.mean) != NUM_STATS or len(self.std) != NUM_STATS:
            raise ValueError(f"stats mean/std must have {NUM_STATS} values, "
                             f"got {len(self.mean)}/{len(self.std)}")
        if not np.all(np.isfinite(self.mean)) or not np.all(np.asarray(self.std) > 0):
            raise ValueError("stats mean must be finite and std positive")
        if self.template_kind not in TEMPLATE_KINDS:
            raise ValueError(f"template kind {self.template_kind!r} not one of {TEMPLATE_KINDS}")
        if self.model_kind not in MODEL_KINDS:
            raise ValueError(f"model kind {self.model_kind!r} not one of {MODEL_KINDS}")
        if self.quantize not in QUANTIZE_KINDS:
            raise ValueError(f"quantize {self.quantize!r} not one of {QUANTIZE_KINDS}")
        if self.seed_sampling not in SEED_SAMPLINGS:
            raise ValueError(f"seed sampling {self.seed_sampling!r} not one of {SEED_SAMPLINGS}")
        if self.template_kind != "none" and self.template_dim < 1:
            raise ValueError("a model with templates needs template_dim >= 1")
        if self.num_landmarks != 121 or self.layout != "openpose-137":
            raise ValueError(f"layout {self.layout}/{self.num_landmarks} is not supported")
        self._validate_ranges()
        self._validate_front_end()
        self._validate_window()
        bad = {k: v for k, v in self.files.items()
               if k not in BUNDLE_FILES or not isinstance(v, str) or not _SHA256.match(v)}
        if bad:
            raise ValueError(f"files: {sorted(bad)} must be bundle files "
                             f"({', '.join(BUNDLE_FILES)}) with 64-digit hex sha256 values")

    def _validate_ranges(self) -> None:
        mean, std = np.asarray(self.mean, np.float64), np.asarray(self.std, np.float64)
        if not np.all(np.abs(mean) <= MAX_PIXELS):  # NaN fails too
            raise ValueError(f"stats mean must be finite and within +-{MAX_PIXELS:g} px")
        if not np.all((std > 0) & (std <= MAX_PIXELS)):
            raise ValueError(f"stats std must be positive and at most {MAX_PIXELS:g} px")
        _check_range("stats scale_factor", self.scale_factor, 0, MAX_SCALE, low_open=True)
        for name, v in zip(("width", "height"), self.canvas):
            _check_range(f"canvas {name}", v, 16, MAX_CANVAS)
        for name, v in zip(("x", "y"), self.anchor):
            _check_range(f"anchor {name}", v, -MAX_PIXELS, MAX_PIXELS)
        if self.template_kind != "none":
            _check_range("template dim", self.template_dim, 1, MAX_TEMPLATE_DIM)
        if self.num_templates < 0:
            raise ValueError(f"template count must be >= 0, got {self.num_templates}")

    def _validate_front_end(self) -> None:
        """The runtime's audio front end is fixed: a bundle must ask for exactly that."""
        if self.sample_rate != frontend.SAMPLE_RATE:
            raise ValueError(f"sample_rate is {self.sample_rate} but the runtime's front end "
                             f"runs at {frontend.SAMPLE_RATE} Hz only; re-export the model")
        _check_range("fps", self.fps, 1, MAX_FPS)
        if self.fps != int(self.fps):
            raise ValueError(f"fps must be a whole number, got {self.fps}")
        fixed = MelConfig()
        for f in fields(MelConfig):
            if getattr(self.mel, f.name) != getattr(fixed, f.name):
                raise ValueError(f"mel.{f.name} is {getattr(self.mel, f.name)!r} but the "
                                 f"runtime's mel front end is fixed at "
                                 f"{getattr(fixed, f.name)!r}; this model needs another "
                                 f"front end")

    def _validate_window(self) -> None:
        w = self.window
        _check_range("window seconds", w.seconds, MIN_WINDOW_SECONDS, MAX_WINDOW_SECONDS)
        _check_range("window overlap", w.overlap, 0, w.seconds / 2, high_open=True)
        frames = round(w.seconds * self.fps)
        _check_range("window min_frames", w.min_frames, 1, frames)
        if int(w.min_frames) != w.min_frames:
            raise ValueError(f"window min_frames must be a whole number, got {w.min_frames}")
        if not isinstance(w.shut_lips, bool):
            raise ValueError(f"window shut_lips must be true or false, got {w.shut_lips!r}")

    @property
    def mean_2x121(self) -> np.ndarray:
        return np.asarray(self.mean, dtype=np.float32).reshape(2, 121)

    @property
    def std_2x121(self) -> np.ndarray:
        return np.asarray(self.std, dtype=np.float32).reshape(2, 121)

    def to_dict(self) -> dict:
        """The JSON layout of model.json (nested, stable key order)."""
        return {
            "format": FORMAT,
            "format_version": self.format_version,
            "name": self.name,
            "description": self.description,
            "sample_rate": self.sample_rate,
            "fps": self.fps,
            "mel": asdict(self.mel),
            "layout": self.layout,
            "num_landmarks": self.num_landmarks,
            "hierarchical": self.hierarchical,
            "stats": {"mean": [float(v) for v in self.mean], "std": [float(v) for v in self.std],
                      "scale_factor": float(self.scale_factor)},
            "canvas": {"width": int(self.canvas[0]), "height": int(self.canvas[1])},
            "anchor": {"x": float(self.anchor[0]), "y": float(self.anchor[1])},
            "template": {"kind": self.template_kind, "dim": self.template_dim,
                         "count": self.num_templates, "seed_sampling": self.seed_sampling},
            "preset": self.preset,
            "norm": self.norm,
            "quantize": self.quantize,
            "window": asdict(self.window),
            "model_kind": self.model_kind,
            **({"flow": self.flow} if self.model_kind == "flow" else {}),
            **_io_description(self.model_kind),
            "training": self.training,
            "metrics": self.metrics,
            "export": self.export,
            "files": dict(sorted(self.files.items())),
        }

    @classmethod
    def from_dict(cls, d: dict, source: str = "model.json") -> "ModelConfig":
        """Parse model.json's dict; ValueError naming `source` on a wrong format or version."""
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ValueError(f"{source}: not a gesturegen model config (format is "
                             f"{d.get('format') if isinstance(d, dict) else None!r}, "
                             f"expected {FORMAT!r})")
        version = d.get("format_version")
        if version != FORMAT_VERSION:
            raise ValueError(
                f"{source}: model format version {version} is not supported (this gesturegen "
                f"reads version {FORMAT_VERSION}); re-export the model with this version's "
                f"`gesturegen export`, or install the gesturegen version that wrote it")
        try:
            stats, tpl = d["stats"], d.get("template", {})
            return cls(
                name=d["name"], description=d.get("description", ""),
                mean=list(stats["mean"]), std=list(stats["std"]),
                scale_factor=float(stats.get("scale_factor", 1.0)),
                hierarchical=bool(d.get("hierarchical", True)), format_version=version,
                sample_rate=int(d.get("sample_rate", 16000)), fps=float(d.get("fps", 15.0)),
                mel=MelConfig(**d.get("mel", {})), layout=d.get("layout", "openpose-137"),
                num_landmarks=int(d.get("num_landmarks", 121)),
                canvas=(int(d["canvas"]["width"]), int(d["canvas"]["height"]))
                if "canvas" in d else (1280, 720),
                anchor=(float(d["anchor"]["x"]), float(d["anchor"]["y"]))
                if "anchor" in d else (640.0, 300.0),
                template_kind=tpl.get("kind", "none"), template_dim=int(tpl.get("dim", 0)),
                model_kind=d.get("model_kind", "generator"), flow=dict(d.get("flow", {})),
                num_templates=int(tpl.get("count", 0)),
                seed_sampling=tpl.get("seed_sampling", "normal"), preset=d.get("preset", "sdt"),
                norm=d.get("norm", "IN*"), quantize=d.get("quantize", "none"),
                window=WindowConfig(**d.get("window", {})), training=d.get("training", {}),
                metrics=d.get("metrics", {}), export=d.get("export", {}),
                files=dict(d.get("files", {})),
            )
        except (KeyError, TypeError, OverflowError) as e:
            raise ValueError(f"{source}: model config is missing or has a bad field: {e}") from e
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from e

    def save(self, path) -> None:
        """Write model.json atomically."""
        with atomic_path(path) as tmp:
            Path(tmp).write_text(json.dumps(self.to_dict(), indent=1) + "\n")

    @classmethod
    def load(cls, path) -> "ModelConfig":
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except FileNotFoundError as e:
            raise ValueError(f"{path}: no model config; a model folder needs {CONFIG_FILE}") from e
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: model config is not valid JSON ({e})") from e
        return cls.from_dict(d, source=str(path))


def _io_description(model_kind: str) -> dict:
    """model.json's `inputs` / `outputs`: what generator.onnx takes and gives."""
    if model_kind == "flow":
        return {"inputs": {"z": "float32 (1, 242), latent noise x temperature",
                           "cond": "float32 (1, C), previous poses then the audio window",
                           "h": "float32 (K, layers, 1, hidden)", "c": "the same"},
                "outputs": {"pose": "float32 (1, 242), normalized model space",
                            "h_out": "next h", "c_out": "next c"}}
    return {"inputs": {"mel": "float32 (1, n_mels, T), T = n_samples // hop_length + 1",
                       "template": "float32 (1, dim); absent when template kind is none",
                       "num_frames": "int64 (1,), F = floor(n_samples * fps / sample_rate)"},
            "outputs": {"poses": "float32 (1, F, 2, 121), normalized model space"}}


def _check_range(name: str, value, low, high, low_open=False, high_open=False) -> None:
    ok = isinstance(value, (int, float, np.number)) and math.isfinite(value) and (
        (value > low if low_open else value >= low) and (value < high if high_open else
                                                         value <= high))
    if not ok:
        lo, hi = "(" if low_open else "[", ")" if high_open else "]"
        raise ValueError(f"{name} is {value!r}, outside the range {lo}{low:g}, {high:g}{hi} "
                         f"the runtime supports")




def bundle_hashes(folder) -> dict:
    """{file name: sha256} of the bundle files present in `folder`, for model.json."""
    folder = Path(folder)
    return {name: file_sha256(folder / name) for name in BUNDLE_FILES
            if (folder / name).is_file()}


def check_hashes(folder, cfg: ModelConfig) -> None:
    """ValueError naming the first bundle file whose sha256 differs from model.json's record.

    Bundles written before hashes were recorded have none and are not checked. A file that
    is absent is not checked here: whether the model needs it is the runtime's question."""
    for name, want in cfg.files.items():
        path = Path(folder) / name
        if path.is_file() and cached_sha256(str(path), path.stat().st_mtime_ns) != want:
            raise ValueError(f"{path}: sha256 differs from the one {CONFIG_FILE} records; the "
                             f"file is damaged or was changed: copy or re-export the bundle")


def default_anchor(mean_global: np.ndarray, scale_factor: float,
                   canvas: tuple[int, int] = (1280, 720)) -> tuple[float, float]:
    """Neck position that centres the mean pose's box on the canvas.

    `mean_global` is the (2, 121) neck-relative mean pose in stored pixels (global form).
    """
    xy = np.asarray(mean_global, dtype=np.float64).reshape(2, 121) * scale_factor
    lo, hi = xy.min(axis=1), xy.max(axis=1)
    centre = (lo + hi) / 2
    return (round(float(canvas[0] / 2 - centre[0]), 2), round(float(canvas[1] / 2 - centre[1]), 2))
