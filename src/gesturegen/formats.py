"""Keypoint file formats: their names, suffixes and layouts, the facts writers and readers share."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from gesturegen.skeleton import NUM_KEYPOINTS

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
FORMAT_SUFFIX = {"json": ".json", "npz": ".npz", "mp4": ".mp4", "openpose": ""}  # "": a folder
OUTPUT_SUFFIXES = tuple(FORMAT_SUFFIX.values())  # "-" (JSON on standard output) aside


def numbered_path(path, k: int) -> Path:
    """`<stem>_<k><ext>` beside path, for --num-samples."""
    path = Path(path)
    return path.with_name(f"{path.stem}_{k}{path.suffix}")


def looks_like_openpose_folder(path: Path) -> bool:
    """True when a folder holds nothing but OpenPose frame files (an earlier output)."""
    return all(p.is_file() and p.name.endswith("_keypoints.json") for p in path.iterdir())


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


def check_keypoints(keypoints, name) -> np.ndarray:
    kp = np.asarray(keypoints, dtype=np.float32)
    if kp.ndim != 3 or kp.shape[1:] != (NUM_KEYPOINTS, 3) or kp.shape[0] < 1:
        raise ValueError(f"{name}: keypoints must have shape (F >= 1, 137, 3), "
                         f"got {np.shape(keypoints)}")
    if not np.all(np.isfinite(kp)):
        raise ValueError(f"{name}: keypoints hold NaN or Inf values")
    return kp


def openpose_frame_name(stem: str, frame: int) -> str:
    """`<stem>_<frame:012d>_keypoints.json`, OpenPose's own file naming."""
    return f"{stem}_{frame:012d}_keypoints.json"
