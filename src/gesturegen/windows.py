"""Long audio in windows: the window plan and a cross-fade that keeps motion speed."""

from __future__ import annotations

import numpy as np

MAX_FADE_GAIN = 2.0  # the cross-fade scales motion by at most this (or 1 / this)

__all__ = ["plan_windows", "crossfade_into", "long_pauses"]


def plan_windows(num_frames: int, window: int, overlap: int, align: int = 1) -> list[tuple]:
    """Cut [0, num_frames) into windows of `window` frames overlapping by at least `overlap`.

    Starts are multiples of `align` frames so each starts on a whole audio sample. The last
    window ends at num_frames and is at least `window` long, so no window is a short stub.
    """
    if num_frames <= window:
        return [(0, num_frames)]
    step = max(align, (window - overlap) // align * align)
    starts = list(range(0, num_frames - window, step))
    last = (num_frames - window) // align * align
    if last > starts[-1]:
        starts.append(last)
    return [(s, s + window) for s in starts[:-1]] + [(starts[-1], num_frames)]


def long_pauses(silent: np.ndarray, min_frames: int, margin: int) -> list[tuple[int, int]]:
    """Frame spans [a, b) to render as silence on their own: each run of at least
    `min_frames` silent frames, less `margin` frames at an end next to sound (an end at the
    input's start or end keeps its frames). The whole input silent gives no span: it is one
    silent pass already."""
    silent = np.asarray(silent, dtype=bool)
    if silent.all():
        return []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], silent.astype(np.int8), [0]])))
    spans = []
    for a, b in zip(edges[::2], edges[1::2]):
        if b - a < min_frames:
            continue
        a2, b2 = (a if a == 0 else a + margin), (b if b == silent.size else b - margin)
        if b2 > a2:
            spans.append((int(a2), int(b2)))
    return spans


def crossfade_into(out: np.ndarray, chunk: np.ndarray, start: int, prev_end: int) -> None:
    """Write `chunk` at `start` into `out`, blending over [start, prev_end), the part the
    previous window already wrote: its weight w falls from 1 to 0 as the new one's rises.

    A plain linear fade of two windows that move independently averages their motion out
    (speed falls to sqrt(w^2 + (1-w)^2) of theirs, 0.71x mid-fade). Here the windows' means
    over the overlap are faded linearly and their deviations from those means are faded and
    scaled by 1 / sqrt(w^2 + (1-w)^2), then by a per-point gain that peaks mid-fade and
    makes the mean squared velocity over the overlap that of the frames on either side
    (a window's own edge frames move faster than its middle, so they are not the target)."""
    n = max(0, min(prev_end - start, len(chunk)))
    if n:
        a, b = out[start:start + n].astype(np.float64), chunk[:n].astype(np.float64)
        w = ((np.arange(n) + 0.5) / n)[:, None, None]
        mean_a, mean_b = a.mean(axis=0), b.mean(axis=0)
        base = (1 - w) * mean_a + w * mean_b + ((1 - w) * (a - mean_a) + w * (b - mean_b)) / (
            np.sqrt(w ** 2 + (1 - w) ** 2))
        bump = np.sin(np.pi * w) ** 2 * (base - ((1 - w) * mean_a + w * mean_b))
        target = (_mean_sq_speed(out[max(0, start - n):start + 1], a)
                  + _mean_sq_speed(chunk[n - 1:2 * n], b)) / 2
        out[start:start + n] = base + _bump_gain(base, bump, target) * bump
    out[start + n:start + len(chunk)] = chunk[n:]


def _mean_sq_speed(x: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """Mean squared velocity per point (over time, x and y) of (T, 2, P) frames."""
    x = np.asarray(x if len(x) > 2 else fallback, dtype=np.float64)
    return np.mean(np.diff(x, axis=0) ** 2, axis=(0, 1)) if len(x) > 1 else np.zeros(x.shape[2])


def _bump_gain(base: np.ndarray, bump: np.ndarray, target: np.ndarray) -> np.ndarray:
    """k per point with mean |d(base + k bump)/dt|^2 = target, the root nearest 0, clipped
    so the faded deviations are scaled by at most MAX_FADE_GAIN (or 1 / MAX_FADE_GAIN)."""
    if len(base) < 2:
        return np.zeros(base.shape[2])
    u, z = np.diff(base, axis=0), np.diff(bump, axis=0)
    qa, qb, qc = (np.mean(x * y, axis=(0, 1)) for x, y in ((z, z), (u, z), (u, u)))
    disc = qb ** 2 - qa * (qc - target)  # of qa k^2 + 2 qb k + qc - target = 0
    root = np.sqrt(np.maximum(disc, 0.0))
    lo, hi = -qb - root, -qb + root
    k = np.where(np.abs(lo) < np.abs(hi), lo, hi)  # no real root: -qb, the closest speed
    safe = qa > 1e-12 * np.maximum(qc, 1e-30)
    k = np.divide(k, qa, out=np.zeros_like(qa), where=safe)
    return np.clip(k, 1 / MAX_FADE_GAIN - 1, MAX_FADE_GAIN - 1)
