"""`gesturegen evaluate` (the metrics table) and `gesturegen templates` (template-space plots)."""

from __future__ import annotations

import contextlib
import tempfile
from pathlib import Path

import click

from gesturegen.cli.options import verbosity

from gesturegen.cli.export import train_module
from gesturegen.config import CONFIG_FILE
from gesturegen.eval.evaluate import DEFAULT_MAX_CLIPS, DEFAULT_SAMPLES, TEMPLATE_MODES
from gesturegen.train.options import RUN_CONFIG

SPLITS = ["train", "dev", "val", "test"]


def _as_bundle(spec, workdir: str):
    """`spec` itself, or for a training run folder the bundle it is exported to under
    `workdir` first (as `gesturegen export` does; needs the train extra)."""
    if spec is None:
        return None
    path = Path(spec)
    if (path / CONFIG_FILE).is_file() or not (path / RUN_CONFIG).is_file():
        return spec
    export = train_module("gesturegen.train.export", f"{spec}: evaluating a training run")
    out = Path(workdir) / path.name
    export.export_run(path, out)
    return str(out)


@contextlib.contextmanager
def _workdir():
    with tempfile.TemporaryDirectory(prefix="gg-eval-") as work:
        yield work


@click.command()
@click.option("--model", "models", multiple=True, required=True, metavar="BUNDLE|RUN|NAME",
              help="Model to evaluate: a bundle folder, a training run folder (exported on the "
                   "fly, needs torch) or a bundled name. Repeat for one row per model.")
@click.option("--data", "data_dir", required=True, type=click.Path(exists=True, file_okay=False),
              help="Speaker folder of an SDT-layout dataset (processed_137.csv, stats.json).")
@click.option("--split", default="test", show_default=True, type=click.Choice(SPLITS),
              help="Which clips of the dataset (the CSV's dataset column).")
@click.option("--vae", default=None, metavar="BUNDLE|RUN|NAME",
              help="Model whose template encoder is FTD's extractor (default: the first "
                   "--model that has one). FTD values from different VAEs are not comparable.")
@click.option("--samples", default=DEFAULT_SAMPLES, show_default=True, type=click.IntRange(1, 50),
              help="Generations per clip (2 or more gives sample diversity).")
@click.option("--max-clips", default=DEFAULT_MAX_CLIPS, show_default=True, type=click.IntRange(0),
              help="Evenly spaced clips of the split to evaluate; 0 = all.")
@click.option("--template-mode", default="train", show_default=True,
              type=click.Choice(TEMPLATE_MODES),
              help="train: a random learned template per clip (the reference's test setting); "
                   "normal: N(0, I) draws; gt: the VAE code of the ground-truth clip.")
@click.option("--seed", default=0, show_default=True, type=int,
              help="Seed of the template draws and clip choice: same seed, same numbers.")
@click.option("-o", "--output", default="results.json", show_default=True, type=click.Path(),
              help="JSON results; a CSV of the table is written beside it.")
@verbosity
@click.pass_context
def evaluate(ctx, models, data_dir, split, vae, samples, max_clips, template_mode, seed, output):
    """Score models on a speaker's clips: L2, E_lip, FTD (paper), BC, L1div, diversity, jitter."""
    from gesturegen.eval.evaluate import evaluate as run_evaluation  # lazily, as every command
    from gesturegen.eval.table import format_table, write_results

    quiet = (ctx.obj or {}).get("quiet", False)
    with _workdir() as work:
        bundles = [_as_bundle(m, work) for m in models]
        result = run_evaluation(bundles, data_dir, split=split, vae=_as_bundle(vae, work),
                                samples=samples, max_clips=max_clips or None, seed=seed,
                                template_mode=template_mode, progress=not quiet,
                                specs=list(models))
    click.echo(format_table(result))
    json_path, csv_path = write_results(result, output)
    if not quiet:
        click.echo(f"wrote {json_path} and {csv_path}", err=True)


@click.command()
@click.argument("model", metavar="MODEL")
@click.option("--plot", type=click.Path(dir_okay=False), default=None,
              help="PNG: PCA scatter of the learned templates (and, with --data, of ground-truth "
                   "against generated clips encoded by the VAE).")
@click.option("--data", "data_dir", type=click.Path(exists=True, file_okay=False), default=None,
              help="Speaker folder whose clips are encoded for the second panel.")
@click.option("--split", default="test", show_default=True, type=click.Choice(SPLITS),
              help="Which clips of the dataset (the CSV's dataset column).")
@click.option("--max-clips", default=DEFAULT_MAX_CLIPS, show_default=True, type=click.IntRange(0),
              help="Evenly spaced clips of the split to encode; 0 = all.")
@click.option("--decode", type=click.Path(dir_okay=False), default=None,
              help="PNG contact sheet: the VAE decoder's gestures for the top PCA directions of "
                   "the templates (+) and their opposites (-).")
@click.option("--directions", default=3, show_default=True, type=click.IntRange(1, 8),
              help="Principal directions of the template space decoded in --decode.")
@click.option("--vae", default=None, metavar="BUNDLE|RUN|NAME",
              help="Model whose template VAE encodes and decodes (default: MODEL's own).")
@click.option("--seed", default=0, show_default=True, type=int,
              help="Seed of the template draws and clip choice: same seed, same numbers.")
@verbosity
@click.pass_context
def templates(ctx, model, plot, data_dir, split, max_clips, decode, directions, vae, seed):
    """Pictures of a model's template space (the paper's PCA and semantic-symmetry figures)."""
    if plot is None and decode is None:
        raise click.UsageError("give --plot PNG, --decode PNG or both")
    from gesturegen.eval import plots  # lazily, as every command: --help stays fast

    quiet = (ctx.obj or {}).get("quiet", False)
    with _workdir() as work:
        _plots(plots, _as_bundle(model, work), plot, data_dir, split, max_clips, decode,
               directions, _as_bundle(vae, work), seed, quiet)


def _plots(plots, model, plot, data_dir, split, max_clips, decode, directions, vae, seed,
           quiet) -> None:
    if plot is not None:
        out = plots.template_plot(model, plot, data_dir=data_dir, split=split,
                                  max_clips=max_clips or None, vae=vae, seed=seed)
        if not quiet:
            click.echo(f"wrote {out['path']}: {out['summary']}", err=True)
    if decode is not None:
        out = plots.decode_sheet(model, decode, directions=directions, vae=vae)
        if not quiet:
            click.echo(f"wrote {out['path']}: {out['summary']}", err=True)

