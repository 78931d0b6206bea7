"""Files, stdlib only (the bottom of the import graph): atomic writes, folder swaps, sha256."""

from __future__ import annotations

import contextlib
import errno
import hashlib
import os
import re
import shutil
import uuid
from functools import lru_cache
from pathlib import Path

TEMP_NAME = re.compile(r"^\..*\.(tmp|old)-[0-9a-f]{8}(\.[A-Za-z0-9]+)?$")  # temp_name's
HASH_BLOCK = 1 << 20  # bytes read at a time by sha256 (1 MB)


def temp_name(path: Path, tag: str) -> Path:
    """A hidden sibling of `path` that keeps its extension (so ffmpeg, numpy and the like
    sniff the right format); `tag` is tmp (being written) or old (being replaced)."""
    return path.with_name(f".{path.stem}.{tag}-{uuid.uuid4().hex[:8]}{path.suffix}")


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temp file path (str) beside `path`; os.replace it onto `path` on success.

    On any exception (KeyboardInterrupt included) the temp file is removed and `path` is left
    as it was. Missing parent folders are created.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name(path, "tmp")
    try:
        yield str(tmp)
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(e, OSError) and e.errno == errno.ENOSPC:
            raise OSError(e.errno, f"{path}: cannot write it, the disk is full; free some "
                                   f"space or write elsewhere") from e
        raise


def replace_dir(tmp: Path, path: Path) -> None:
    """Swap the finished folder `tmp` in for `path` (an existing folder there is replaced:
    two renames, the window without `path` is microseconds). Callers decide what may be."""
    if path.is_dir():
        old = temp_name(path, "old")
        os.replace(path, old)
        os.replace(tmp, path)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(tmp, path)


def sha256(path) -> str:
    """sha256 hex digest of a file, read in 1 MB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(HASH_BLOCK), b""):
            h.update(chunk)
    return h.hexdigest()


@lru_cache(maxsize=16)
def cached_sha256(path: str, mtime_ns: int) -> str:
    """sha256 of a file, cached per (path, version on disk): a model's load checks its files
    against model.json and its optimised graph's key against the generator, one hash each."""
    return sha256(path)
