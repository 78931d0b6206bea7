"""What a dataset looks like as motion: the realism measures over its clips, and for a set
made `--like` a real speaker, its posture calibration against that speaker's statistics."""

from __future__ import annotations

import json
from pathlib import Path

from gesturegen import realism
from gesturegen.data import speakers
from gesturegen.data.sdt import load_split
from gesturegen.data.stats import compute_stats
from gesturegen.skeleton import frames_major

REPORT_CLIPS = 300  # clips measured: the size issue-level figures are quoted at


def dataset_like(speaker_dir) -> str | None:
    """The preset a synthetic set was made like (dataset.json), None for other sets."""
    info = Path(speaker_dir) / "dataset.json"
    try:
        return json.loads(info.read_text(encoding="utf-8")).get("like")
    except (OSError, ValueError):
        return None


def dataset_report(speaker_dir, split: str = "train", max_clips: int = REPORT_CLIPS) -> dict:
    """{"clips", "realism" (summary of per-clip measures), "like", "calibration" or None}."""
    data = load_split(speaker_dir, split, audio=True, limit=max_clips)
    if len(data["pose"]) == 0:
        raise ValueError(f"{speaker_dir}: no usable {split} clips to measure")
    per_clip = [realism.measures(frames_major(p), audio=w)
                for p, w in zip(data["pose"], data["audio"])]
    like = dataset_like(speaker_dir)
    real = like if like in speakers.real_speakers() else None
    return {"clips": len(per_clip), "split": split, "realism": realism.summarize(per_clip),
            "like": like, "calibration": speakers.calibration(data["pose"], real) if real
            else None}


def stats_with_report(speaker_dir) -> dict:
    """stats.json's content: the speaker statistics plus this report under "report"."""
    return dict(compute_stats(speaker_dir), report=dataset_report(speaker_dir))


def format_report(report: dict) -> str:
    """The realism table (data beside the paper's Oliver model) and the calibration lines."""
    rows = {"data": report["realism"], "Oliver model": realism.OLIVER}
    lines = [f"{report['clips']} {report['split']} clips"
             + (f", made like {report['like']}" if report["like"] else ""),
             realism.format_table(rows)]
    c = report["calibration"]
    if c:
        worst = c.get("std_off_worst", max(abs(v - 1) for pair in c["std_ratio"].values()
                                           for v in pair))
        misses = speakers.posture_goal_misses(dict(c, std_off_worst=worst))
        g = speakers.POSTURE_GOAL
        lines += [f"posture against {c['speaker']}'s statistics (real shoulder widths, SW):",
                  f"  shoulder width {c['shoulder_px']:.0f} px (real {c['real_shoulder_px']:.0f})",
                  f"  mean pose error, the point farthest off: body {c['body_mean_err']:.3f} SW"
                  f" (goal {g['body_mean_err']}), face {c['face_mean_err']:.3f} (goal "
                  f"{g['face_mean_err']}), hands {c['hand_mean_err']:.3f} (goal "
                  f"{g['hand_mean_err']})",
                  f"  centroids only: face {c['face_centre_err']:.3f}, hands "
                  f"{c['hand_centre_err']:.3f}",
                  f"  std of shoulders, elbows, wrists: worst {100 * worst:.0f} % off the real"
                  f" (goal {100 * g['std_off_worst']:.0f} %)",
                  "  posture goal: " + ("met" if not misses else "missed (" + ", ".join(misses)
                                        + ")")
                  + (f"; measured on {report['clips']} clips, the goal needs "
                     f"{REPORT_CLIPS}" if report["clips"] < REPORT_CLIPS else "")]
    return "\n".join(lines)
