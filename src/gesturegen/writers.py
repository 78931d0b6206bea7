"""Keypoint files (gesturegen JSON, OpenPose per-frame folder, NPZ): atomic writers and readers."""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import zipfile
from pathlib import Path

import numpy as np

from gesturegen.files import atomic_path, replace_dir, temp_name

NUM_KEYPOINTS = 137  # BODY_25 + face 70 + left hand 21 + right hand 21
DEFAULT_FPS = 15.0  # frames/s assumed where a file does not say (OpenPose folders)
MAX_STREAM_FRAMES = 15 * 3600 * 24  # frames read line by line: a day at 15 fps
JSON_CHUNK_FRAMES = 900  # frames turned into Python lists at a time (1 min at 15 fps)
XY_DECIMALS = 2  # pixel coordinates in JSON: 0.01 px is far below what anyone can see
C_DECIMALS = 3  # confidences in JSON
JSON_FORMAT = "gesturegen-keypoints"
JSON_VERSION = 1
LAYOUT = "openpose-137"
OPENPOSE_VERSION = 1.3
# (key, number of points, first index in 137) of an OpenPose person, in file order.
OPENPOSE_PARTS = (
    ("pose_keypoints_2d", 25, 0),
    ("face_keypoints_2d", 70, 25),
    ("hand_left_keypoints_2d", 21, 95),
    ("hand_right_keypoints_2d", 21, 116),
)
_OPENPOSE_3D = ("pose_keypoints_3d", "face_keypoints_3d", "hand_left_keypoints_3d",
                "hand_right_keypoints_3d")
_FRAME_FILE = re.compile(r"_(\d+)_keypoints\.json$")
_HEADER_KEYS = ("fps", "canvas", "audio", "model", "template")

__all__ = [
    "atomic_path", "atomic_dir", "output_format", "write_keypoints", "read_keypoints",
    "openpose_frame_name", "XY_DECIMALS", "C_DECIMALS",
]


def looks_like_openpose_folder(path: Path) -> bool:
    return all(p.is_file() and p.name.endswith("_keypoints.json") for p in path.iterdir())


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


def output_format(path) -> str:
    """'json', 'npz' or 'openpose' (no extension) from an output path; ValueError otherwise."""
    suffix = Path(path).suffix.lower()
    if suffix == ".json":
        return "json"
    if suffix == ".npz":
        return "npz"
    if suffix == "":
        return "openpose"
    if suffix == ".mp4":
        raise ValueError(f"{path}: MP4 is written by gesturegen.render, not the keypoint writers")
    raise ValueError(f"{path}: unknown output format {suffix!r}; use .json, .npz, .mp4 "
                     "or a path without extension (OpenPose folder)")


def _check_keypoints(keypoints, name) -> np.ndarray:
    kp = np.asarray(keypoints, dtype=np.float32)
    if kp.ndim != 3 or kp.shape[1:] != (NUM_KEYPOINTS, 3) or kp.shape[0] < 1:
        raise ValueError(f"{name}: keypoints must have shape (F >= 1, 137, 3), "
                         f"got {np.shape(keypoints)}")
    if not np.all(np.isfinite(kp)):
        raise ValueError(f"{name}: keypoints hold NaN or Inf values")
    return kp


def _rounded(kp: np.ndarray) -> np.ndarray:
    out = np.empty(kp.shape, dtype=np.float64)
    out[..., :2] = np.round(kp[..., :2].astype(np.float64), XY_DECIMALS)
    out[..., 2] = np.round(kp[..., 2].astype(np.float64), C_DECIMALS)
    return out + 0.0  # turns -0.0 into 0.0 so files do not show "-0.0"


def _plain(obj):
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
    head = json.dumps(_meta_header(meta, len(kp)), default=_plain)
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as fh:
        fh.write(head[:-1] + ',\n "frames": [\n')
        # One frame per line: small, and still readable and diffable. Frames become Python
        # lists a chunk at a time, so an hour of keypoints never exists as one nested list.
        for start in range(0, len(kp), JSON_CHUNK_FRAMES):
            chunk = _rounded(kp[start:start + JSON_CHUNK_FRAMES]).tolist()
            for i, frame in enumerate(chunk, start):
                fh.write(("," if i else "") + json.dumps(frame, separators=(",", ":")) + "\n")
        fh.write("]}\n")


