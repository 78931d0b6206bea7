"""How much motion can a regression model keep on the synthetic speaker? A bound, no training.

    python docs/regression_bound.py DATA/oliver [--clips 40] [--draws 30] [--preset oliver]
        [--model NAME]

For each clip of a `gesturegen dataset synth` set, the speaker is simulated again `--draws`
times on the clip's own audio and hidden style (styles.csv), changing only the randomness
inside the clip (which phrase gets a gesture, where each stroke goes, the slow sway). The
per-frame mean over those draws is what an L2 regression model that knew the clip's whole
hidden style exactly would output; the per-frame median is the L1 model's. Their realism
measures (`gesturegen.realism`) beside one draw's say how much of the data's motion any
template-conditioned regression (the paper's loss) can reproduce at best: a per-clip
template can at most carry the style, never the draws.

Timing, below the table: beat z (clips pooled in groups of GROUP, a 4 s clip being too short
for one) of the data's own clips, one draw, the median and the mean; and how much of the
wrists' frame-by-frame speed the audio and style decide: per clip, the r between one draw's
wrist speed and the mean of the other draws'. --model adds a model given each clip's own
template (`template_from` its ground truth): its beat z, and the r of its wrist speed and of
its lips' opening against the ground truth's.
"""

from __future__ import annotations

import argparse
import csv
import os

import numpy as np

from gesturegen import realism
from gesturegen.data import features, synthetic
from realism_check import wrist_speed  # this folder's: the wrists' mean speed per frame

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


GROUP = 15  # clips joined for one beat z (about 64 s)
WRISTS, LIPS = [4, 7], (87, 91)  # OpenPose body wrists; the inner lips' top and bottom
corr = realism._corr  # Pearson r, NaN for a constant


def lip_gap(kp: np.ndarray) -> np.ndarray:
    return np.linalg.norm(kp[:, LIPS[0], :2] - kp[:, LIPS[1], :2], axis=-1)


def pooled_beat_z(takes: list, waves: list) -> float:
    """Beat z of the wrists over groups of GROUP clips joined, averaged over the groups."""
    zs = [realism._beat_z(np.concatenate([t[:, WRISTS, :2] for t in takes[i:i + GROUP]])
                          .astype(np.float64), np.concatenate(waves[i:i + GROUP]), 15.0)
          for i in range(0, len(takes) - GROUP + 1, GROUP)]
    return float(np.nanmean(zs)) if zs else float("nan")


def bound(speaker_dir: str, clips: int, draws: int, preset: str, model=None) -> tuple:
    with open(os.path.join(speaker_dir, "styles.csv"), newline="") as f:
        rows = list(csv.DictReader(f))[:clips]
    names = ("one draw", "median (L1 optimum)", "mean (L2 optimum)")
    rows_by = {name: [] for name in names}
    takes_by = {name: [] for name in ("data", *names, "model")}
    waves, r_draws, r_model, r_lips = [], [], [], []
    for row in rows:
        with np.load(os.path.join(speaker_dir, row["pose_fn"])) as z:
            wave, data = z["audio"], np.swapaxes(z["pose"][:64], -1, -2)
        style = {name: float(row[name]) for name, _, _ in synthetic.STYLE_RANGES}
        kp = clip_takes(wave, style, preset, draws, int(row["index"]))
        conf = kp[0, ..., 2]
        waves.append(wave[:64 * 16000 // 15])
        takes_by["data"].append(data)
        r_draws.append(corr(wrist_speed(kp[0]), wrist_speed(kp[1:].mean(0))))
        for name, take in zip(names, (kp[0], np.median(kp, 0), kp.mean(0))):
            take = take.copy()
            take[..., 2] = conf
            rows_by[name].append(realism.measures(take))
            takes_by[name].append(take)
        if model is not None:
            own = model.synthesize(wave, template_from=data)[0][:len(data)]
            data = data[:len(own)]
            takes_by["model"].append(own)
            r_model.append(corr(wrist_speed(own), wrist_speed(data)))
            r_lips.append(corr(lip_gap(own), lip_gap(data)))
    timing = {name: pooled_beat_z(t, waves) for name, t in takes_by.items() if t}
    timing["speed r, one draw against the mean of the others"] = float(np.nanmean(r_draws))
    if model is not None:
        timing["speed r, the model against the data"] = float(np.nanmean(r_model))
        timing["lip gap r, the model against the data"] = float(np.nanmean(r_lips))
    return {name: realism.summarize(r) for name, r in rows_by.items()}, timing


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("speaker_dir")
    ap.add_argument("--clips", type=int, default=40)
    ap.add_argument("--draws", type=int, default=30)
    ap.add_argument("--preset", default="oliver", help="the preset the set was made --like")
    ap.add_argument("--model", default=None, help="a model to time against the data")
    a = ap.parse_args(argv)
    model = None
    if a.model:
        import gesturegen

        model = gesturegen.load_model(a.model)
    table, timing = bound(a.speaker_dir, a.clips, a.draws, a.preset, model)
    print(realism.format_table(table, KEYS))
    print(f"\nbeat z over groups of {GROUP} clips; speed r per clip, averaged:")
    for name, value in timing.items():
        print(f"  {name:52s} {value:6.2f}")


if __name__ == "__main__":
    main()
