"""Keypoint files back to (F, 137, 3) float32 arrays: gesturegen JSON (read frame by frame),
NPZ (ours and the SDT packs'), OpenPose frame files and folders (OpenPose's own too)."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from gesturegen.formats import (_FRAME_FILE, DEFAULT_FPS, JSON_FORMAT, JSON_VERSION, LAYOUT,
                                MAX_STREAM_FRAMES, NUM_KEYPOINTS, OPENPOSE_PARTS)

__all__ = ["read_keypoints"]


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
