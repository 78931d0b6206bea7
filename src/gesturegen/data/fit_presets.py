"""Fit the speaker presets to the real statistics by simulation: `python -m
gesturegen.data.fit_presets [NAME ...]` rewrites presets.json (minutes on 2 cores).

Each preset's free parameters (rest joint angles of both arms, the lift into gesture space,
the per-clip rest variation and stroke spread, neck length, face scale, head yaw, habitual
palm orientation) move the 3D body, never the 2D points, so bones stay rigid. The residuals:
the mean 2D pose of the nose and arms, the std of elbows and wrists, the face's points and
every hand point's mean, all in the real speaker's shoulder widths. A damped
Gauss-Newton (Levenberg-Marquardt) with finite differences over a fixed set of simulated
clips (common random numbers, so differences see the parameters, not the noise).
"""

from __future__ import annotations

import json
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from gesturegen import realism
from gesturegen.audio import CLIP_FRAMES, CLIP_SAMPLES
from gesturegen.data import speaker3d as s3
from gesturegen.data import speakers as sp
from gesturegen.data.babble import babble
from gesturegen.data.features import analyse
from gesturegen.data.synthetic import sample_style
from gesturegen.skeleton import frames_major
from gesturegen.writers import atomic_path

FIT_CLIPS = 48  # 36 fitted their own noise: a 300-clip set missed by up to 0.03 SW more
ITERATIONS = 12
JACOBIAN_EVERY = 3  # iterations between finite-difference Jacobians
STEP = 0.5  # finite-difference step in parameter units (degrees, or 1/100 of a gain)
SPEED_GOAL = 2.75  # % SW per frame: inside the 2-3.5 of issue 9, near Oliver's 2.65
STROKE_GOAL = 0.22  # Oliver's share of stroke frames
HAND_SHAPE_GOAL = 34.0  # %, above the 30 asked for, below Oliver's 41: more variation
# blurs the mean hand, whose every point must stay within 0.1 SW of the real one
UPPER_ARM_CV = 4.3  # %, Oliver's (foreshortening of a rigid bone); real bodies stay under 5
LR_CORR_MAX = 0.3  # the goal's 0.4 with a margin (Oliver's model: 0.09)
HAND_L, HAND_R = np.arange(79, 100), np.arange(100, 121)
THUMB_ANGLE = [s3.THUMB_ANGLE] * 2  # speaker3d.hand's defaults, left and right
THUMB_ROOT = [list(s3.THUMB_ROOT)] * 2
FIT_DEFAULTS = {"thumb_angle": THUMB_ANGLE, "thumb_root": THUMB_ROOT}  # fitted, not in BASE
# Parameter groups `--only=NAME` fits alone (indices of the vector _unpack reads). The hand's
# own parameters move no body point, so a fitted body stays exactly where it was.
GROUPS = {"hands": np.r_[21:25, 29, 46, 33:37, 49:55]}  # palm rest, size, root, thumb


