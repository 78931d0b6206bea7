"""Where model bundles are found by name: bundled, $GESTUREGEN_MODELS, the user data folder."""

from __future__ import annotations

import os
import sys
from pathlib import Path

from gesturegen.config import CONFIG_FILE

MODELS_DIR = Path(__file__).parent / "models"  # bundled models, one folder each
MODELS_ENV = "GESTUREGEN_MODELS"  # extra folders of bundles, os.pathsep-separated

__all__ = ["MODELS_DIR", "MODELS_ENV", "bundled_models", "user_models_dir", "model_search_path",
           "find_models", "resolve_model_dir"]


def bundled_models() -> list[str]:
    """Names of the models shipped inside the package."""
    if not MODELS_DIR.is_dir():
        return []
    return sorted(p.name for p in MODELS_DIR.iterdir() if (p / CONFIG_FILE).is_file())


def user_models_dir() -> Path:
    """The per-user folder for installed bundles (the platform's user data folder)."""
    if sys.platform == "win32":
        base = Path(os.environ.get("LOCALAPPDATA") or Path.home() / "AppData" / "Local")
    elif sys.platform == "darwin":
        base = Path.home() / "Library" / "Application Support"
    else:
        base = Path(os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share")
    return base / "gesturegen" / "models"


def model_search_path() -> list[Path]:
    """Folders searched for a model name, in order: the bundled models, each folder in
    $GESTUREGEN_MODELS (os.pathsep-separated), then the user data folder."""
    extra = [Path(p).expanduser() for p in os.environ.get(MODELS_ENV, "").split(os.pathsep) if p]
    return [MODELS_DIR, *extra, user_models_dir()]


def find_models() -> list[tuple[str, Path]]:
    """(name, folder) of every bundle on the search path; the first of a name wins."""
    found = {}
    for root in model_search_path():
        if not root.is_dir():
            continue
        for p in sorted(root.iterdir()):
            if p.name not in found and (p / CONFIG_FILE).is_file():
                found[p.name] = p
    return list(found.items())


def is_model_name(text: str) -> bool:
    """A bare name (no path separator): looked up on the search path before any folder."""
    return os.sep not in text and "/" not in text


def resolve_model_dir(name_or_dir) -> Path:
    """A model name on the search path or a folder -> the bundle folder; ValueError listing
    the known names and where they were looked for."""
    text = os.fspath(name_or_dir)
    if is_model_name(text):
        for root in model_search_path():  # a known name wins over a same-named folder here
            if (root / text / CONFIG_FILE).is_file():
                return (root / text).resolve()
    path = Path(text).expanduser()
    if path.is_dir():
        return path.resolve()
    known = ", ".join(name for name, _ in find_models()) or "none installed"
    raise ValueError(f"model {text!r} is neither a known model name (known: {known}; searched "
                     f"the bundled models, ${MODELS_ENV} and {user_models_dir()}) "
                     f"nor a model folder")
