"""Training in torch: the SDT models, the recipes, the run folder. The runtime never imports this.

Names load lazily (PEP 562), so `gesturegen.train.options` (torch-free) imports without torch.
"""

from __future__ import annotations

import importlib

_LAZY = {  # public name -> module that defines it
    "PRESETS": "models", "Generator": "models", "TemplateVAE": "models",
    "build_generator": "models", "build_template_vae": "models", "num_parameters": "models",
    "reference_key": "models", "load_run": "runs", "train": "loop",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f"gesturegen.train.{_LAZY[name]}"), name)
    raise AttributeError(f"module 'gesturegen.train' has no attribute {name!r}")
