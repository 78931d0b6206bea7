"""Benchmarks compare against torch: say in one line what is missing, not with a traceback."""

from __future__ import annotations

import importlib.util
import sys

INSTALL = ("pip install torch --index-url https://download.pytorch.org/whl/cpu && "
           "pip install -e \".[train]\"")


def require(*modules: str) -> None:
    """Exit with one line naming the training extra if any of `modules` cannot be imported."""
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        sys.exit(f"{sys.argv[0]}: needs the training extra (missing {', '.join(missing)}); "
                 f"install it with: {INSTALL}")
