"""`gesturegen export` and `gesturegen import-sdt`: training runs or paper checkpoints -> bundles."""

from __future__ import annotations

import json
from pathlib import Path

import click

QUANTIZE = ("none", "int8", "bf16")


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
              help="Template VAE run to include (encoder enables --template-from).")
@click.option("--quantize", type=click.Choice(QUANTIZE), default="none", show_default=True,
              help="int8: static QDQ; bf16: bfloat16 weights, fp32 compute.")
@click.option("--force", is_flag=True, help="Write a quantized bundle even if it is more "
              "than 1 px (mean, 720p) off fp32.")
@click.option("--name", help="Model name in model.json [default: the output folder's name].")
@click.option("--checkpoint", type=click.Path(path_type=Path),
              help="Checkpoint file to export [default: the run's last.pt].")
@click.option("--metrics", "metrics_file", type=click.Path(path_type=Path),
              help="JSON object of evaluation figures to store in model.json.")
@click.pass_context
def export(ctx, run, output, vae_run, quantize, force, name, checkpoint, metrics_file):
    """Export training RUN as a model bundle (ONNX + model.json), checked against torch."""
    from gesturegen.train.export import export_run

    report = export_run(run, output, vae_run=vae_run, quantize=quantize, force=force,
                        name=name, checkpoint=checkpoint, metrics=_read_metrics(metrics_file))
    _report(output, report, (ctx.obj or {}).get("quiet", False))


@click.command(name="import-sdt")
@click.argument("ckpt", type=click.Path(path_type=Path))
@click.option("--speaker", required=True, help="Speaker name in speakers_stat.py, e.g. oliver.")
@click.option("--stats", "stats_file", required=True, type=click.Path(path_type=Path),
              metavar="SPEAKERS_STAT_PY",
              help="The reference's core/datasets/speakers_stat.py (read, not executed).")
@click.option("--vae", "vae_ckpt", type=click.Path(path_type=Path),
              help="The reference's pose2pose (template VAE) checkpoint.")
@click.option("-o", "--output", required=True, type=click.Path(path_type=Path))
@click.option("--hierarchical/--global-pose", default=True, show_default=True,
              help="The pose form the checkpoint was trained on (reference default: "
                   "hierarchical).")
@click.option("--name", help="Model name [default: sdt-<speaker>].")
@click.option("--quantize", type=click.Choice(QUANTIZE), default="none", show_default=True)
@click.option("--force", is_flag=True)
@click.pass_context
def import_sdt(ctx, ckpt, speaker, stats_file, vae_ckpt, output, hierarchical, name,
               quantize, force):
    """Convert a checkpoint released with the paper into a model bundle."""
    from gesturegen.train.import_sdt import import_sdt as run_import

    report = run_import(ckpt, speaker, stats_file, output, vae_ckpt=vae_ckpt,
                        hierarchical=hierarchical, name=name, quantize=quantize, force=force)
    _report(output, report, (ctx.obj or {}).get("quiet", False))
