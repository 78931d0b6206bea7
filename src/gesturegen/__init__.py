"""gesturegen: speech audio to 2D co-speech gesture keypoints with learned templates.

The public API never imports torch; training lives in `gesturegen.train`.

    import gesturegen
    model = gesturegen.load_model("default")
    keypoints, meta = model.synthesize("speech.wav", seed=0)   # (F, 137, 3), dict
    gesturegen.save("speech.mp4", keypoints, meta, audio="speech.wav")
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile

__version__ = "0.1.0"

__all__ = ["__version__", "load_model", "save"]


def load_model(name_or_dir="default", threads: int | None = None):
    """Load a model by name (bundled, in $GESTUREGEN_MODELS or the user data folder) or a
    bundle folder; `threads` caps onnxruntime's threads [default: all cores]."""
    # lazily: the CLI imports this package, and `gesturegen --help` needs no numpy
    from gesturegen.runtime import load_model as _load_model

    return _load_model(name_or_dir, threads=threads)


def save(path, keypoints, meta: dict | None = None, audio=None, progress: bool = False):
    """Write what `synthesize` returned in the format `path` names; returns the path.

    `.json` (gesturegen JSON), `.npz`, `.mp4` (skeleton video; `audio`, a path or a 16 kHz
    wave, is muxed in), a path without extension (OpenPose per-frame folder), or "-"
    (gesturegen JSON on standard output, returns None). The MP4 is drawn on the meta's canvas.
    Writes are atomic: an interrupted save leaves no half-written file.
    """
    if os.fspath(path) == "-":
        _json_to_stdout(keypoints, meta)
        return None
    from gesturegen.writers import write_output  # lazily, as load_model

    return write_output(path, keypoints, meta, audio=audio, progress=progress)


def _json_to_stdout(keypoints, meta) -> None:
    """The JSON writer writes files atomically; write one in a temp folder and copy it out."""
    from gesturegen.writers import write_keypoints  # lazily, as load_model

    with tempfile.TemporaryDirectory(prefix="gesturegen-") as tmp:
        name = os.path.join(tmp, "out.json")
        write_keypoints(name, keypoints, meta)
        with open(name, "rb") as fh:
            out = sys.stdout.buffer if hasattr(sys.stdout, "buffer") else None
            if out is None:  # a text-only stdout (some test harnesses, notebooks)
                sys.stdout.write(fh.read().decode("utf-8"))
            else:
                shutil.copyfileobj(fh, out)
                out.flush()
