"""`gesturegen export` and `gesturegen import-sdt`: training runs or paper checkpoints -> bundles."""

from __future__ import annotations

import contextlib
import importlib
import json
import logging
from pathlib import Path

import click

from gesturegen.cli.options import is_quiet, verbosity

QUANTIZE = ("none", "int8", "bf16")
SEED_SAMPLINGS = ("normal", "fitted", "learned")  # config.SEED_SAMPLINGS, here for --help's speed
TRAIN_EXTRA = ("needs the training extra (torch, onnx): pip install 'gesturegen[train]'; for a "
               "CPU-only torch first run pip install torch --index-url "
               "https://download.pytorch.org/whl/cpu")


def train_module(name: str, what: str):
    """Import a gesturegen.train module, or say in one line that `what` needs the extra."""
    try:
        return importlib.import_module(name)
    except ModuleNotFoundError as e:
        if e.name and e.name.split(".")[0] in ("torch", "onnx", "onnxscript"):
            raise RuntimeError(f"{what} {TRAIN_EXTRA}") from e
        raise


def _check_bundle_output(out: Path) -> None:
    """Refuse an -o that cannot take a bundle now, before the slow conversion."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a folder; a model bundle is a folder")
    if out.is_dir() and any(out.iterdir()) and not (out / "model.json").is_file():
        raise ValueError(f"{out}: exists and is not a model bundle; choose a new folder")


class _EchoHandler(logging.Handler):
    """Log records as plain lines on click's stderr (which tests and pipes can capture)."""

    def emit(self, record):
        click.echo(self.format(record), err=True)


@contextlib.contextmanager
def _stages(quiet: bool):
    """Show the exporter's stage lines (ONNX export, parity, quantization) during one call."""
    logger = logging.getLogger("gesturegen.export")
    if quiet:
        yield
        return
    handler, level = _EchoHandler(), logger.level
    logger.addHandler(handler)
    logger.setLevel(logging.INFO)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)


def _report(out: Path, report: dict, quiet: bool) -> None:
    if quiet:
        return
    parity = report.get("parity", {}).get("max_abs_diff")
    line = f"wrote {out}"
    if parity:
        line += f" (onnxruntime vs torch: max abs diff {max(parity):.1e})"
    q = report.get("quantization")
    if q:
        line += f"; {q['kind']}: {q['mean_px']:.3f} px mean, {q['max_px']:.2f} px max at 720p"
    click.echo(line, err=True)


def _read_metrics(path):
    if path is None:
        return None
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: not a readable JSON file of metrics ({e})") from e
    if not isinstance(data, dict):
        raise ValueError(f"{path}: metrics must be a JSON object")
    return data


@click.command()
@click.argument("run", type=click.Path(path_type=Path))
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path),
              help="Bundle folder to write (replaced atomically if it is a bundle).")
@click.option("--vae", "vae_run", type=click.Path(path_type=Path),
              help="Template VAE run (recipe vae) to include: its encoder enables "
                   "--template-from, and an sdt-vae run needs it.")
@click.option("--quantize", type=click.Choice(QUANTIZE), default="none", show_default=True,
              help="int8: static QDQ; bf16: bfloat16 weights, fp32 compute.")
@click.option("--force", is_flag=True, help="Write a quantized bundle even if it is more "
              "than 1 px (mean, 720p) off fp32.")
@click.option("--name", help="Model name in model.json [default: the output folder's name].")
@click.option("--checkpoint", type=click.Path(path_type=Path),
              help="Checkpoint file to export [default: the run's last.pt].")
@click.option("--metrics", "metrics_file", type=click.Path(path_type=Path),
              help="JSON object of evaluation figures to store in model.json.")
@click.option("--seed-sampling", type=click.Choice(SEED_SAMPLINGS), default="normal",
              show_default=True, help="Where `--seed N` draws a template: N(0, I), a "
                                      "Gaussian fitted to the learned templates, or one of "
                                      "the learned templates themselves.")
@verbosity
@click.pass_context
def export(ctx, run, output, vae_run, quantize, force, name, checkpoint, metrics_file,
           seed_sampling):
    """Export training RUN as a model bundle (ONNX + model.json), checked against torch.

    Needs the training extra: pip install 'gesturegen[train]'."""
    _check_bundle_output(output)
    metrics = _read_metrics(metrics_file)
    export_run = train_module("gesturegen.train.export", "exporting").export_run
    quiet = is_quiet(ctx)
    with _stages(quiet):
        report = export_run(run, output, vae_run=vae_run, quantize=quantize, force=force,
                            name=name, checkpoint=checkpoint, metrics=metrics,
                            seed_sampling=seed_sampling)
    _report(output, report, quiet)


@click.command(name="import-sdt")
@click.argument("ckpt", type=click.Path(path_type=Path))
@click.option("--speaker", required=True, help="Speaker name in speakers_stat.py, e.g. oliver.")
@click.option("--stats", "stats_file", required=True, type=click.Path(path_type=Path),
              metavar="SPEAKERS_STAT_PY",
              help="The reference's core/datasets/speakers_stat.py (read, not executed).")
@click.option("--vae", "vae_ckpt", type=click.Path(path_type=Path),
              help="For an SDT-VAE checkpoint: the reference's pose2pose (template VAE) "
                   "checkpoint it was trained with; its mu are the templates. Not for SDT-BP.")
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path),
              help="Bundle folder to write (replaced if it is a bundle).")
@click.option("--config", "config_file", type=click.Path(dir_okay=False, path_type=Path),
              metavar="YAML", help="The reference config the checkpoint was trained with "
              "(e.g. configs/voice2pose_s2g.yaml); its HIERARCHICAL_POSE sets the pose form.")
@click.option("--hierarchical/--global-pose", default=None,
              help="The pose form the checkpoint was trained on [default: from --config, "
                   "else read off the checkpoint: global for the S2G config, else "
                   "hierarchical, the reference default].")
@click.option("--name", help="Model name [default: sdt-<speaker>].")
@click.option("--quantize", type=click.Choice(QUANTIZE), default="none", show_default=True,
              help="int8: static QDQ; bf16: bfloat16 weights, fp32 compute.")
@click.option("--force", is_flag=True, help="Write a quantized bundle even if it is more "
              "than 1 px (mean, 720p) off fp32.")
@verbosity
@click.pass_context
def import_sdt(ctx, ckpt, speaker, stats_file, vae_ckpt, output, config_file, hierarchical,
               name, quantize, force):
    """Convert a checkpoint released with the paper (github.com/ShenhanQian/
    SpeechDrivesTemplates) into a model bundle.

    Needs the training extra: pip install 'gesturegen[train]'."""
    _check_bundle_output(output)
    run_import = train_module("gesturegen.train.import_sdt", "converting a checkpoint").import_sdt
    quiet = is_quiet(ctx)
    with _stages(quiet):
        report = run_import(ckpt, speaker, stats_file, output, vae_ckpt=vae_ckpt,
                            hierarchical=hierarchical, name=name, quantize=quantize,
                            force=force, config=config_file)
    _report(output, report, quiet)
