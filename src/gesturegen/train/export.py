"""Torch -> model bundle: ONNX export (dynamo, opset 18), parity check, model.json.

The generator graph takes `num_frames` as an int64 (1,) tensor: inside the graph it becomes a
symbolic int (`.item()` under torch.export) that sizes the audio encoder's bilinear resize to
(1, F) and the output reshape, so every length gives exactly F = floor(n * 15 / 16000)
frames (the mel length alone gives one frame too few for lengths not a multiple of 160).
"""

from __future__ import annotations

import logging
import os
import shutil
from pathlib import Path

import numpy as np
import torch
from torch import nn

from gesturegen.config import (CONFIG_FILE, DECODER_FILE, ENCODER_FILE, FTD_ENCODER_FILE,
                               GENERATOR_FILE, TEMPLATES_FILE, ModelConfig, WindowConfig,
                               bundle_hashes, default_anchor)
from gesturegen.card import model_card
from gesturegen.files import replace_dir, temp_name
from gesturegen.sessions import cached_sha256, session_options, write_optimized
from gesturegen.skeleton import to_global
from gesturegen.train.flow_export import write_flow_graphs
from gesturegen.train.onnx_check import (EXPORT_FRAMES, OPSET, PARITY_TOL, example_mel,
                                         onnx_export, onnx_export_traced, parity, parity_limit,
                                         vae_parity)
from gesturegen.train.quantize import quantize_in_place
from gesturegen.train.runs import is_bundle, load_run, read_config, read_metrics

# Shortest num_frames the graph is exported for: the runtime pads shorter audio to a 64-frame
# clip, and promising torch.export as much lets it prove every UNet level (down to F / 32)
# is longer than 1, which instance norm over time (--norm IN) needs.
MIN_GRAPH_FRAMES = 64

# Windows for a trained model's bundle. Shorter ones move more on real speech (the audio
# encoder's instance norms then see statistics nearer its 4.27-s training clips): wrist
# speed 2.65 / 2.88 / 3.20 % SW per frame at 30 / 8 / 4.27 s on a 112-s recording. But
# a window of mostly quiet audio normalised on its own opens the mouth in pauses (lips shut
# in 59 % of silent frames at 4.27 s, 84 % at 12 s, 80 % at 30 s): docs/results.md (j).
TRAINED_WINDOW_SECONDS = 12.0
# Our recipes train on quiet clips, which teach a shut mouth on silence alone; a bundle of
# theirs renders pauses this long as silence (docs/results.md (m)) and shuts the lips in the
# silent frames between words, which they leave part-open (gesturegen.lips).
TRAINED_PAUSE_SECONDS = 2.5

log = logging.getLogger("gesturegen.export")


class GeneratorGraph(nn.Module):
    """(mel (1, 80, T), template (1, D), num_frames int64 (1,)) -> poses (1, F, 2, 121)."""

    def __init__(self, generator: nn.Module):
        super().__init__()
        self.generator = generator
        self.has_template = bool(getattr(generator, "template_dim", 0))

    def forward(self, mel, template, num_frames):
        n = num_frames.reshape(-1)[0].item()
        torch._check(n >= MIN_GRAPH_FRAMES)  # a valid length for every UNet level and norm
        return self.generator(mel, n, template if self.has_template else None)


class GeneratorGraphNoTemplate(nn.Module):
    """The regression generator: (mel, num_frames) -> poses."""

    def __init__(self, generator: nn.Module):
        super().__init__()
        self.generator = generator

    def forward(self, mel, num_frames):
        n = num_frames.reshape(-1)[0].item()
        torch._check(n >= MIN_GRAPH_FRAMES)
        return self.generator(mel, n, None)


class GeneratorGraphTraced(nn.Module):
    """(mel, num_frames) -> poses for the TorchScript exporter: num_frames stays a tensor."""

    def __init__(self, generator: nn.Module):
        super().__init__()
        self.generator = generator

    def forward(self, mel, num_frames):
        return self.generator(mel, num_frames.reshape(-1)[0], None)


class EncoderGraph(nn.Module):
    def __init__(self, vae):
        super().__init__()
        self.encoder = vae.encoder

    def forward(self, poses):
        return self.encoder(poses)