def openpose_frame_name(stem: str, frame: int) -> str:
    """`<stem>_<frame:012d>_keypoints.json`, OpenPose's own file naming."""
    return f"{stem}_{frame:012d}_keypoints.json"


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
            meta=np.array(json.dumps(header, default=_plain)))


def write_keypoints(path, keypoints, meta: dict | None = None) -> str:
    """Write (F, 137, 3) keypoints to `path` in the format its extension names; return the format.

    JSON and OpenPose coordinates are rounded to XY_DECIMALS, confidences to C_DECIMALS;
    NPZ keeps float32 exactly. `meta` holds DESIGN.md's header keys (fps, canvas, audio,
    model, template); OpenPose folders have no place for it and drop it.
    """
    path = Path(path)
    fmt = output_format(path)
    kp = _check_keypoints(keypoints, path)
    if fmt == "json":
        _write_json(path, kp, meta)
    elif fmt == "npz":
        _write_npz(path, kp, meta)
    else:
        _write_openpose(path, kp)
    return fmt


# ---- readers -------------------------------------------------------------------------------

def _load_json(path: Path):
    try:
        with open(path, encoding="utf-8") as fh:
            return json.load(fh)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from e
    except RecursionError as e:
        raise ValueError(f"{path}: JSON is nested too deeply to be a keypoint file") from e


def _read_own_json(path: Path):
    """A gesturegen JSON as _write_json lays it out (header line, one frame per line), read
    frame by frame into one float32 array; None for any other layout (read it whole)."""
    with open(path, encoding="utf-8") as fh:
        try:
            first = fh.readline(1 << 20)  # our header line is a few kB
            if not (first.startswith('{"format": "' + JSON_FORMAT + '"')
                    and first.endswith(",\n") and fh.readline(64) == ' "frames": [\n'):
                return None
            doc = json.loads(first[:-2] + "}")
            count = doc.get("num_frames")
            if not isinstance(count, int) or not 0 < count <= MAX_STREAM_FRAMES:
                return None
            kp = np.empty((count, NUM_KEYPOINTS, 3), dtype=np.float32)
            for i in range(count):
                line = fh.readline()
                kp[i] = json.loads(line[1:] if i else line)
            if fh.readline().strip() != "]}" or fh.read().strip():
                return None
        except (ValueError, TypeError, RecursionError):  # UnicodeDecodeError too
            return None  # not our layout after all: the whole-file reader says what is wrong
    doc["frames"] = kp
    return doc


def _read_gesturegen_json(path: Path, doc: dict):
    if doc.get("format") != JSON_FORMAT:
        raise ValueError(f"{path}: not a gesturegen keypoint file (format {doc.get('format')!r})")
    if doc.get("layout", LAYOUT) != LAYOUT:
        raise ValueError(f"{path}: layout {doc.get('layout')!r} is not supported; expected {LAYOUT}")
    version = doc.get("version", 0)
    if not isinstance(version, int) or isinstance(version, bool):
        raise ValueError(f"{path}: 'version' is {version!r}, expected a whole number "
                         f"(this gesturegen writes {JSON_VERSION})")
    if version > JSON_VERSION:
        raise ValueError(f"{path}: file version {doc.get('version')} is newer than this "
                         f"gesturegen reads ({JSON_VERSION}); upgrade gesturegen")
    try:
        kp = np.asarray(doc["frames"], dtype=np.float32)
    except (KeyError, ValueError, TypeError) as e:
        raise ValueError(f"{path}: 'frames' missing or not a regular [F][137][3] list") from e
    if kp.ndim != 3 or kp.shape[1:] != (NUM_KEYPOINTS, 3) or kp.shape[0] < 1:
        raise ValueError(f"{path}: frames have shape {kp.shape}, expected (F >= 1, 137, 3)")
    if "num_frames" in doc and doc["num_frames"] != kp.shape[0]:
        raise ValueError(f"{path}: num_frames says {doc['num_frames']} but "
                         f"{kp.shape[0]} frames are stored")
    meta = {k: v for k, v in doc.items()
            if k not in ("format", "version", "layout", "num_frames", "frames")}
    meta.setdefault("fps", DEFAULT_FPS)
    return kp, meta


