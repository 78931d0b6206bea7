"""Motion realism: does a keypoint take move like a person talking (speed, hands, mouth, beats)?

Every measure is taken on one clip or take of (F, 137, 3) pixel keypoints (x, y, c) as
gesturegen writes them. A point with c <= 0 (or a non-finite coordinate) is missing and is
left out of every sum; a measure whose points or frames are all missing is NaN. Lengths are
in shoulder widths, SW = mean over frames of |p2 - p5| (the two shoulders). p_k(t) is point
k at frame t; the wrists are 4 (right) and 7 (left); v(t) = p(t+1) - p(t).

| key | unit | formula |
|---|---|---|
| speed_mean | % SW/frame | 100 mean_{t,w} abs(v_w(t)) / SW, w in {4, 7} |
| speed_p99 | % SW/frame | 99th percentile of the same speeds (both wrists pooled) |
| stroke_fraction | 0..1 | fraction of t with max_w abs(v_w(t)) > 5 % SW |
| lr_corr | r | Pearson r of v_4,y(t) and v_7,y(t) |
| range_x, range_y | SW | mean over w of (P95 - P5 of x_w (or y_w)) / SW |
| wrist_gap | SW | mean_t abs(p4 - p7) / SW |
| hand_shape | % | mean over hands of 100 mean_{t,k} abs(r_k(t) - mean_t r_k) / mean_{t,k} abs(r_k(t)), r_k = finger point k - hand wrist (95 left, 116 right), 20 points |
| bone_cv_upper | % | mean over sides of 100 std_t L / mean_t L, L = abs(p2 - p3), abs(p5 - p6) |
| bone_cv_fore | % | the same for abs(p3 - p4), abs(p6 - p7) |
| shoulder_cv | % | the same for abs(p2 - p5) |
| smoothness | ratio | mean_{t,w} abs(p_w(t+1) - 2 p_w(t) + p_w(t-1)) / mean_{t,w} abs(v_w(t)) |
| lip_gap_mean | px at SW 320 | mean_t abs(p87 - p91) x 320 / SW (inner-lip centres) |
| mouth_closed_silent | 0..1 | fraction of silent frames with the lip gap under 3 px at SW 320 |
| silent_frames | frames | silent frames with both lips produced (summaries weigh the mouth by it) |
| lip_energy_r | r | Pearson r of abs(p87 - p91) and the frame RMS |
| beat_z | z | (S - mean S_shift) / std S_shift, S the wrist-beat score below |
| diversity | px | mean over pairs of takes of mean abs(p_i - p_j) over points produced in both |

Audio (16 kHz mono float): frame i's RMS is taken over its own samples
[round(i sr / fps), round((i + 1) sr / fps)); a frame is silent when its RMS is below
max(P95(RMS) x 10^(-30/20), 1e-3) (``frontend.silent_frames``): 30 dB under the clip's loud
level, or under -60 dBFS whatever the level (noise at 10-30 dB SNR is then not silence).
Beats: S = mean over the two wrists of mean over audio onsets a of exp(-d(a)^2 / (2 x 0.1^2)),
d(a) the distance (s) to the wrist's nearest motion beat (a local minimum of its np.gradient
speed over 3 frames each side, faster than 0.3 x its mean speed: ``metrics.motion_beats``'
rule on the wrists alone); S_shift is the same score for the onsets shifted circularly by 200
offsets evenly spread over [0.5 s, duration - 0.5 s]. Onsets are ``metrics.audio_onsets``.
"""

from __future__ import annotations

import math

import numpy as np

from gesturegen import metrics as M
from gesturegen.frontend import SAMPLE_RATE, check_mono, frame_rms, silent_frames
from gesturegen.skeleton import NUM_KEYPOINTS