def export_generator(generator: nn.Module, path) -> None:
    """Write generator.onnx with a dynamic mel length and the num_frames input."""
    generator = generator.eval()
    if getattr(generator, "exporter", "dynamo") == "torchscript":  # no template input
        nf = torch.tensor([EXPORT_FRAMES], dtype=torch.int64)
        onnx_export_traced(GeneratorGraphTraced(generator).eval(), (example_mel(), nf), path,
                            ["mel", "num_frames"], ["poses"],
                            {"mel": {2: "T"}, "poses": {1: "F"}})
        return
    time_dim = torch.export.Dim("T", min=24)  # 24 mel frames: the audio encoder's minimum
    mel = example_mel()
    nf = torch.tensor([EXPORT_FRAMES], dtype=torch.int64)
    if getattr(generator, "template_dim", 0):
        tpl = torch.zeros(1, generator.template_dim)
        onnx_export(GeneratorGraph(generator), (mel, tpl, nf), path,
                     ["mel", "template", "num_frames"], ["poses"],
                     {"mel": {2: time_dim}, "template": None, "num_frames": None})
    else:
        onnx_export(GeneratorGraphNoTemplate(generator), (mel, nf), path,
                     ["mel", "num_frames"], ["poses"], {"mel": {2: time_dim}, "num_frames": None})


def export_vae(vae: nn.Module, folder, decoder: bool = True,
               encoder_file: str = ENCODER_FILE) -> None:
    """template_encoder.onnx (poses -> mu, logvar) and template_decoder.onnx (code -> poses)."""
    vae = vae.eval()
    batch = torch.export.Dim("B", min=1, max=4096)
    poses = torch.zeros(2, EXPORT_FRAMES, 2, 121)
    onnx_export(EncoderGraph(vae), (poses,), Path(folder) / encoder_file, ["poses"],
                 ["mu", "logvar"], {"poses": {0: batch}})
    if not decoder:
        return
    code = torch.zeros(2, vae.code_dim)
    onnx_export(vae.decoder, (code,), Path(folder) / DECODER_FILE, ["code"], ["poses"],
                 {"code": {0: batch}})


def _replace_dir(tmp: Path, out: Path) -> None:
    """Swap the finished temp folder in for `out` (an earlier bundle is replaced)."""
    if out.exists() and not (out / CONFIG_FILE).is_file() and any(out.iterdir()):
        raise ValueError(f"{out}: exists and is not a model bundle; choose a new folder")
    replace_dir(tmp, out)