def _bank(n: int):
    """The fit's fixed clips: TTS speech where an engine is installed (the speech the
    training data has), else babble; with their prosody and hidden styles. The speech is cut
    from streams exactly as `gesturegen dataset synth --audio tts` cuts it (a clip cut from
    the middle of its own short stream has fewer pauses, so more gestures, than a set's: a
    fit to such clips missed a 300-clip set's wrists by 0.05-0.09 SW)."""
    from gesturegen.data.generate import (CLIPS_PER_TASK, CONTEXT_FRAMES, CONTEXT_SAMPLES,
                                         _speech_waves)
    from gesturegen.data.tts import installed

    waves = []
    if installed():
        for task in range(-(-n // CLIPS_PER_TASK)):
            job = {"seed": 10_000, "task": task, "audio": "tts", "languages": ("en", "cmn")}
            waves += _speech_waves(job, CLIPS_PER_TASK)[0]
        waves = waves[:n]
    else:
        waves = [babble(CLIP_SAMPLES + 2 * CONTEXT_SAMPLES, np.random.default_rng(10_000 + k))
                 for k in range(n)]
    span = CLIP_FRAMES + 2 * CONTEXT_FRAMES  # each clip with the talk around it
    return [(w, analyse(w, span), sample_style(np.random.default_rng(20_000 + k)))
            for k, w in enumerate(waves)]


def _unpack(x: np.ndarray, base: dict) -> dict:
    p = json.loads(json.dumps(base))
    p["rest"] = [x[0:4].tolist(), x[4:8].tolist()]
    p["lift"] = [x[8:12].tolist(), x[12:16].tolist()]
    p["rest_var"] = (np.asarray(sp.BASE["rest_var"]) * abs(x[16]) / 100).tolist()
    p["spread"] = [(np.asarray(sp.BASE["spread"][s]) * max(abs(x[i]) / 100, 0.1)
                    * np.clip(np.abs(x[38 + 4 * s:42 + 4 * s]) / 100, 0.1, 3.0)).tolist()
                   for s, i in ((0, 17), (1, 30))]  # each arm's scale times each joint's
    p["neck_length"] = float(x[18]) / 1000.0
    p["face_scale"] = float(x[19]) / 100.0
    p["head_yaw"] = float(x[20])
    p["hand_rest"] = [x[21:23].tolist(), x[23:25].tolist()]
    p["tempo"] = float(np.clip(x[25] / 100.0, 0.6, 1.6))
    p["hand_var"] = float(np.clip(x[26] / 100.0, 0.3, 2.5))
    p["beat_gain"] = float(np.clip(x[27] / 100.0, 0.3, 2.0))
    p["torso_motion"] = float(np.clip(x[28] / 100.0, 0.2, 4.0))
    p["hand_scale"] = np.clip(x[[29, 46]] / 100.0, 0.7, 1.3).tolist()  # left, right
    p["shoulder_drop"] = (np.clip(x[31:33], -40.0, 60.0) / 1000.0).tolist()  # mm
    p["hand_root"] = (np.clip(x[33:37], -60.0, 60.0) / 1000.0).reshape(2, 2).tolist()  # mm
    p["head_pitch"] = float(np.clip(x[37], -25.0, 25.0))
    p["torso_turn"] = float(np.clip(x[47] / 100.0, 0.1, 3.0))
    p["zoom_var"] = float(np.clip(x[48] / 100.0, 0.1, 2.5))
    p["thumb_angle"] = np.clip(x[49:51], -30.0, 85.0).tolist()  # degrees, left, right
    p["thumb_root"] = (np.clip(x[51:55], -40.0, 40.0) / 1000.0).reshape(2, 2).tolist()  # mm
    return p


def _start(base: dict) -> np.ndarray:
    """The parameter vector of a preset (inverse of _unpack): BASE, or a fitted one to
    resume from."""
    ref = sp.BASE
    ratio = lambda key, i: 100 * base[key][i][0] / ref[key][i][0]  # noqa: E731
    joints = [100 * np.asarray(base["spread"][s]) / np.asarray(ref["spread"][s])
              / ratio("spread", s) * 100 for s in (0, 1)]
    hands = np.broadcast_to(np.asarray(base["hand_scale"], np.float64), (2,))
    return np.array(base["rest"][0] + base["rest"][1] + base["lift"][0] + base["lift"][1]
                    + [100 * base["rest_var"][0] / ref["rest_var"][0], ratio("spread", 0),
                       1000 * base["neck_length"], 100 * base["face_scale"], base["head_yaw"]]
                    + list(np.ravel(base["hand_rest"]))
                    + [100 * base[k] for k in ("tempo", "hand_var", "beat_gain",
                                               "torso_motion")] + [100 * hands[0]]
                    + [ratio("spread", 1)]
                    + list(1000 * np.ravel(base.get("shoulder_drop", ref["shoulder_drop"])))
                    + list(1000 * np.ravel(base.get("hand_root", ref["hand_root"])))
                    + [base.get("head_pitch", 0.0)] + list(joints[0]) + list(joints[1])
                    + [100 * hands[1], 100 * base.get("torso_turn", 1.0),
                       100 * base.get("zoom_var", 1.0)]
                    + list(base.get("thumb_angle", THUMB_ANGLE))
                    + list(1000 * np.ravel(base.get("thumb_root", THUMB_ROOT))), np.float64)


def _simulate(params: dict, bank) -> np.ndarray:
    from gesturegen.data.generate import simulate_in_context

    return np.stack([simulate_in_context(w, style, np.random.default_rng(30_000 + k), params, f)
                     for k, (w, f, style) in enumerate(bank)])


FACE_POINTS = 9 + np.array([0, 4, 8, 12, 16, 19, 24, 30, 36, 45, 48, 54])  # contour, brows...


def _residuals(poses: np.ndarray, real: dict) -> np.ndarray:
    """What the fit drives to zero, each in units of its tolerance: the body's mean pose
    (0.005 SW), the arms' stds (3 % in log), the face's points and every hand point, neck-relative
    (0.015 SW: the goal is every point's mean within 0.1 SW), and the motion figures."""
    syn = sp.pose_moments(poses)
    sw = real["shoulder_width"]
    mean_err = ((syn["mean"] - real["mean"])[sp.BODY_7] / sw / 0.005).ravel()
    arms = [1, 2, 3, 4, 5, 6]
    std_err = (np.log(syn["std"][arms] / real["std"][arms]) / 0.03).ravel()
    face_err = ((syn["mean"] - real["mean"])[FACE_POINTS] / sw / 0.02).ravel()
    # every hand point where the goal measures it, neck-relative (about the arm's wrist the
    # fit left the wrist's own 0.04 SW error on top of each point's)
    hands = ((syn["mean"] - real["mean"])[np.r_[HAND_L, HAND_R]] / sw / 0.015).ravel()
    motion = _motion(poses)
    motion_err = [(motion[0] - SPEED_GOAL) / 0.1, (motion[1] - STROKE_GOAL) / 0.015,
                  (motion[2] - HAND_SHAPE_GOAL) / 2.0,
                  max(0.0, motion[3] - UPPER_ARM_CV) / 0.1,  # one-sided: bones look rigid
                  max(0.0, motion[4] - LR_CORR_MAX) / 0.02]  # one-sided: hands independent
    return np.concatenate([mean_err, std_err, face_err, hands, motion_err])


def _motion(poses: np.ndarray) -> tuple[float, float, float, float, float]:
    """Mean wrist speed (% SW / frame), stroke fraction, hand shape variation (%), the
    upper arms' 2D length CV (%) and the left/right vertical velocity correlation, each
    gesturegen.realism's measure averaged over clips."""
    m = realism.summarize(realism.measures(frames_major(p)) for p in poses)
    return (m["speed_mean"], m["stroke_fraction"], m["hand_shape"], m["bone_cv_upper"],
            m["lr_corr"])


def _jacobian(x, r, base, bank, real, free) -> np.ndarray:
    jac = np.zeros((r.size, x.size))
    for i in free:
        dx = np.zeros_like(x)
        dx[i] = STEP
        jac[:, i] = (_residuals(_simulate(_unpack(x + dx, base), bank), real) - r) / STEP
    return jac


def fit(name: str, bank, iterations: int = ITERATIONS, log=print, start: dict | None = None,
        only: str | None = None) -> dict:
    """Fitted parameters of preset `name` (a real speaker) and its final residual norm;
    from BASE, or from `start` (a preset's parameters: resuming an earlier fit); `only` names
    a group of GROUPS to fit alone, the others held."""
    real = sp.real_stats(name)
    base = dict(sp.BASE, shoulder_px=real["shoulder_width"])
    x = _start({**base, **(start or {}), "shoulder_px": real["shoulder_width"]})
    r = _residuals(_simulate(_unpack(x, base), bank), real)
    damping, jac = 1.0, None
    free = GROUPS[only] if only else np.arange(x.size)
    for it in range(iterations):
        if it % JACOBIAN_EVERY == 0:  # Broyden updates in between
            jac = _jacobian(x, r, base, bank, real, free)[:, free]
        h = jac.T @ jac
        while True:
            step = np.linalg.solve(h + damping * np.diag(np.diag(h) + 1e-6), -jac.T @ r)
            moved = x.copy()
            moved[free] += step
            r_new = _residuals(_simulate(_unpack(moved, base), bank), real)
            if r_new @ r_new < r @ r or damping > 1e4:
                break
            damping *= 4.0
        jac += np.outer(r_new - r - jac @ step, step) / (step @ step)
        if r_new @ r_new < r @ r:
            x, r, damping = moved, r_new, max(damping / 3.0, 1e-3)
        log(f"{name}: iteration {it + 1}, residual {np.sqrt(r @ r / r.size):.3f}")
    out = _unpack(x, base)
    keys = ("shoulder_px", "rest", "lift", "rest_var", "spread", "neck_length", "face_scale",
            "head_yaw", "hand_rest", "tempo", "hand_var", "beat_gain", "torso_motion",
            "hand_scale", "shoulder_drop", "hand_root", "head_pitch", "torso_turn", "zoom_var",
            "thumb_angle", "thumb_root")
    return {k: out[k] for k in keys} | {"fit_rms": float(np.sqrt(r @ r / r.size))}


def _generic(fitted: dict) -> dict:
    """The generic preset: the real speakers' mean parameters at a 256 px shoulder width."""
    names = [n for n in fitted if n != sp.GENERIC]
    out, defaults = {}, {**FIT_DEFAULTS, **sp.BASE}
    for key in ("rest", "lift", "rest_var", "spread", "neck_length", "face_scale", "hand_rest",
                "tempo", "hand_var", "beat_gain", "torso_motion", "hand_scale", "shoulder_drop",
                "hand_root", "head_pitch", "torso_turn", "zoom_var", "thumb_angle", "thumb_root"):
        default = defaults[key]
        shape = np.shape(default) if key != "hand_scale" else (2,)
        out[key] = np.mean([np.broadcast_to(np.asarray(fitted[n].get(key, default),
                                                       np.float64), shape)
                            for n in names], 0).tolist()
    return out | {"shoulder_px": sp.BASE["shoulder_px"], "head_yaw": 0.0}


def _fit_one(job: tuple) -> tuple[str, dict]:
    name, iterations, resume, clips, only = job
    start = sp._fitted().get(name) if resume else None
    return name, fit(name, _bank(clips), iterations, log=lambda m: print(m, flush=True),
                     start=start, only=only)


def main(argv=None) -> None:
    """Arguments: speaker names (default: all), --resume (start from each speaker's fitted
    preset instead of BASE), --iterations=N, --clips=N (the bank: more clips, slower, but
    less of the bank's own noise fitted: refine a resumed fit with a large one), --only=hands
    (with --resume: refit the hands' own parameters alone, the body held)."""
    args = list(argv if argv is not None else sys.argv[1:])
    resume = "--resume" in args
    only = next((a.split("=", 1)[1] for a in args if a.startswith("--only=")), None)
    if only is not None and (only not in GROUPS or not resume):
        raise SystemExit(f"--only takes one of {', '.join(GROUPS)}, with --resume")
    opt = {a.split("=", 1)[0]: int(a.split("=", 1)[1]) for a in args
           if "=" in a and not a.startswith("--only=")}
    iterations, clips = opt.get("--iterations", ITERATIONS), opt.get("--clips", FIT_CLIPS)
    names = [a for a in args if not a.startswith("--")] or sp.real_speakers()
    unknown = [n for n in names if n not in sp.real_speakers()]
    if unknown:
        raise SystemExit(f"unknown speakers {unknown}; the statistics have {sp.real_speakers()}")
    with ProcessPoolExecutor(max_workers=min(2, len(names))) as pool:
        jobs = [pool.submit(_fit_one, (n, iterations, resume, clips, only)) for n in names]
        for job in as_completed(jobs):  # each fit is written as it ends
            name, params = job.result()
            _write({name: params})


def _write(new: dict) -> None:
    # Read what is there only now, so fits of other speakers running beside this one are kept.
    fitted = dict(json.loads(sp.PRESETS_FILE.read_text())["presets"]) \
        if sp.PRESETS_FILE.is_file() else {}
    fitted.update(new)
    fitted[sp.GENERIC] = _generic(fitted)
    doc = {"format": "gesturegen-speaker-presets", "version": 1,
           "note": "fitted by python -m gesturegen.data.fit_presets", "presets": fitted}
    with atomic_path(sp.PRESETS_FILE) as tmp:
        Path(tmp).write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