# The points measured, gathered once so a long take never copies all 137 points.
_USED = np.r_[2:8, 87, 91, 95:137]  # shoulders, elbows, wrists, inner lips, both hands
_BODY = slice(0, 6)  # points 2..7 in _USED order
_LIPS = (6, 7)  # points 87, 91
_HANDS = (slice(8, 29), slice(29, 50))  # left 95..115, right 116..136; the wrist point first
STROKE_SPEED = 5.0  # % SW per frame: a hand faster than this is in a stroke
LIP_SW = 320.0  # px: lip gaps are reported as if the shoulders were 320 px apart
LIP_CLOSED = 3.0  # px at SW 320 px: a smaller inner-lip gap is a closed mouth
BEAT_SIGMA = 0.1  # s, Gaussian width of the beat score
BEAT_SHIFTS = 200  # circular shifts of the onsets for the chance distribution
BEAT_MIN_SHIFT = 0.5  # s: shifts closer to 0 (or to a full turn) are left out

UNITS = {  # key: (unit, format)
    "speed_mean": ("% SW/frame", "{:.2f}"), "speed_p99": ("% SW/frame", "{:.1f}"),
    "stroke_fraction": ("0..1", "{:.3f}"), "lr_corr": ("r", "{:.2f}"),
    "range_x": ("SW", "{:.2f}"), "range_y": ("SW", "{:.2f}"), "wrist_gap": ("SW", "{:.2f}"),
    "hand_shape": ("%", "{:.1f}"), "bone_cv_upper": ("%", "{:.1f}"),
    "bone_cv_fore": ("%", "{:.1f}"), "shoulder_cv": ("%", "{:.1f}"),
    "smoothness": ("ratio", "{:.2f}"), "lip_gap_mean": ("px @ SW 320", "{:.1f}"),
    "mouth_closed_silent": ("0..1", "{:.2f}"), "lip_energy_r": ("r", "{:.2f}"),
    "silent_frames": ("frames", "{:.0f}"), "beat_z": ("z", "{:.2f}"), "diversity": ("px", "{:.1f}"),
}
# Fractions of frames pooled over clips by their frame counts, not averaged clip by clip: a
# recording with 9 silent frames must not weigh as much as one with 151.
POOLED = {"mouth_closed_silent": "silent_frames"}
AUDIO_KEYS = ("mouth_closed_silent", "silent_frames", "lip_energy_r", "beat_z")

# The paper's released model generating 20 s for Oliver, measured by us with these formulas.
OLIVER = {
    "speed_mean": 2.65, "speed_p99": 15.2, "stroke_fraction": 0.22, "lr_corr": 0.09,
    "range_x": 0.30, "range_y": 0.22, "wrist_gap": 0.77, "hand_shape": 41.0,
    "smoothness": 0.78, "bone_cv_fore": 22.0, "bone_cv_upper": 4.3, "shoulder_cv": 0.9,
}

# What the bundled default must reach on real recorded speech (beat_z on a minute or more).
GOALS = (
    ("speed_mean", ">=", 2.0), ("speed_p99", ">=", 10.0), ("stroke_fraction", ">=", 0.12),
    ("lr_corr", "<=", 0.5), ("range_x", ">=", 0.15), ("wrist_gap", "<=", 1.0),
    ("hand_shape", ">=", 20.0), ("lip_energy_r", ">=", 0.6), ("mouth_closed_silent", ">=", 0.8),
    ("diversity", ">=", 35.0), ("beat_z", ">=", 1.5), ("smoothness", "<=", 0.9),
)

__all__ = ["measures", "diversity", "summarize", "check_goals", "format_table", "frame_rms",
           "OLIVER", "GOALS", "UNITS"]


def _check_kp(kp, name: str = "keypoints") -> np.ndarray:
    a = np.asarray(kp)
    if a.ndim != 3 or a.shape[1:] != (NUM_KEYPOINTS, 3) or a.shape[0] < 1:
        raise ValueError(f"{name}: expected (F >= 1, 137, 3) keypoints (x, y, c), got shape "
                         f"{a.shape}; read files with gesturegen.writers.read_keypoints")
    return a


def _points(kp: np.ndarray) -> np.ndarray:
    """(F, len(_USED), 2) float64 xy of the measured points, NaN where missing."""
    sub = np.take(kp, _USED, axis=1)
    xy = sub[..., :2].astype(np.float64)
    bad = ~(sub[..., 2] > 0) | ~np.isfinite(sub[..., 0]) | ~np.isfinite(sub[..., 1])
    np.copyto(xy, np.nan, where=bad[..., None])
    return xy


