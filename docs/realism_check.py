"""Does a model gesture like a person? The default-model goals, measured on real speech.

    python docs/realism_check.py --model default speech1.wav [speech2.flac ...] [--json out]
        [--speaker xing]

For each recording: the realism measures of seed 0's take (gesturegen.realism, the take
`gesturegen synth` gives by default) and the seed diversity over --seeds takes; then, over all
of them, the goals of realism.GOALS met or not, beside the same goals on the measures averaged
over the --seeds takes (a single take's beat z or mouth is one draw of a noisy figure),
and the canvas and clip-end checks: no produced point off the canvas for 12 evenly spaced
learned templates or any seed, the last frames' wrist speed against the clip's median and
against the same frames when the speech goes on (the recording cut short), and a still body
with a shut mouth on silence. --speaker PRESET adds a reference row: the synthetic
speaker the model was trained on (gesturegen.data.synthetic), driven by the same recordings with
--seeds hidden styles, its diversity taken with the neck of every take put where the first
take's is (the model works neck-relative, so framing is no diversity it can make).

Seed diversity is a mean over pairs of takes, so --seeds sets how good an estimate it is: 4
seeds give 6 pairs, and on the previous default seeds 0-3 gave 19.0 px where seeds 0-7 give
27.0 and six other sets of 4 fitted draws 26-30 (VE9QRP). Hence the default of 8 (28 pairs).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

import gesturegen
from gesturegen import realism
from gesturegen.audio import SAMPLE_RATE, load_audio, num_frames

END_FRAMES = 8  # frames at a clip's end whose wrist speed is compared with the median
CUTS = (0.3, 0.45, 0.6, 0.75)  # where end_cut cuts a recording, as shares of its length
SILENCE_S = 5.0  # seconds of near-silence for the stillness check


def off_canvas(kp: np.ndarray, canvas) -> int:
    """Produced points (c > 0) outside the canvas, counted over frames."""
    xy, c = kp[..., :2], kp[..., 2] > 0
    out = (xy[..., 0] < 0) | (xy[..., 0] > canvas[0]) | (xy[..., 1] < 0) | (xy[..., 1] > canvas[1])
    return int((out & c).sum())


def wrist_speed(kp: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.diff(kp[:, [4, 7], :2], axis=0), axis=-1).mean(-1)


def end_jerk(kp: np.ndarray) -> float:
    """Largest wrist speed of the last END_FRAMES frames over the clip's median speed."""
    v = wrist_speed(kp)
    return float(v[-END_FRAMES:].max() / max(np.median(v), 1e-9))


def end_speed(kp: np.ndarray) -> float:
    """Mean wrist speed of the last END_FRAMES frames over the clip's median speed."""
    v = wrist_speed(kp)
    return float(v[-END_FRAMES:].mean() / max(np.median(v), 1e-9))


def end_rank(kp: np.ndarray) -> float:
    """Share of the clip's END_FRAMES-frame windows whose largest wrist speed is below the
    last window's: about 0.5 on average where the end moves like the rest of the clip, 1.0
    where the end is the fastest part. (end_jerk alone cannot tell an edge artefact from a
    stroke: in 600 clips of the default model's training data an 8-frame window's largest
    speed is 2.6x the clip's median, and 79 % of the clips fail end_jerk <= 1.5.)"""
    v = wrist_speed(kp)
    peaks = np.array([v[i:i + END_FRAMES].max() for i in range(len(v) - END_FRAMES + 1)])
    return float((peaks[:-1] < peaks[-1]).mean()) if len(peaks) > 1 else float("nan")


def end_cut(model, wave: np.ndarray, takes: list) -> float:
    """Is a fast clip end the clip's edge or its speech? The recording is cut at CUTS; the
    cut take's last END_FRAMES frames' largest wrist speed over that of the same frames in
    the whole take of the same seed (takes[s] is seed s's), the median over cuts and seeds:
    about 1 where the end moves as that speech does anyway, above 1 where the edge itself
    speeds the wrists."""
    ratios = []
    for s, take in enumerate(takes):
        whole = wrist_speed(take)
        for share in CUTS:
            cut = wrist_speed(model.synthesize(wave[:int(share * len(wave))], seed=s)[0])
            n = len(cut)
            ratios.append(cut[-END_FRAMES:].max() / max(whole[n - END_FRAMES:n].max(), 1e-9))
    return float(np.median(ratios))


