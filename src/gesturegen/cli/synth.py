"""`gesturegen synth`: speech to keypoints with a bundled or given model."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from gesturegen.cli import USER_ERRORS
from gesturegen.cli.options import FORMATS, is_quiet, parse_size, show_progress, verbosity

PROGRESS_SECONDS = 60  # s of audio above which synth shows a progress bar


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


def _plan(sources, output, fmt) -> list[tuple[str, object]]:
    """(AUDIO, target) pairs; a target is a Path or "-" (JSON on standard output)."""
    from gesturegen.formats import FORMAT_SUFFIX  # lazily, as every command: --help stays fast

    suffix = FORMAT_SUFFIX[fmt or "json"]
    if len(sources) > 1:
        if "-" in sources:
            raise click.UsageError("'-' (standard input) must be the only AUDIO")
        if output == "-":
            raise click.UsageError("-o - writes one JSON to standard output; with several "
                                   "AUDIO give a folder")
        folder = Path(output) if output else Path.cwd()
        if folder.suffix:
            raise click.BadParameter(f"with several AUDIO, -o names a folder (outputs are "
                                     f"<stem>{suffix or '/'} in it), got {output}",
                                     param_hint="-o/--output")
        targets = [folder / (Path(src).stem + suffix) for src in sources]
        dup = sorted({t.name for t in targets if targets.count(t) > 1})
        if dup:
            raise click.UsageError(f"several AUDIO would all write {dup[0]}; give files with "
                                   f"different names, or run them one at a time")
        return list(zip(sources, targets))
    src = sources[0]
    if output is None:
        target = "-" if src == "-" else Path.cwd() / (Path(src).stem + suffix)
    else:
        target = "-" if output == "-" else Path(output)
        if fmt and target != "-" and Path(target).suffix.lower() != suffix:
            raise click.UsageError(f"--format {fmt} disagrees with -o {output}; the format of "
                                   f"one output follows the -o extension")
    return [(src, target)]


def _check_target(src: str, target, num_samples: int) -> list:
    """Every output path of one AUDIO, checked before any work; refuses to replace the input."""
    from gesturegen.formats import OUTPUT_SUFFIXES, numbered_path  # lazily, as above

    if target == "-":
        if num_samples > 1:
            raise click.UsageError("-o - writes one JSON; --num-samples > 1 needs a file name")
        return ["-"]
    hint = "-o/--output"
    suffix = target.suffix.lower()
    if suffix not in OUTPUT_SUFFIXES:
        raise click.BadParameter(f"{target}: unknown output format {suffix!r}; use .json, .npz, "
                                 f".mp4, a path without extension (OpenPose folder) or - "
                                 f"(JSON on standard output)", param_hint=hint)
    if not suffix and target.name.startswith(".") and target.name[1:].lower() in (
            "json", "npz", "mp4"):
        raise click.BadParameter(f"{target.name!r} is a file name without a stem (it would "
                                 f"make a hidden OpenPose folder); write e.g. out{target.name}",
                                 param_hint=hint)
    targets = [numbered_path(target, k) for k in range(num_samples)] if num_samples > 1 else [
        target]
    for out in targets:
        if src != "-" and out.exists() and Path(src).exists() and os.path.samefile(src, out):
            raise click.BadParameter(f"{out} is the input AUDIO itself; choose another output",
                                     param_hint=hint)
        if out.exists() and out.is_dir() != (not suffix):
            kind = "a folder" if out.is_dir() else "a file"
            raise click.BadParameter(f"{out} exists and is {kind}; choose another output",
                                     param_hint=hint)
    return targets


@click.command()
@click.argument("audio", nargs=-1, required=True, metavar="AUDIO...")
@click.option("-o", "--output", metavar="PATH",
              help="Output: .json, .npz, .mp4, a path without extension (OpenPose folder), or "
                   "- (JSON on standard output). With several AUDIO: a folder for "
                   "<stem>.<format> files. An existing output is replaced (never the input) "
                   "[default: <audio stem>.json in the current folder; - for AUDIO -].")
@click.option("--format", "fmt", type=click.Choice(FORMATS),
              help="Output format when -o is a folder or not given [default: json].")
@click.option("--model", default="default", show_default=True, metavar="NAME|DIR",
              help="Model name (bundled, in $GESTUREGEN_MODELS or the user data folder; "
                   "see `gesturegen info`) or a model bundle folder.")
@click.option("--seed", type=click.IntRange(min=0),
              help="Draw the template with this seed, as the model's template.seed_sampling "
                   "says: one of its learned templates, a Gaussian fitted to them, or "
                   "N(0, I) [default: 0].")
@click.option("--template", type=int, metavar="K", help="Use learned template K.")
@click.option("--template-mix", metavar="K:W,K:W",
              help="Weighted mix of learned templates (weights are normalised to sum 1).")
@click.option("--template-from", type=click.Path(path_type=Path), metavar="KEYPOINTS",
              help="Gesture like this keypoint clip (>= 64 frames; needs a VAE model). "
                   "The clip is taken relative to its neck and rescaled to the model's "
                   "shoulder width, so its canvas size does not matter (no --canvas).")
@click.option("--num-samples", type=click.IntRange(min=1), default=1, show_default=True,
              help="Write N variants <stem>_<k>.<ext>, k = 0..N-1 (seeds seed..seed+N-1).")
@click.option("--size", callback=parse_size, metavar="WxH",
              help="Canvas size of the output [default: the model's, 1280x720].")
@click.option("--temperature", type=click.FloatRange(min=0), default=None,
              help="Flow models (moglow): scale of the latent noise the seed draws "
                   "[default: the model's, 1.0].")
@verbosity
@click.pass_context
def synth(ctx, audio, output, fmt, model, seed, template, template_mix, template_from,
          num_samples, size, temperature):
    """Make a gesture track for the speech in each AUDIO (any audio or video file ffmpeg
    decodes; - reads standard input)."""
    from gesturegen.runtime import load_model  # lazily, as every command: --help stays fast
    from gesturegen.templates import TemplateError

    opts = _template_options(seed, template, template_mix, template_from, num_samples)
    plan = [(src, _check_target(src, target, num_samples))
            for src, target in _plan(audio, output, fmt)]
    loaded = load_model(model)
    if temperature is not None and loaded.flow is None:
        raise click.UsageError(f"--temperature: model {model!r} is not a flow; it takes none")
    try:  # every template option is checked once, before any audio is read
        loaded.resolve_template(**opts)
    except TemplateError as e:
        raise click.UsageError(str(e)) from e
    failed = []
    for src, targets in plan:
        try:
            _synth_one(ctx, loaded, src, targets, seed, size, opts, temperature)
        except USER_ERRORS as e:
            if len(plan) == 1:
                raise
            failed.append(src)
            click.echo(f"error: {src}: {' '.join(str(e).split())}", err=True)
    if failed:
        click.echo(f"{len(plan) - len(failed)} of {len(plan)} AUDIO done; failed: "
                   f"{', '.join(failed)}", err=True)
        ctx.exit(1)


def _synth_one(ctx, loaded, src: str, targets: list, seed, size, opts: dict,
               temperature=None) -> None:
    import gesturegen  # lazily, as above
    from gesturegen.audio import read_wave

    wave, name = read_wave(src)
    long_audio = len(wave) > PROGRESS_SECONDS * loaded.config.sample_rate
    base = 0 if seed is None else seed
    for k, target in enumerate(targets):
        sample_seed = base + k if not any(v is not None for v in opts.values()) else None
        keypoints, meta = loaded.synthesize(wave, seed=sample_seed, size=size,
                                         progress=show_progress(ctx) and long_audio,
                                         temperature=temperature, **opts)
        meta["audio"]["file"] = name
        existed = target != "-" and Path(target).exists()
        try:
            gesturegen.save(target, keypoints, meta, audio=wave, progress=show_progress(ctx))
        except BrokenPipeError:  # `synth a.wav -o - | head`: the reader left; that is fine
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
            return
        if not is_quiet(ctx):
            where = "standard output" if target == "-" else target
            verb = "replaced" if existed else "wrote"
            click.echo(f"{verb} {where} ({len(keypoints)} frames)", err=True)