def _norm(d: np.ndarray) -> np.ndarray:
    return np.sqrt(d[..., 0] ** 2 + d[..., 1] ** 2)  # np.hypot is 8x slower here


def _mean(x) -> float:
    """Mean of the finite values; NaN (no warning) when there are none."""
    x = np.asarray(x, np.float64)
    ok = np.isfinite(x)
    return float(x[ok].mean()) if ok.any() else math.nan


def _pct(x, q: float) -> float:
    x = np.asarray(x, np.float64)
    x = x[np.isfinite(x)]
    return float(np.percentile(x, q)) if x.size else math.nan


def _corr(a, b) -> float:
    """Pearson r over the frames where both are finite; NaN for < 3 frames or a constant."""
    ok = np.isfinite(a) & np.isfinite(b)
    a, b = a[ok], b[ok]
    if a.size < 3 or a.std() < 1e-12 or b.std() < 1e-12:
        return math.nan
    return float(np.corrcoef(a, b)[0, 1])


def _cv(length: np.ndarray) -> float:
    ok = np.isfinite(length)
    if not ok.any() or length[ok].mean() <= 0:
        return math.nan
    return float(100.0 * length[ok].std() / length[ok].mean())


def _time_mean(x: np.ndarray) -> np.ndarray:
    """NaN-ignoring mean over axis 0 (NaN where a column has no finite value), no warnings."""
    ok = np.isfinite(x)
    total = np.where(ok, x, 0.0).sum(axis=0)
    count = ok.sum(axis=0)
    return np.where(count > 0, total / np.maximum(count, 1), np.nan)


def _hand_shape(hand: np.ndarray) -> float:
    """100 x mean distance of the 20 wrist-relative finger points from their time mean over
    their mean distance to the wrist; hand (F, 21, 2) with the wrist point first."""
    rel = hand[:, 1:] - hand[:, :1]
    size = _mean(_norm(rel))
    if not size > 0:
        return math.nan
    return 100.0 * _mean(_norm(rel - _time_mean(rel))) / size


def _motion(p: np.ndarray, sw: float) -> dict:
    """The wrist, bone and hand measures of one clip's gathered points p."""
    body = p[:, _BODY]
    wr = body[:, [2, 5]]  # (F, 2 wrists, 2)
    v = wr[1:] - wr[:-1]
    speed = _norm(v)  # px per frame, (F - 1, 2)
    pct_sw = 100.0 * speed / sw
    fast = np.fmax(pct_sw[:, 0], pct_sw[:, 1])  # the faster wrist; NaN only if both missing
    fast = fast[np.isfinite(fast)]
    acc = _norm(wr[2:] - 2.0 * wr[1:-1] + wr[:-2])
    mean_speed = _mean(speed)
    side = lambda a, b, c, d: _mean([_cv(_norm(body[:, a] - body[:, b])),  # noqa: E731
                                     _cv(_norm(body[:, c] - body[:, d]))])
    spread = lambda axis: _mean([(_pct(wr[:, w, axis], 95) - _pct(wr[:, w, axis], 5)) / sw  # noqa: E731
                                 for w in (0, 1)])
    return {
        "speed_mean": _mean(pct_sw), "speed_p99": _pct(pct_sw, 99),
        "stroke_fraction": float(np.mean(fast > STROKE_SPEED)) if fast.size else math.nan,
        "lr_corr": _corr(v[:, 0, 1], v[:, 1, 1]),
        "range_x": spread(0), "range_y": spread(1),
        "wrist_gap": _mean(_norm(wr[:, 0] - wr[:, 1])) / sw,
        "hand_shape": _mean([_hand_shape(p[:, h]) for h in _HANDS]),
        "bone_cv_upper": side(0, 1, 3, 4), "bone_cv_fore": side(1, 2, 4, 5),
        "shoulder_cv": _cv(_norm(body[:, 0] - body[:, 3])),
        "smoothness": _mean(acc) / mean_speed if mean_speed > 0 else math.nan,
    }


