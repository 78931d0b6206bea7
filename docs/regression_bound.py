"""How much motion can a regression model keep on the synthetic speaker? A bound, no training.

    python docs/regression_bound.py DATA/oliver [--clips 40] [--draws 30] [--preset oliver]

For each clip of a `gesturegen dataset synth` set, the speaker is simulated again `--draws`
times on the clip's own audio and hidden style (styles.csv), changing only the randomness
inside the clip (which phrase gets a gesture, where each stroke goes, the slow sway). The
per-frame mean over those draws is what an L2 regression model that knew the clip's whole
hidden style exactly would output; the per-frame median is the L1 model's. Their realism
measures (`gesturegen.realism`) beside one draw's say how much of the data's motion any
template-conditioned regression (the paper's loss) can reproduce at best: a per-clip
template can at most carry the style, never the draws.
"""

from __future__ import annotations

import argparse
import csv
import os

import numpy as np

from gesturegen import realism
from gesturegen.data import features, synthetic

KEYS = ["speed_mean", "speed_p99", "stroke_fraction", "lr_corr", "range_x", "wrist_gap",
        "hand_shape", "smoothness"]


def clip_takes(wave: np.ndarray, style: dict, preset: str, draws: int, clip: int,
               frames: int = 64):
    """(draws, F, 137, 3) keypoints of one clip re-simulated with fresh within-clip chance
    (seeds of their own per clip, so the clips' draws are independent of each other)."""
    feats = features.analyse(wave, frames)
    poses = [synthetic.simulate_clip(wave, style, np.random.default_rng([clip, seed]), frames,
                                     preset, feats)["pose"] for seed in range(draws)]
    return np.swapaxes(np.stack(poses), -1, -2)


def bound(speaker_dir: str, clips: int, draws: int, preset: str) -> dict:
    with open(os.path.join(speaker_dir, "styles.csv"), newline="") as f:
        rows = list(csv.DictReader(f))[:clips]
    rows_by = {"one draw": [], "median (L1 optimum)": [], "mean (L2 optimum)": []}
    for row in rows:
        wave = np.load(os.path.join(speaker_dir, row["pose_fn"]))["audio"]
        style = {name: float(row[name]) for name, _, _ in synthetic.STYLE_RANGES}
        kp = clip_takes(wave, style, preset, draws, int(row["index"]))
        conf = kp[0, ..., 2]
        for name, take in (("one draw", kp[0]), ("median (L1 optimum)", np.median(kp, 0)),
                           ("mean (L2 optimum)", kp.mean(0))):
            take = take.copy()
            take[..., 2] = conf
            rows_by[name].append(realism.measures(take))
    return {name: realism.summarize(r) for name, r in rows_by.items()}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("speaker_dir")
    ap.add_argument("--clips", type=int, default=40)
    ap.add_argument("--draws", type=int, default=30)
    ap.add_argument("--preset", default="oliver", help="the preset the set was made --like")
    a = ap.parse_args(argv)
    print(realism.format_table(bound(a.speaker_dir, a.clips, a.draws, a.preset), KEYS))


if __name__ == "__main__":
    main()
