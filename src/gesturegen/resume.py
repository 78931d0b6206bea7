"""What earlier batch runs left in an output folder: complete outputs, incomplete ones, and
the temporaries of a killed run."""

from __future__ import annotations

import os
import shutil
import zipfile
from pathlib import Path

from gesturegen.files import TEMP_NAME
from gesturegen.formats import JSON_FORMAT, looks_like_openpose_folder

__all__ = ["remove_stale_temporaries", "output_state"]


def remove_stale_temporaries(folder) -> list[Path]:
    """Remove the temp files and folders atomic_path/atomic_dir left under `folder` when a
    run was killed; only names of their own pattern are touched. Returns what was removed."""
    removed = []
    for root, dirs, files in os.walk(folder):
        for name in dirs + files:
            if TEMP_NAME.match(name):
                path = Path(root) / name
                (shutil.rmtree(path, ignore_errors=True) if path.is_dir()
                 else path.unlink(missing_ok=True))
                removed.append(path)
        dirs[:] = [d for d in dirs if not TEMP_NAME.match(d)]
    return removed


def output_state(path, fmt: str) -> str:
    """'missing', 'complete', 'incomplete' (redo it) or 'wrong-kind' (a file where a folder
    belongs or the reverse) for an output a batch may resume from. The checks read only a
    file's ends, so resuming over an hour-long output stays quick."""
    path = Path(path)
    if not path.exists():
        return "missing"
    if (fmt == "openpose") != path.is_dir():
        return "wrong-kind"
    try:
        ok = _COMPLETE[fmt](path)
    except (OSError, ValueError, zipfile.BadZipFile):
        ok = False
    return "complete" if ok else "incomplete"


def _ends(path: Path, n: int = 64) -> tuple[bytes, bytes]:
    with open(path, "rb") as fh:
        head = fh.read(n)
        fh.seek(max(0, path.stat().st_size - n))
        return head, fh.read()


def _json_complete(path: Path) -> bool:
    head, tail = _ends(path)
    return head.startswith(b'{"format": "' + JSON_FORMAT.encode()) and tail.rstrip().endswith(b"]}")


def _npz_complete(path: Path) -> bool:
    with zipfile.ZipFile(path) as z:  # the central directory is written last
        return "pose.npy" in z.namelist()


def _mp4_complete(path: Path) -> bool:
    """An MP4 whose top-level boxes are whole and include the index (moov, written last)."""
    with open(path, "rb") as fh:
        if fh.read(8)[4:] != b"ftyp":
            return False
        fh.seek(0)
        while True:
            box = fh.read(8)
            if len(box) < 8:
                return False
            size, kind = int.from_bytes(box[:4], "big"), box[4:]
            if kind == b"moov":
                return True
            if size < 8 or fh.seek(size - 8, os.SEEK_CUR) > path.stat().st_size:
                return False


def _openpose_complete(path: Path) -> bool:
    return any(True for _ in path.iterdir()) and looks_like_openpose_folder(path)


_COMPLETE = {"json": _json_complete, "npz": _npz_complete, "mp4": _mp4_complete,
             "openpose": _openpose_complete}