def _nearest(times: np.ndarray, sorted_beats: np.ndarray) -> np.ndarray:
    """Distance from each time to the nearest beat (sorted_beats non-empty)."""
    i = np.clip(np.searchsorted(sorted_beats, times), 1, sorted_beats.size - 1)
    if sorted_beats.size == 1:
        return np.abs(times - sorted_beats[0])
    return np.minimum(np.abs(times - sorted_beats[i - 1]), np.abs(times - sorted_beats[i]))


def _wrist_beats(wr: np.ndarray, fps: float) -> list:
    """Motion beats (s) of each wrist, metrics.motion_beats' rule on NaN-masked points."""
    beats = []
    for w in range(wr.shape[1]):
        speed = _norm(np.gradient(wr[:, w], axis=0)) if len(wr) >= 2 else np.zeros(len(wr))
        minima = M._local_minima(speed, M.BC_ORDER)  # NaN never makes a minimum
        ref = _mean(speed)
        beats.append(np.sort(minima[speed[minima] > M.BC_SPEED_THRESHOLD * ref]) / fps
                     if ref > 0 else np.zeros(0))
    return beats


def _beat_z(wr: np.ndarray, wave: np.ndarray, fps: float) -> float:
    duration = len(wr) / fps
    if duration <= 2 * BEAT_MIN_SHIFT:
        return math.nan
    onsets = M.audio_onsets(wave)
    onsets = onsets[onsets < duration]
    beats = _wrist_beats(wr, fps)
    if onsets.size == 0 or all(b.size == 0 for b in beats):
        return math.nan
    shifts = np.linspace(BEAT_MIN_SHIFT, duration - BEAT_MIN_SHIFT, BEAT_SHIFTS)
    times = np.concatenate([onsets[None], (onsets[None] + shifts[:, None]) % duration])
    score = np.zeros(len(times))
    for b in beats:  # a wrist without beats adds 0 to the real and the shifted scores alike
        if b.size:
            d = _nearest(times.ravel(), b).reshape(times.shape)
            score += np.exp(-d ** 2 / (2 * BEAT_SIGMA ** 2)).mean(axis=1) / len(beats)
    null = score[1:]
    return float((score[0] - null.mean()) / null.std()) if null.std() > 1e-12 else math.nan


def _audio_measures(p: np.ndarray, sw: float, audio, fps: float, sample_rate: int) -> dict:
    if int(sample_rate) != SAMPLE_RATE:
        raise ValueError(f"audio: the realism measures take {SAMPLE_RATE} Hz audio, got "
                         f"{sample_rate} Hz; load it with gesturegen.audio.load_audio")
    wave = check_mono(audio)
    rms = frame_rms(wave, len(p), fps, sample_rate)
    gap = _norm(p[:len(rms), _LIPS[0]] - p[:len(rms), _LIPS[1]])
    silent = silent_frames(rms)
    closed = gap * LIP_SW / sw < LIP_CLOSED
    counted = silent & np.isfinite(gap * LIP_SW / sw)
    return {
        "mouth_closed_silent": float(closed[counted].mean()) if counted.any() else math.nan,
        "silent_frames": int(counted.sum()),
        "lip_energy_r": _corr(gap, rms),
        "beat_z": _beat_z(p[:, _BODY][:, [2, 5]], wave, fps),
    }


def measures(kp, audio=None, fps: float = 15.0, sample_rate: int = SAMPLE_RATE) -> dict:
    """The realism measures of one clip or take (see the module docstring for each formula).

    kp: (F, 137, 3) pixels (x, y, c), c <= 0 = missing. audio: the clip's mono wave at 16 kHz
    (the audio keys are present only when it is given). Missing data gives NaN, not an error.
    """
    kp = _check_kp(kp)
    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps}")
    p = _points(kp)
    sw = _mean(_norm(p[:, 0] - p[:, 3]))
    sw = sw if sw > 0 else math.nan  # no shoulders: every SW-relative measure is NaN
    out = _motion(p, sw)
    out["lip_gap_mean"] = _mean(_norm(p[:, _LIPS[0]] - p[:, _LIPS[1]])) * LIP_SW / sw
    if audio is not None:
        out.update(_audio_measures(p, sw, audio, fps, sample_rate))
    return out