def write_bundle(out_dir, generator: nn.Module, cfg: ModelConfig, vae=None, templates=None,
                 quantize: str = "none", force: bool = False, check: bool = True,
                 vae_decoder: bool = True, graphs=None, ftd_encoder=None) -> dict:
    """Export everything into a temp folder beside `out_dir`, check it, then rename it in.

    `graphs(folder, model, cfg, check) -> report` replaces the one-pass generator graph.
    `ftd_encoder` (a TemplateVAE, encoder only) becomes ftd_encoder.onnx: FTD's feature
    extractor, never a template encoder.

    Returns the export report (parity figures, quantization error) also stored in model.json.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a folder; a model bundle is a folder")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name(out, "tmp")
    tmp.mkdir()
    try:
        report = _fill_bundle(tmp, generator, cfg, vae, templates, quantize, force, check,
                              vae_decoder, graphs, ftd_encoder)
        _replace_dir(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return report


def _generator_graph(tmp: Path, generator, check: bool) -> dict:
    """generator.onnx of a one-pass generator, and its parity figures."""
    gen_path = tmp / GENERATOR_FILE
    log.info("exporting the generator to ONNX (the slow stage)")
    export_generator(generator, gen_path)
    report = {"opset": OPSET, "torch": torch.__version__,
              "exporter": "torch.onnx " + getattr(generator, "exporter", "dynamo")}
    if check:
        p = parity(generator, gen_path)
        report["parity"] = p
        worst, limit = max(p["max_abs_diff"]), parity_limit(p)
        log.info("parity torch vs onnxruntime (fp32): max abs diff %.2e", worst)
        if worst > limit:
            raise RuntimeError(f"export parity check failed: onnxruntime differs from torch by "
                               f"{worst:.2e} > {limit:.2e} (normalized poses)")
    return report


def _fill_bundle(tmp: Path, generator, cfg, vae, templates, quantize, force, check,
                 vae_decoder=True, graphs=None, ftd_encoder=None) -> dict:
    generator = generator.eval()
    if graphs is not None:  # a model that writes its own graphs (a flow: step + features)
        report = graphs(tmp, generator, cfg, check)
    else:
        report = _generator_graph(tmp, generator, check)
    if vae is not None:
        log.info("exporting the template VAE")
        export_vae(vae, tmp, decoder=vae_decoder)
        if check:
            report["vae_parity_max_abs_diff"] = worst = vae_parity(vae, tmp)
            if worst > PARITY_TOL:
                raise RuntimeError(f"template VAE export parity check failed: onnxruntime "
                                   f"differs from torch by {worst:.2e} > {PARITY_TOL:g}")
    if ftd_encoder is not None:
        report["ftd_encoder"] = _ftd_encoder(tmp, ftd_encoder, check)
    if templates is not None:
        rows = np.asarray(templates, dtype=np.float32)
        if rows.ndim != 2:
            raise ValueError(f"templates must be (N, D), got {rows.shape}; frame-wise "
                             f"templates are not supported by the runtime")
        with open(tmp / TEMPLATES_FILE, "wb") as f:
            np.save(f, rows)
        cfg.num_templates = len(rows)
    cfg.quantize = quantize
    if quantize != "none":
        log.info("quantizing the generator (%s)", quantize)
        report["quantization"] = quantize_in_place(tmp / GENERATOR_FILE, cfg, quantize, force)
    write_optimized_generator(tmp / GENERATOR_FILE)
    cfg.export = report
    cfg.files = bundle_hashes(tmp)  # checked at every load
    cfg.save(tmp / CONFIG_FILE)
    sizes = {p.name: p.stat().st_size for p in tmp.iterdir()}
    (tmp / "README.md").write_text(model_card(cfg, sizes))
    return report


def _ftd_encoder(tmp: Path, encoder, check: bool) -> dict:
    """ftd_encoder.onnx (FTD's feature extractor) and its record for model.json."""
    log.info("exporting the FTD pose encoder")
    export_vae(encoder, tmp, decoder=False, encoder_file=FTD_ENCODER_FILE)
    record = {"file": FTD_ENCODER_FILE, "code_dim": int(encoder.code_dim),
              "use": "FTD feature extractor only (not a template encoder)"}
    if check:
        record["parity_max_abs_diff"] = worst = vae_parity(encoder, tmp,
                                                           encoder_file=FTD_ENCODER_FILE)
        if worst > PARITY_TOL:
            raise RuntimeError(f"FTD encoder export parity check failed: onnxruntime differs "
                               f"from torch by {worst:.2e} > {PARITY_TOL:g}")
    return record


def write_optimized_generator(gen_path: Path) -> Path:
    """Save onnxruntime's level-ALL optimised generator beside it, so sessions on a CPU like
    this one start without re-optimising (see gesturegen.sessions)."""
    sha = cached_sha256(str(gen_path), gen_path.stat().st_mtime_ns)
    return write_optimized(gen_path, session_options(None), sha)


def _run_summary(run_dir, config: dict, extras: dict) -> tuple[dict, dict]:
    """training and metrics entries of model.json from a run folder."""
    try:
        records = read_metrics(run_dir)
    except (OSError, ValueError):
        records = []
    step = extras.get("step")
    upto = [r for r in records if step is None or r.get("step", 0) <= step]  # the exported one
    steps = [r for r in upto if "time" in r]
    vals = [r for r in upto if "val_l1" in r]
    stats = config.get("stats") or {}
    options = config.get("options") or {}
    training = {
        "recipe": config.get("recipe"), "preset": config.get("preset"),
        "steps": step if step is not None else (steps[-1].get("step") if steps else None),
        "num_parameters": config.get("num_parameters"),
        "wall_time_s": steps[-1]["time"] if steps else None,
        "speaker": stats.get("speaker"),
        "data": os.path.basename(str((config.get("data") or {}).get("path", ""))),
        "num_train_clips": (config.get("data") or {}).get("num_train"),
        "seed": config.get("seed"),
    }
    if options.get("motion_gan"):
        training["discriminator"] = {"weight": options["motion_gan"],
                                     "on": options.get("gan_on", "motion"),
                                     "hears_audio": bool(options.get("gan_audio"))}
    if options.get("init"):  # fine-tuned: say what it started from (the step of its weights:
        # the init run's last checkpoint then, not its last logged step)
        init = options["init"]
        bundle = is_bundle(init)
        try:
            first = (ModelConfig.load(os.path.join(init, CONFIG_FILE)).training or {}
                     if bundle else _run_summary(init, read_config(init),
                                                 {"step": config.get("init_step")})[0])
        except (OSError, ValueError, KeyError):
            first = {}
        training["init"] = {"model" if bundle else "run": os.path.basename(os.path.normpath(init)),
                            **{k: first.get(k) for k in ("recipe", "steps", "wall_time_s",
                                                           "discriminator") if first.get(k)}}
    metrics = {"val_l1": vals[-1]["val_l1"]} if vals else {}
    return training, metrics


def _init_words(init: dict) -> str:
    """' after N steps of run R' (or 'of model M'): where a fine-tune started."""
    kind = "model" if "model" in init else "run"
    return f" after {init.get('steps')} steps of {kind} {init[kind]}"


def config_from_run(config: dict, name: str, training: dict, metrics: dict) -> ModelConfig:
    """ModelConfig of a training run's config.json (stats, template kind, preset)."""
    hier = bool(config.get("hierarchical", True))
    stats = config.get("stats") or {}
    part = stats.get("hierarchical" if hier else "relative", stats)
    if "mean" not in part or "std" not in part:
        raise ValueError("run config.json has no pose statistics (stats.mean/std); "
                         "was it written by `gesturegen train`?")
    scale = float(stats.get("scale_factor", 1.0))
    mean = np.asarray(part["mean"], dtype=np.float32).reshape(2, 121)
    kind = config["template"]["kind"]
    return ModelConfig(
        name=name, mean=list(map(float, part["mean"])), std=list(map(float, part["std"])),
        scale_factor=scale, hierarchical=hier,
        anchor=default_anchor(to_global(mean) if hier else mean, scale),
        template_kind=kind, template_dim=int(config["template"]["dim"]) if kind != "none" else 0,
        preset=config.get("preset", "sdt"), norm=config.get("norm", "IN*"),
        description=f"{config.get('recipe')} generator (preset {config.get('preset')}) "
                    f"trained on speaker {training.get('speaker')}, "
                    f"{training.get('num_train_clips')} clips, {training.get('steps')} steps"
                    + (_init_words(training["init"]) if "init" in training else ""),
        window=WindowConfig(seconds=TRAINED_WINDOW_SECONDS, pause_seconds=TRAINED_PAUSE_SECONDS,
                            shut_lips=True),
        training=training, metrics=metrics)


def export_run(run_dir, out_dir, vae_run=None, quantize: str = "none", force: bool = False,
               name: str | None = None, checkpoint=None, metrics: dict | None = None,
               seed_sampling: str = "normal") -> dict:
    """A generator training run (+ its or another run's template VAE) -> model bundle;
    `seed_sampling` says where the bundle draws a seed's template (config.SEED_SAMPLINGS)."""
    config, model, extras = load_run(run_dir, checkpoint)
    if config["model"]["kind"] == "vae":
        raise ValueError(f"{run_dir}: is a template VAE run; export a generator run and give "
                         f"this one with --vae")
    kind = config["template"]["kind"]
    if kind not in ("bp", "vae", "none"):
        raise ValueError(f"{run_dir}: template kind {kind!r} (frame-wise templates) cannot be "
                         f"exported; the runtime takes one template per clip")
    vae = extras.get("vae")
    if vae_run is not None:
        vcfg, vae, _ = load_run(vae_run)
        if vcfg["model"]["kind"] != "vae":
            raise ValueError(f"--vae {vae_run}: is not a template VAE run (recipe vae)")
        if kind != "none" and vae.code_dim != model.template_dim:
            raise ValueError(f"--vae {vae_run}: code dim {vae.code_dim} differs from the "
                             f"generator's template dim {model.template_dim}")
        # model.json holds one pose form and one set of statistics for every graph in it.
        if (bool(vcfg.get("hierarchical", True)) != bool(config.get("hierarchical", True))
                or vcfg.get("stats") != config.get("stats")):
            raise ValueError(f"--vae {vae_run}: sees poses in another form or with other "
                             f"speaker statistics than {run_dir}; train both on the same "
                             f"dataset with the same --global-pose setting")
    if kind == "vae" and vae is None:
        raise ValueError(f"{run_dir}: an sdt-vae run without its VAE; give it with --vae RUN")
    training, run_metrics = _run_summary(run_dir, config, extras)
    cfg = config_from_run(config, name or Path(out_dir).name, training,
                          dict(run_metrics, **(metrics or {})))
    if seed_sampling != "normal" and (kind == "none" or extras.get("templates") is None):
        raise ValueError(f"{run_dir}: has no learned templates to draw seeds from; export it "
                         f"with --seed-sampling normal")
    cfg.seed_sampling = seed_sampling
    graphs = None
    if config["model"]["kind"] == "moglow":
        if quantize != "none":
            raise ValueError(f"{run_dir}: a flow (moglow) bundle is exported in fp32 only; "
                             f"drop --quantize")
        graphs = write_flow_graphs
    return write_bundle(out_dir, model, cfg, vae=vae, templates=extras.get("templates"),
                        quantize=quantize, force=force, graphs=graphs)