def _person_keypoints(person, path: Path) -> np.ndarray:
    """(137, 3) from one OpenPose person; missing face/hand arrays (or empty ones) are zeros."""
    out = np.zeros((NUM_KEYPOINTS, 3), dtype=np.float32)
    if not isinstance(person, dict):
        raise ValueError(f"{path}: a person entry is not an object")
    for key, n, start in OPENPOSE_PARTS:
        values = person.get(key)
        if values is None or len(values) == 0:
            if key == "pose_keypoints_2d":
                raise ValueError(f"{path}: person has no pose_keypoints_2d")
            continue
        try:
            arr = np.asarray(values, dtype=np.float32)
        except (ValueError, TypeError) as e:
            raise ValueError(f"{path}: {key} holds non-numbers") from e
        if arr.shape != (n * 3,):
            hint = " (BODY_25 is needed; COCO/MPI models are not supported)" if n == 25 else ""
            raise ValueError(f"{path}: {key} has {arr.size} values, expected {n * 3}{hint}")
        out[start:start + n] = arr.reshape(n, 3)
    return out


def _read_openpose_frame(path: Path, doc=None) -> np.ndarray:
    doc = _load_json(path) if doc is None else doc
    people = doc.get("people") if isinstance(doc, dict) else None
    if not isinstance(people, list):
        raise ValueError(f"{path}: not an OpenPose keypoint file (no 'people' list)")
    if not people:
        return np.zeros((NUM_KEYPOINTS, 3), dtype=np.float32)  # nobody detected in this frame
    return _person_keypoints(people[0], path)  # several people: the first, as OpenPose lists them


def _frame_sort_key(p: Path):
    m = _FRAME_FILE.search(p.name)
    return (0, int(m.group(1)), p.name) if m else (1, 0, p.name)


def _read_openpose_folder(path: Path):
    files = sorted((p for p in path.iterdir() if p.name.endswith("_keypoints.json")),
                   key=_frame_sort_key)
    if not files:
        raise ValueError(f"{path}: folder has no *_keypoints.json files (OpenPose output)")
    kp = np.stack([_read_openpose_frame(p) for p in files])
    return kp, {"fps": DEFAULT_FPS}


def _read_npz(path: Path):
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise ValueError(f"{path}: not a readable NPZ file ({e})") from e
    if "pose" not in arrays:
        raise ValueError(f"{path}: NPZ has no 'pose' array (keys: {sorted(arrays)})")
    pose = arrays["pose"]
    if pose.ndim != 3 or pose.shape[1:] != (3, NUM_KEYPOINTS) or pose.shape[0] < 1:
        raise ValueError(f"{path}: 'pose' has shape {pose.shape}, expected (F >= 1, 3, 137)")
    kp = np.ascontiguousarray(pose.transpose(0, 2, 1), dtype=np.float32)
    meta = {}
    if "meta" in arrays:
        try:
            meta = json.loads(str(arrays["meta"]))
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: 'meta' is not valid JSON") from e
        for key in ("format", "version", "layout", "num_frames"):
            meta.pop(key, None)
    if "fps" in arrays:
        meta["fps"] = float(arrays["fps"])
    meta.setdefault("fps", DEFAULT_FPS)
    if "template" in arrays and arrays["template"].size and "template" not in meta:
        meta["template"] = {"vector": arrays["template"].astype(float).ravel().tolist()}
    return kp, meta


def read_keypoints(path):
    """Read (F, 137, 3) float32 keypoints and a meta dict from any format written here.

    Also reads OpenPose output folders (frames in frame-number order; a frame with no
    people is all zeros; with several people, the first), a single OpenPose frame file,
    and SDT data-pack NPZs. Malformed files give a ValueError naming the file.
    """
    path = Path(path)
    if not path.exists():
        raise ValueError(f"{path}: keypoint file or folder not found")
    if path.is_dir():
        kp, meta = _read_openpose_folder(path)
    elif path.suffix.lower() == ".npz":
        kp, meta = _read_npz(path)
    elif path.suffix.lower() == ".json":
        doc = _read_own_json(path) or _load_json(path)
        if isinstance(doc, dict) and "people" in doc and "frames" not in doc:
            kp, meta = _read_openpose_frame(path, doc)[None], {"fps": DEFAULT_FPS}
        elif isinstance(doc, dict):
            kp, meta = _read_gesturegen_json(path, doc)
        else:
            raise ValueError(f"{path}: not a gesturegen keypoint file (top level is not an object)")
    else:
        raise ValueError(f"{path}: unknown keypoint format {path.suffix!r}; "
                         "expected .json, .npz or an OpenPose folder")
    if not np.all(np.isfinite(kp)):
        raise ValueError(f"{path}: keypoints hold NaN or Inf values")
    return kp, meta