def check(model_name: str, paths: list[str], seeds: int = 8, templates: int = 12) -> dict:
    model = gesturegen.load_model(model_name)
    canvas = model.config.canvas
    report = {"model": model_name, "recordings": [], "off_canvas": {}}
    for path in paths:
        wave = load_audio(path)
        takes = [model.synthesize(wave, seed=s)[0] for s in range(seeds)]
        per_take = [realism.measures(t, audio=wave) for t in takes]
        m = dict(per_take[0])
        m["diversity"] = realism.diversity(takes)
        m["end_jerk"] = max(end_jerk(t) for t in takes)
        m["end_speed"] = max(end_speed(t) for t in takes)
        m["end_rank"] = float(np.mean([end_rank(t) for t in takes]))
        m["end_cut"] = end_cut(model, wave, takes[:4])  # seeds 0-3
        every = realism.summarize(per_take)
        every["diversity"] = m["diversity"]
        report["recordings"].append({"file": path, "seconds": len(wave) / SAMPLE_RATE,
                                     "measures": m, "seeds_mean": every})
        report["off_canvas"][f"{path} seeds"] = sum(off_canvas(t, canvas) for t in takes)
    n = 0 if model.templates is None else len(model.templates)
    wave = load_audio(paths[0])
    for k in np.linspace(0, n - 1, templates).round().astype(int) if n else []:
        kp = model.synthesize(wave, template_index=int(k))[0]
        report["off_canvas"][f"template {k}"] = off_canvas(kp, canvas)
    rng = np.random.default_rng(0)
    hush = (rng.normal(0, 1e-4, int(SILENCE_S * SAMPLE_RATE))).astype(np.float32)
    kp = model.synthesize(hush, seed=0)[0]
    sw = np.linalg.norm(kp[:, 2, :2] - kp[:, 5, :2], axis=-1).mean()
    gap = np.linalg.norm(kp[:, 87, :2] - kp[:, 91, :2], axis=-1) * 320.0 / sw
    report["silence"] = {"wrist_speed": float(wrist_speed(kp).mean() / sw * 100),
                         "mouth_closed": float((gap < 3.0).mean())}
    for key, name in (("measures", ""), ("seeds_mean", "_seeds_mean")):
        summary = realism.summarize([r[key] for r in report["recordings"]])
        long = [r[key]["beat_z"] for r in report["recordings"] if r["seconds"] >= 60]
        summary["beat_z"] = float(np.mean(long)) if long else math.nan  # goal: a minute or more
        report["summary" + name] = summary
        report["goals" + name] = realism.check_goals(summary)
    return report


def speaker_row(preset: str, path: str, seeds: int = 8) -> dict:
    """The realism measures of the synthetic speaker itself on a recording (see the top)."""
    from gesturegen.data.synthetic import sample_style, simulate_clip

    wave = load_audio(path)
    n = num_frames(len(wave))
    takes = []
    for s in range(seeds):
        rng = np.random.default_rng(s)
        pose = simulate_clip(wave, sample_style(rng), rng, n_frames=n, preset=preset)["pose"]
        takes.append(np.ascontiguousarray(pose.transpose(0, 2, 1)))
    m = realism.summarize([realism.measures(t, audio=wave) for t in takes])
    aligned = []
    for t in takes:
        a = t.copy()
        a[..., :2] += takes[0][:, 1:2, :2] - t[:, 1:2, :2]
        a[t[..., 2] <= 0] = 0
        aligned.append(a)
    m["diversity"] = realism.diversity(aligned)
    return m


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("audio", nargs="+")
    ap.add_argument("--model", default="default")
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--json", default=None)
    ap.add_argument("--speaker", default=None, help="a speaker preset (xing): its own row")
    args = ap.parse_args(argv)
    report = check(args.model, args.audio, args.seeds)
    rows = {r["file"].rsplit("/", 1)[-1][:18]: r["measures"] for r in report["recordings"]}
    if args.speaker:
        report["speaker"] = realism.summarize([speaker_row(args.speaker, p, args.seeds)
                                               for p in args.audio])
        rows[f"speaker {args.speaker}"] = report["speaker"]
    rows["Oliver"] = realism.OLIVER
    print(realism.format_table(rows))
    print("\ngoals (recordings averaged, the mouth pooled over silent frames; beat_z over "
          "recordings of a minute or more):")
    print(f"  {'':20s} {'seed 0':>8s}  {'':8s} {'':3s}  {f'seeds 0-{args.seeds - 1}':>10s}")
    mark = lambda met: "-" if met is None else "yes" if met else "NO"  # noqa: E731
    for (key, value, goal, met), (_, v_all, _, m_all) in zip(report["goals"],
                                                              report["goals_seeds_mean"]):
        print(f"  {key:20s} {value:8.3f}  {goal:8s} {mark(met):3s}  {v_all:10.3f} {mark(m_all)}")
    bad = {k: v for k, v in report["off_canvas"].items() if v}
    print(f"off-canvas points: {sum(report['off_canvas'].values())} ({bad or 'none'})")
    jerk = max(r["measures"]["end_jerk"] for r in report["recordings"])
    mean = max(r["measures"]["end_speed"] for r in report["recordings"])
    ranks = ", ".join(f"{r['measures']['end_rank']:.2f}" for r in report["recordings"])
    print(f"clip end: last {END_FRAMES} frames' wrist speed at most {jerk:.2f}x the median at "
          f"their fastest, {mean:.2f}x on average; faster than {ranks} of the clip's own "
          f"{END_FRAMES}-frame windows (seeds averaged)")
    cuts = ", ".join(f"{r['measures']['end_cut']:.2f}" for r in report["recordings"])
    print(f"clip end against the same speech mid-clip (the recordings cut at "
          f"{', '.join(f'{c:.0%}' for c in CUTS)}): {cuts}x (about 1: no edge artefact)")
    s = report["silence"]
    print(f"silence: wrist speed {s['wrist_speed']:.2f} % SW/frame, mouth closed in "
          f"{100 * s['mouth_closed']:.0f} % of frames")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(report, f, indent=1, default=float)


if __name__ == "__main__":
    main()
