"""gesturegen: speech audio to 2D co-speech gesture keypoints with learned templates.

The public API never imports torch; training lives in `gesturegen.train`.
"""

from __future__ import annotations

__version__ = "0.1.0"

__all__ = ["__version__", "load_model"]


def load_model(name_or_dir="default"):
    """Load a bundled model by name (e.g. "default") or a model bundle folder."""
    from gesturegen.runtime import load_model as _load_model

    return _load_model(name_or_dir)
