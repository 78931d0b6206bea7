"""`gesturegen batch`: a folder of audio to a folder of gesture tracks, resumable."""

from __future__ import annotations

from pathlib import Path

import click

from gesturegen.cli.options import FORMATS, is_quiet, parse_size, verbosity


@click.command()
@click.argument("in_dir", type=click.Path(path_type=Path))
@click.option("-o", "--output", "out_dir", required=True, type=click.Path(path_type=Path),
              help="Output folder; subfolders of IN_DIR are mirrored.")
@click.option("--format", "fmt", type=click.Choice(FORMATS), default="json", show_default=True,
              help="Output format of every file.")
@click.option("--model", default="default", show_default=True, metavar="NAME|DIR",
              help="Model name (see `gesturegen info`) or a model bundle folder.")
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
@verbosity
@click.pass_context
def batch(ctx, in_dir, out_dir, fmt, model, jobs, overwrite, pattern, seed, size, cluster):
    """Make gesture tracks for every audio file under IN_DIR."""
    from gesturegen.batch import run_batch  # lazily, as every command: --help stays fast

    quiet = is_quiet(ctx)
    result = run_batch(in_dir, out_dir, model=model, fmt=fmt, jobs=jobs, overwrite=overwrite,
                       pattern=pattern, seed=seed, size=size, progress=not quiet,
                       cluster=cluster)
    if not quiet or result.failed or result.interrupted:  # -q hides only good news
        click.echo(result.summary(), err=True)
    if result.interrupted:
        ctx.exit(result.interrupted)  # 130 after SIGINT, 143 after SIGTERM, as shells report
    if result.failed:
        ctx.exit(1)
