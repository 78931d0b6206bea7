"""Keypoint files written atomically: gesturegen JSON, OpenPose per-frame folder, NPZ, and the
format registry (format -> suffix and writer; MP4 through gesturegen.render)."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path

import numpy as np

from gesturegen.files import atomic_path, replace_dir, temp_name
from gesturegen.formats import (_HEADER_KEYS, _OPENPOSE_3D, C_DECIMALS, DEFAULT_FPS,
                                FORMAT_SUFFIX, JSON_CHUNK_FRAMES, JSON_FORMAT, JSON_VERSION,
                                LAYOUT, OPENPOSE_PARTS, OPENPOSE_VERSION, XY_DECIMALS,
                                check_keypoints, looks_like_openpose_folder,
                                openpose_frame_name, output_format)
from gesturegen.readers import read_keypoints

# atomic_path, output_format, openpose_frame_name, read_keypoints and the decimals are
# re-exported: this module is where users of the API (README) find them.
__all__ = [
    "atomic_path", "atomic_dir", "output_format", "write_keypoints", "write_output",
    "read_keypoints", "openpose_frame_name", "XY_DECIMALS", "C_DECIMALS", "FORMAT_SUFFIX",
]


@contextlib.contextmanager
def atomic_dir(path):
    """Yield a temp folder (str) beside `path`; swap it in for `path` on success.

    An existing folder at `path` is replaced only if it holds nothing but *_keypoints.json
    files (an earlier output), so a mistyped -o never deletes someone's data.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{path}: exists and is not a folder; an OpenPose output is a folder")
    if path.is_dir() and not looks_like_openpose_folder(path):
        raise ValueError(f"{path}: folder holds files other than *_keypoints.json; "
                         "choose an empty or new folder")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_name(path, "tmp")
    tmp.mkdir()
    try:
        yield str(tmp)
        replace_dir(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _rounded(kp: np.ndarray) -> np.ndarray:
    out = np.empty(kp.shape, dtype=np.float64)
    out[..., :2] = np.round(kp[..., :2].astype(np.float64), XY_DECIMALS)
    out[..., 2] = np.round(kp[..., 2].astype(np.float64), C_DECIMALS)
    return out + 0.0  # turns -0.0 into 0.0 so files do not show "-0.0"


def _json_default(obj):
    """json `default`: numpy scalars and arrays as plain Python values."""
    if isinstance(obj, (np.ndarray, np.generic)) and obj.dtype == np.float32:
        # shortest text that round-trips in float32 ("0.14285715", not "0.1428571492433548")
        text = np.asarray(obj).astype(str)
        return np.array([float(t) for t in text.ravel()], dtype=object).reshape(text.shape).tolist()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _meta_header(meta: dict | None, num_frames: int) -> dict:
    meta = dict(meta or {})
    header = {"format": JSON_FORMAT, "version": JSON_VERSION, "layout": LAYOUT,
              "fps": float(meta.pop("fps", DEFAULT_FPS)), "num_frames": int(num_frames)}
    for key in _HEADER_KEYS[1:]:
        if key in meta:
            header[key] = meta.pop(key)
    for key in ("format", "version", "layout", "num_frames", "frames"):
        meta.pop(key, None)  # ours to set; a meta read back from a file may carry them
    header.update(meta)  # extra keys the caller wants kept
    return header


def _write_json(path: Path, kp: np.ndarray, meta: dict | None) -> None:
    head = json.dumps(_meta_header(meta, len(kp)), default=_json_default)
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.write(head[:-1] + ',\n "frames": [\n')
        # One frame per line: small, and still readable and diffable. Frames are rounded a
        # chunk at a time, so an hour of keypoints never exists as one list of numbers.
        frame_text = _frame_format(kp.shape[1])
        for start in range(0, len(kp), JSON_CHUNK_FRAMES):
            chunk = _rounded(kp[start:start + JSON_CHUNK_FRAMES])
            for i, frame in enumerate(chunk, start):
                fh.write(("," if i else "") + frame_text % tuple(frame.ravel().tolist()) + "\n")
        fh.write("]}\n")


def _frame_format(num_points: int) -> str:
    """printf text of one frame as a JSON list of [x, y, c] lists.

    %.10g prints a value rounded to XY_DECIMALS or C_DECIMALS as its shortest decimal, the
    number json.dumps writes ("612.5"; "1" where it writes "1.0") for |x| < 1e8 px, at
    twice its speed (a tenth of a cold synth to JSON). The values are finite: written
    keypoints pass check_keypoints."""
    return "[" + ",".join(["[%.10g,%.10g,%.10g]"] * num_points) + "]"


def _write_openpose(path: Path, kp: np.ndarray) -> None:
    rounded = _rounded(kp)
    with atomic_dir(path) as tmp:
        for i, frame in enumerate(rounded):
            person = {"person_id": [-1]}
            for key, n, start in OPENPOSE_PARTS:
                person[key] = frame[start:start + n].reshape(-1).tolist()
            person.update({key: [] for key in _OPENPOSE_3D})
            doc = {"version": OPENPOSE_VERSION, "people": [person]}
            with open(os.path.join(tmp, openpose_frame_name(path.name, i)), "w") as fh:
                json.dump(doc, fh, separators=(",", ":"))


def _write_npz(path: Path, kp: np.ndarray, meta: dict | None) -> None:
    header = _meta_header(meta, len(kp))
    template = header.get("template")
    vector = template.get("vector") if isinstance(template, dict) else None
    vector = np.zeros(0) if vector is None else vector
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez_compressed(
            fh, pose=np.ascontiguousarray(kp.transpose(0, 2, 1)),  # (F, 3, 137), SDT layout
            fps=np.float32(header["fps"]), template=np.asarray(vector, dtype=np.float32).ravel(),
            meta=np.array(json.dumps(header, default=_json_default)))


def write_keypoints(path, keypoints, meta: dict | None = None) -> str:
    """Write (F, 137, 3) keypoints to `path` in the format its extension names; return the format.

    JSON and OpenPose coordinates are rounded to XY_DECIMALS, confidences to C_DECIMALS;
    NPZ keeps float32 exactly. `meta` holds DESIGN.md's header keys (fps, canvas, audio,
    model, template); OpenPose folders have no place for it and drop it.
    """
    path = Path(path)
    fmt = output_format(path)
    kp = check_keypoints(keypoints, path)
    if fmt == "json":
        _write_json(path, kp, meta)
    elif fmt == "npz":
        _write_npz(path, kp, meta)
    else:
        _write_openpose(path, kp)
    return fmt


def _write_mp4(path: Path, keypoints, meta: dict | None, audio=None, progress=False) -> Path:
    # lazily: cv2 and the ffmpeg pipe load only when a video is written
    from gesturegen.render import DEFAULT_SIZE, render_video

    canvas = (meta or {}).get("canvas") or {}
    size = (int(canvas.get("width", DEFAULT_SIZE[0])), int(canvas.get("height",
                                                                      DEFAULT_SIZE[1])))
    return render_video(keypoints, path, fps=float((meta or {}).get("fps", DEFAULT_FPS)),
                        audio=audio, size=size, canvas=size, progress=progress)


def write_output(path, keypoints, meta: dict | None = None, audio=None,
                 progress: bool = False) -> Path:
    """Write keypoints in the format `path` names (FORMAT_SUFFIX: .json, .npz, .mp4 or a
    folder), atomically; `audio` (a path or a 16 kHz wave) is muxed into an MP4, drawn on the
    meta's canvas."""
    path = Path(path)
    if path.suffix.lower() == FORMAT_SUFFIX["mp4"]:
        return _write_mp4(path, keypoints, meta, audio, progress)
    write_keypoints(path, keypoints, meta)
    return path
