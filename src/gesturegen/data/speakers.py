"""Speaker presets: the synthetic speaker's parameters, fitted to real speakers' statistics.

The real statistics are those the paper's code ships (speakers_stat.py of
ShenhanQian/SpeechDrivesTemplates, MIT License, Copyright (c) 2021 Qian Shenhan), kept as
sdt_speakers_stat.json beside this file: per speaker the mean and std of the 121 points in
pixels, neck-relative. A preset holds the 3D body's proportions, rest pose, gesture space and
framing; `gesturegen.data.fit_presets` fits them by simulation and writes presets.json.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np

from gesturegen.data.stats import pose_stats
from gesturegen.skeleton import NUM_LANDMARKS, to_global

HERE = Path(__file__).parent
REAL_STATS = HERE / "sdt_speakers_stat.json"
PRESETS_FILE = HERE / "presets.json"
GENERIC = "synth"  # the preset fitted to no one: the mean of the real speakers
# 121-point indices (the stats' layout): shoulders, elbows, wrists (right then left).
ARM_POINTS = {"right": (1, 2, 3), "left": (4, 5, 6)}
BODY_7 = np.arange(7)  # nose and the two arms
FACE_121 = np.arange(9, 79)
HANDS_121 = np.arange(79, 121)
# Defaults every preset starts from (degrees, metres, px): a relaxed speaker, hands in front
# of the belly, gesturing at chest height. The fit moves what the statistics measure.
BASE = {
    "shoulder_px": 256.0,
    "neck_px": [640.0, 230.0],
    "rest": [[10.0, 30.0, 20.0, 85.0], [10.0, 30.0, 20.0, 85.0]],  # left, right arm
    "lift": [[6.0, 14.0, -6.0, 32.0], [6.0, 14.0, -6.0, 32.0]],  # rest -> gesture space
    "spread": [[8.0, 8.0, 14.0, 12.0], [8.0, 8.0, 14.0, 12.0]],  # spread of stroke apexes
    "prep": [-2.0, 4.0, 6.0, 16.0],  # preparation: up and in before the stroke
    "rest_var": [6.0, 8.0, 10.0, 14.0],  # per-clip rest variation per unit of style
    "hand_rest": [[0.0, 0.0], [0.0, 0.0]],  # pronation, wrist flexion offsets per arm
    "neck_length": 0.08,  # m, neck point to the head's pivot
    "face_scale": 1.0,
    "head_yaw": 0.0,  # degrees
    "head_motion": 1.0,
    "tempo": 1.0,  # speed of every movement
    "hand_var": 1.0,  # how far hand shapes move from relaxed
    "beat_gain": 1.0,  # size of beats
    "torso_motion": 1.0,  # torso sway and shrugs
    "hand_scale": 1.0,  # hand size: one number, or left and right (as detected, the mean
    # hand of one side may look larger: foreshortening, the detector)
    "lead_bias": 0.6,  # how strongly the clip's handedness picks the gesturing hand
    "one_handed": 0.55,  # share of gesture units made by one hand
    "mirror_share": 0.35,  # share of two-handed units that are mirrored
    "shoulder_drop": [0.015, 0.015],  # m, left and right shoulder joint below the neck point
    # m, where the hand's own root point (OpenPose hand 0, the heel of the palm) sits in the
    # hand's frame from the arm's wrist joint: along the hand, towards the palm; left, right
    "hand_root": [[0.0, 0.0], [0.0, 0.0]],
    "head_pitch": 0.0,  # degrees, habitual head pitch (+ chin down)
    "torso_turn": 1.0,  # how far the torso turns from clip to clip (x the style's +-8 degrees)
    "zoom_var": 1.0,  # how far the camera distance varies from clip to clip (x the style's 8 %)
}


@functools.lru_cache(maxsize=1)
def _real() -> dict:
    return json.loads(REAL_STATS.read_text(encoding="utf-8"))


def real_speakers() -> list[str]:
    """Names of the real speakers in the statistics (hierarchical form: all of them)."""
    return list(_real()["hierarchical"])


def real_stats(name: str) -> dict:
    """A real speaker's neck-relative global mean (121, 2) px, std (121, 2) px (NaN where the
    file has only the hierarchical form, i.e. for face and hands there) and shoulder width."""
    data = _real()
    if name not in data["hierarchical"]:
        raise ValueError(f"unknown speaker {name!r}; the statistics have "
                         f"{', '.join(real_speakers())}")
    hier = data["hierarchical"][name]
    parted = np.asarray(hier["mean"], np.float64).reshape(2, NUM_LANDMARKS)
    # Means are linear, so the global mean is the hierarchical one with the roots added back.
    mean = to_global(parted[None])[0].T
    if name in data["global"]:
        std = np.asarray(data["global"][name]["std"], np.float64).reshape(2, NUM_LANDMARKS).T
    else:
        std = np.full((NUM_LANDMARKS, 2), np.nan)
        std[:9] = np.asarray(hier["std"], np.float64).reshape(2, NUM_LANDMARKS).T[:9]
    width = float(np.linalg.norm(mean[ARM_POINTS["right"][0]] - mean[ARM_POINTS["left"][0]]))
    return {"mean": mean, "std": std, "shoulder_width": width}


@functools.lru_cache(maxsize=1)
def _fitted() -> dict:
    if not PRESETS_FILE.is_file():
        return {}
    return json.loads(PRESETS_FILE.read_text(encoding="utf-8"))["presets"]


def preset_names() -> list[str]:
    return [GENERIC] + real_speakers()


def get_preset(preset) -> dict:
    """A preset's parameters: BASE updated by the fitted values; a dict passes through."""
    if isinstance(preset, dict):
        return preset
    if preset not in preset_names():
        raise ValueError(f"unknown speaker preset {preset!r}; choose one of "
                         f"{', '.join(preset_names())}")
    out = json.loads(json.dumps(BASE))
    out.update(_fitted().get(preset, {}))
    if preset != GENERIC and preset not in _fitted():
        out["shoulder_px"] = real_stats(preset)["shoulder_width"]
    return out


