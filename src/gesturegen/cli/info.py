"""`gesturegen info`: the models found (bundled, $GESTUREGEN_MODELS, the user data folder)."""

from __future__ import annotations

import os
from pathlib import Path

import click

from gesturegen.cli.options import verbosity


def _describe(name: str, cfg, folder: Path) -> str:
    from gesturegen.card import template_summary  # lazily, as the command's other imports

    size = sum(p.stat().st_size for p in folder.iterdir() if p.is_file())
    tpl = f"templates {template_summary(cfg)}"
    weights = "fp32" if cfg.quantize in (None, "none") else cfg.quantize
    lines = [f"{name}: preset {cfg.preset}, {tpl}, {weights} weights, {size / 1e6:.1f} MB",
             f"  in {folder}"]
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
@verbosity
def info(model):
    """List the models found (bundled, $GESTUREGEN_MODELS, the user data folder), or
    describe one model."""
    # lazily, as every command: --help stays fast
    from gesturegen.config import CONFIG_FILE, ModelConfig
    from gesturegen.registry import find_models, model_search_path, resolve_model_dir

    if model:
        folder = resolve_model_dir(model)
        click.echo(_describe(model, ModelConfig.load(folder / CONFIG_FILE), folder))
        return
    found = find_models()
    for name, folder in found:
        click.echo(_describe(name, ModelConfig.load(folder / CONFIG_FILE), folder))
    searched = os.pathsep.join(str(p) for p in model_search_path())
    click.echo(f"{len(found)} model(s) found; searched {searched}" if found
               else f"no models found; searched {searched}")
