"""Training in torch: the SDT models, the recipes, the run folder. The runtime never imports this."""

from __future__ import annotations

from gesturegen.train.models import (
    PRESETS,
    Generator,
    TemplateVAE,
    build_generator,
    build_template_vae,
    num_parameters,
    reference_key,
)

__all__ = [
    "PRESETS", "Generator", "TemplateVAE", "build_generator", "build_template_vae",
    "num_parameters", "reference_key", "load_run", "train",
]


def load_run(run_dir, checkpoint=None):
    """(config dict, model in eval mode, extras) of a run folder; see `gesturegen.train.runs`."""
    from gesturegen.train.runs import load_run as _load_run

    return _load_run(run_dir, checkpoint)


def train(options):
    """Run a recipe with a `TrainOptions`; see `gesturegen.train.loop`."""
    from gesturegen.train.loop import train as _train

    return _train(options)