def pose_moments(poses: np.ndarray) -> dict:
    """Neck-relative mean and std (121, 2) px over clips (N, F, 3, 137) and the mean shoulder
    width, pooled over every frame as the real statistics are (data.stats computes them)."""
    stats = pose_stats(poses)
    rel = {k: np.asarray(stats["relative"][k]).reshape(2, NUM_LANDMARKS).T
           for k in ("mean", "std")}
    return dict(rel, shoulder_width=stats["shoulder_width"])


def calibration(poses: np.ndarray, name: str) -> dict:
    """How a synthetic set (N, F, 3, 137) matches a real speaker, in real shoulder widths:
    the largest mean-pose error over the body's 7 points and over each hand's and the face's
    points (*_mean_err: the point farthest off; *_centre_err: the centroid of the face's or
    a hand's points, a weaker figure), and the std ratio (synthetic / real) of shoulders,
    elbows and wrists."""
    real, syn = real_stats(name), pose_moments(poses)
    sw = real["shoulder_width"]
    err = np.linalg.norm(syn["mean"] - real["mean"], axis=-1) / sw
    ratio = syn["std"] / real["std"]
    arms = [i for pts in ARM_POINTS.values() for i in pts]
    return {
        "speaker": name, "real_shoulder_px": sw, "shoulder_px": syn["shoulder_width"],
        "body_mean_err": float(err[BODY_7].max()),
        "face_mean_err": float(err[FACE_121].max()),
        "hand_mean_err": float(err[HANDS_121].max()),
        "face_centre_err": float(np.linalg.norm((syn["mean"] - real["mean"])[FACE_121].mean(0)) / sw),
        "hand_centre_err": float(max(np.linalg.norm(
            (syn["mean"] - real["mean"])[h].mean(0)) / sw for h in (HANDS_121[:21], HANDS_121[21:]))),
        "std_ratio": {str(i): ratio[i].round(3).tolist() for i in arms},
        "std_ratio_worst": float(np.max(np.abs(np.log(ratio[arms])))),
        "std_off_worst": float(np.max(np.abs(ratio[arms] - 1))),
    }


# The posture goal at REPORT_CLIPS clips: every body point's mean within 0.05 SW of the real
# one, every face and hand point's mean within 0.1 SW, the arms' stds within 25 %.
POSTURE_GOAL = {"body_mean_err": 0.05, "face_mean_err": 0.1, "hand_mean_err": 0.1,
                "std_off_worst": 0.25}


def posture_goal_misses(c: dict) -> list[str]:
    """The posture goal's figures a calibration (calibration()) misses; [] when it meets it."""
    return [k for k, bound in POSTURE_GOAL.items() if not c[k] <= bound]