def diversity(takes) -> float:
    """Mean pairwise distance (px) between takes (K >= 2 arrays (F, 137, 3), one per seed):
    mean over pairs i < j of mean abs(p_i - p_j) over the (frame, point)s produced (c > 0)
    in both; NaN when no pair shares a produced point."""
    arrs = [_check_kp(t, f"take {i}") for i, t in enumerate(takes)]
    if len(arrs) < 2:
        raise ValueError(f"diversity needs at least 2 takes, got {len(arrs)}")
    if any(a.shape != arrs[0].shape for a in arrs):
        raise ValueError(f"diversity: takes differ in shape {sorted({a.shape for a in arrs})}; "
                         f"give takes of the same audio")
    pair_means = []
    for i in range(len(arrs)):
        for j in range(i + 1, len(arrs)):
            both = (arrs[i][..., 2] > 0) & (arrs[j][..., 2] > 0)
            d = _norm(arrs[i][..., :2].astype(np.float64) - arrs[j][..., :2])
            pair_means.append(float(d[both].mean()) if both.any() else math.nan)
    return _mean(pair_means)


def summarize(per_clip) -> dict:
    """Mean of each measure over clips, NaN-ignoring (NaN where no clip has a value); the
    fractions of POOLED are weighted by their clips' frame counts."""
    per_clip = list(per_clip)
    if not per_clip:
        raise ValueError("summarize: no clips to summarise")
    keys = list(dict.fromkeys(k for row in per_clip for k in row))
    out = {k: _mean([row.get(k, math.nan) for row in per_clip]) for k in keys}
    for key, count in POOLED.items():
        pairs = [(row.get(key, math.nan), row.get(count, math.nan)) for row in per_clip]
        pairs = np.array([(v, n) for v, n in pairs if math.isfinite(v) and math.isfinite(n)])
        if len(pairs) and pairs[:, 1].sum() > 0:
            out[key] = float((pairs[:, 0] * pairs[:, 1]).sum() / pairs[:, 1].sum())
    return out


def check_goals(summary: dict) -> list:
    """(key, value, goal, met) for each of GOALS: goal as text ('>= 2'), met True / False, or
    None where the summary has no finite value for the key (not measured)."""
    out = []
    for key, op, target in GOALS:
        value = summary.get(key)
        value = float(value) if value is not None else math.nan
        met = None if not math.isfinite(value) else (
            value >= target if op == ">=" else value <= target)
        out.append((key, value, f"{op} {target:g}", met))
    return out


def _fmt(value, spec: str) -> str:
    if value is None or not math.isfinite(float(value)):
        return "-"
    return spec.format(float(value))


def format_table(rows: dict, keys=None, goals: str | None = None) -> str:
    """Plain-text table: one column per row name (e.g. "data", "model", "Oliver"), one line
    per measure with its unit. With goals = a row name, a last column gives each goal and
    whether that row meets it ("yes", "NO", "-" when not measured)."""
    if keys is None:
        present = {k for r in rows.values() for k in r}
        keys = [k for k in UNITS if k in present] + sorted(present - set(UNITS))
    marks = {k: (g, m) for k, _, g, m in check_goals(rows[goals])} if goals else {}
    header = ["measure", "unit"] + list(rows) + (["goal"] if goals else [])
    lines = []
    for k in keys:
        unit, spec = UNITS.get(k, ("", "{:.3g}"))
        cells = [k, unit] + [_fmt(r.get(k), spec) for r in rows.values()]
        if goals:
            g, m = marks.get(k, ("", None))
            cells.append(f"{g} {'-' if m is None else 'yes' if m else 'NO'}" if g else "")
        lines.append(cells)
    widths = [max(len(x[c]) for x in [header] + lines) for c in range(len(header))]
    fmt_line = lambda cells: "  ".join(  # noqa: E731
        c.ljust(w) if i < 2 or i == len(header) - 1 and goals else c.rjust(w)
        for i, (c, w) in enumerate(zip(cells, widths))).rstrip()
    return "\n".join([fmt_line(header), fmt_line(["-" * w for w in widths])]
                     + [fmt_line(x) for x in lines])
