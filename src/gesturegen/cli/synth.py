"""`gesturegen synth`, `batch` and `info`: speech to keypoints with a bundled or given model."""

from __future__ import annotations

from pathlib import Path

import click

from gesturegen.cli.options import parse_size

PROGRESS_SECONDS = 60  # s of audio above which synth shows a progress bar
FORMATS = ("json", "openpose", "npz", "mp4")


def _template_options(seed, template, template_mix, template_from, num_samples) -> dict:
    chosen = [name for name, v in (("--seed", seed), ("--template", template),
                                   ("--template-mix", template_mix),
                                   ("--template-from", template_from)) if v is not None]
    if len(chosen) > 1:
        raise click.UsageError(f"give one template option, got {' and '.join(chosen)}")
    if num_samples > 1 and chosen and chosen[0] != "--seed":
        raise click.UsageError(f"--num-samples > 1 draws templates from --seed; {chosen[0]} "
                               f"gives one fixed template")
    return {"template_index": template, "template_mix": template_mix,
            "template_from": template_from}


def _default_output(audio: Path) -> Path:
    return Path.cwd() / f"{audio.stem}.json"


@click.command()
@click.argument("audio", type=click.Path(path_type=Path))
@click.option("-o", "--output", type=click.Path(path_type=Path),
              help="Output: .json, .npz, .mp4, or a path without extension (OpenPose folder) "
                   "[default: <audio stem>.json in the current folder].")
@click.option("--model", default="default", show_default=True, metavar="NAME|DIR",
              help="Bundled model name or a model bundle folder.")
@click.option("--seed", type=click.IntRange(min=0), help="Sample the template from N(0, I) "
              "with this seed [default: 0].")
@click.option("--template", type=int, metavar="K", help="Use learned template K.")
@click.option("--template-mix", metavar="K:W,K:W",
              help="Weighted mix of learned templates (weights are normalised to sum 1).")
@click.option("--template-from", type=click.Path(path_type=Path), metavar="KEYPOINTS",
              help="Gesture like this keypoint clip (>= 64 frames; needs a VAE model).")
@click.option("--num-samples", type=click.IntRange(min=1), default=1, show_default=True,
              help="Write N variants <stem>_<k>.<ext>, k = 0..N-1 (seeds seed..seed+N-1).")
@click.option("--size", callback=parse_size, metavar="WxH",
              help="Canvas size of the output [default: the model's, 1280x720].")
@click.pass_context
def synth(ctx, audio, output, model, seed, template, template_mix, template_from,
          num_samples, size):
    """Make a gesture track for the speech in AUDIO."""
    from gesturegen.batch import numbered_path, write_output
    from gesturegen.runtime import load_model, read_wave
    from gesturegen.templates import TemplateError

    opts = _template_options(seed, template, template_mix, template_from, num_samples)
    quiet = (ctx.obj or {}).get("quiet", False)
    output = output or _default_output(audio)
    net = load_model(model)
    wave, name = read_wave(audio)
    progress = not quiet and len(wave) > PROGRESS_SECONDS * net.config.sample_rate
    base = 0 if seed is None else seed
    for k in range(num_samples):
        target = numbered_path(output, k) if num_samples > 1 else output
        sample_seed = base + k if not any(v is not None for v in opts.values()) else None
        try:
            keypoints, meta = net.synthesize(wave, seed=sample_seed, size=size,
                                             progress=progress, **opts)
        except TemplateError as e:
            raise click.UsageError(str(e)) from e
        meta["audio"]["file"] = name
        write_output(target, keypoints, meta, audio=wave)
        if not quiet:
            click.echo(f"wrote {target} ({len(keypoints)} frames)", err=True)


@click.command()
@click.argument("in_dir", type=click.Path(path_type=Path))
@click.option("-o", "--output", "out_dir", required=True, type=click.Path(path_type=Path),
              help="Output folder; subfolders of IN_DIR are mirrored.")
@click.option("--format", "fmt", type=click.Choice(FORMATS), default="json", show_default=True)
@click.option("--model", default="default", show_default=True, metavar="NAME|DIR")
@click.option("--jobs", "-j", type=click.IntRange(min=1), default=1, show_default=True,
              help="Parallel jobs, one onnxruntime thread each.")
@click.option("--overwrite", is_flag=True, help="Redo files whose output exists.")
@click.option("--glob", "pattern", metavar="PATTERN",
              help="Files to take, e.g. '**/*.wav' [default: all audio files].")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Base seed; each file's seed derives from it and its relative path.")
@click.option("--size", callback=parse_size, metavar="WxH", help="Output canvas size.")
@click.option("--cluster", metavar="ADDRESS|local",
              help="Run on a Ray cluster at ADDRESS, or 'local' to start one here (needs the "
                   "cluster extra; with --jobs N, N workers, else one per CPU).")
@click.pass_context
def batch(ctx, in_dir, out_dir, fmt, model, jobs, overwrite, pattern, seed, size, cluster):
    """Make gesture tracks for every audio file under IN_DIR."""
    from gesturegen.batch import run_batch

    quiet = (ctx.obj or {}).get("quiet", False)
    result = run_batch(in_dir, out_dir, model=model, fmt=fmt, jobs=jobs, overwrite=overwrite,
                       pattern=pattern, seed=seed, size=size, progress=not quiet,
                       cluster=cluster)
    click.echo(result.summary(), err=True)
    if result.interrupted:
        ctx.exit(result.interrupted)  # 130 after SIGINT, 143 after SIGTERM, as shells report
    if result.failed:
        ctx.exit(1)


def _describe(name: str, cfg, folder: Path) -> str:
    size = sum(p.stat().st_size for p in folder.iterdir() if p.is_file())
    tpl = (f"{cfg.template_kind} templates, dim {cfg.template_dim}, {cfg.num_templates} learned"
           if cfg.template_kind != "none" else "no template")
    lines = [f"{name}: preset {cfg.preset}, {tpl}, {cfg.quantize} weights, "
             f"{size / 1e6:.1f} MB"]
    if cfg.description:
        lines.append(f"  {cfg.description}")
    if cfg.training:
        lines.append("  training: " + ", ".join(f"{k}={v}" for k, v in cfg.training.items()
                                                  if not isinstance(v, (dict, list))))
    if cfg.metrics:
        lines.append("  metrics: " + ", ".join(
            f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
            for k, v in cfg.metrics.items() if not isinstance(v, (dict, list))))
    return "\n".join(lines)


@click.command()
@click.argument("model", required=False, metavar="[NAME|DIR]")
def info(model):
    """List the bundled models (or describe one model) and their configs."""
    from gesturegen.config import CONFIG_FILE, ModelConfig
    from gesturegen.runtime import MODELS_DIR, bundled_models, resolve_model_dir

    if model:
        folder = resolve_model_dir(model)
        click.echo(_describe(model, ModelConfig.load(folder / CONFIG_FILE), folder))
        return
    names = bundled_models()
    if not names:
        click.echo(f"no bundled models in {MODELS_DIR}")
    for name in names:
        folder = MODELS_DIR / name
        click.echo(_describe(name, ModelConfig.load(folder / CONFIG_FILE), folder))
