"""Gesture phases for the synthetic speaker: rest, preparation, stroke, hold, retraction.

After McNeill and Kendon: speech comes in phrases; a phrase may carry a gesture unit made of
strokes whose apex lands on a prosodic peak, holds between them, and a retraction to rest in
the pause after it. Each arm has its own phases; a unit is one-handed, two-handed with each
hand on its own, or mirrored. Beats ride on strong syllable onsets: a drop and rise of the
forearm with a small sideways loop, so the hand slows at the onset without stopping (the
motion beat of BEAT/EMAGE: a speed minimum of a moving joint). Every movement between two
keyframes follows a minimum-jerk profile (Flash and Hogan 1985), the bell-shaped speed of
human reaching.

An arm's state is a vector of STATE_DIM numbers: four joint angles (abduction, flexion,
internal rotation, elbow flexion; radians), forearm pronation and wrist flexion (radians),
the curl of the five fingers (0 open .. 1 closed) and their spread (0 .. 1).
"""

from __future__ import annotations

import numpy as np

ANGLES = slice(0, 4)  # abduction, flexion, internal rotation, elbow flexion
PRONATION, WRIST_FLEX = 4, 5
CURL = slice(6, 11)  # thumb, index, middle, ring, pinky
SPREAD = 11
STATE_DIM = 12
# Hand shapes: finger curl (thumb .. pinky), spread, pronation and wrist flexion (degrees).
SHAPES = {
    "relaxed": ([0.35, 0.35, 0.45, 0.5, 0.55], 0.2, -10.0, 10.0),
    "open": ([0.05, 0.0, 0.0, 0.05, 0.1], 0.9, 55.0, -5.0),  # palm up, fingers apart
    "point": ([0.65, 0.0, 0.95, 0.95, 0.95], 0.1, -25.0, 5.0),
    "grip": ([0.5, 0.5, 0.3, 0.35, 0.4], 0.25, 15.0, 15.0),  # thumb meets index: precision
    "fist": ([0.7, 0.85, 0.9, 0.9, 0.9], 0.0, 5.0, 10.0),
}
SHAPE_NAMES = tuple(SHAPES)
PHRASE_LOUDNESS = 0.3  # loudness (0..1) above which a frame is speech
PHRASE_MERGE = 6  # frames: pauses shorter than this do not end a phrase (0.4 s)
RETRACT_GAP = 11  # frames: a pause at least this long sends the hands back to rest (0.73 s)
BEAT_FRAMES = (8.0, 10.0)  # a beat's duration (0.53-0.67 s), see beats()
BEAT_CHANCE = 0.9  # of a strong onset getting a beat, times the style's beat_rate_gain
BEAT_DROP = np.radians([2.0, 6.0, -4.0, -18.0])  # a beat's full drop, per joint
BEAT_LOOP = np.radians([0.0, 0.0, 7.2, 0.0])  # its sideways swing (internal rotation)
MODES = ("none", "right", "left", "both", "mirror")  # who gestures in a phrase
# frames before a clip's first frame where its plan starts: a clip is cut from talk that was
# going on, so a first stroke's preparation may begin before it; planned from frame 0, the
# arms had to reach it in a frame or two, and every clip began with a lurch (the wrists' first
# step 3x their median speed, docs/results.md (v))
LEAD_FRAMES = 12.0


def hand_shape(name: str) -> np.ndarray:
    """The hand part of a state (indices 4..11) for a named shape."""
    curl, spread, pron, flex = SHAPES[name]
    return np.concatenate([np.radians([pron, flex]), curl, [spread]])


def min_jerk(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk position profile on [0, 1]: 10u^3 - 15u^4 + 6u^5."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def trajectory(keys: list[tuple[float, np.ndarray]], n: int) -> np.ndarray:
    """States (n, STATE_DIM) through keyframes (time in frames, state), minimum jerk between
    consecutive keys; the first state before the first key, the last after the last."""
    keys = sorted(keys, key=lambda k: k[0])
    times = np.array([k[0] for k in keys], np.float64)
    states = np.stack([k[1] for k in keys])
    t = np.arange(n, dtype=np.float64)
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(keys) - 1)
    j = np.minimum(i + 1, len(keys) - 1)
    span = np.maximum(times[j] - times[i], 1e-9)
    u = np.where(j > i, (t - times[i]) / span, 0.0)
    s = min_jerk(u)[:, None]
    return states[i] + (states[j] - states[i]) * s


def phrases(loudness: np.ndarray) -> list[tuple[int, int]]:
    """Speech phrases as (first, last) frames: loud runs with short pauses merged."""
    loud = np.concatenate([[False], loudness > PHRASE_LOUDNESS, [False]])
    edges = np.flatnonzero(np.diff(loud.astype(np.int8)))
    runs = [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2])]
    merged: list[list[int]] = []
    for a, b in runs:
        if merged and a - merged[-1][1] <= PHRASE_MERGE:
            merged[-1][1] = b
        else:
            merged.append([a, b])
    return [(a, b) for a, b in merged if b - a >= 3]


def _beat(tau: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """A beat over `width` frames centred on tau = 0: the drop cos^2(pi tau / w), deepest at
    0, and the sideways swing sin(pi tau / w) cos^2(pi tau / w), fastest at 0. Both have zero
    velocity at the edges, so a beat starts and ends smoothly."""
    inside = np.abs(tau) < width / 2
    c, s = np.cos(np.pi * tau / width), np.sin(np.pi * tau / width)
    return np.where(inside, c * c, 0.0), np.where(inside, s * c * c, 0.0)


class ArmPlanner:
    """Keyframes of one arm through a clip: its rest, its gesture space, its own phases."""

    def __init__(self, rest: np.ndarray, space, style: dict, rng: np.random.Generator):
        self.rest, self.space, self.style, self.rng = rest, space, style, rng
        self.keys: list[tuple[float, np.ndarray]] = []
        self.t = -1e9  # time of the last key
        self.state = rest

    def key(self, t: float, state: np.ndarray) -> None:
        t = max(t, self.t + 1.0)  # keys at least a frame apart
        self.keys.append((t, state))
        self.t, self.state = t, state

    def target(self, shape: str | None = None) -> np.ndarray:
        """A stroke's apex: a point of the gesture space with a hand shape."""
        rng, amp = self.rng, self.style["amplitude"]
        s = self.rest.copy()
        s[ANGLES] += self.space["lift"] * amp * rng.uniform(0.5, 1.3)
        s[ANGLES] += self.space["spread"] * amp * rng.normal(0.0, 1.0, 4)
        if shape is None:
            p = np.asarray(self.style["shape_probs"])
            shape = SHAPE_NAMES[rng.choice(len(SHAPE_NAMES), p=p / p.sum())]
        relaxed = hand_shape("relaxed")
        s[4:] = relaxed + self.style["hand_var"] * (hand_shape(shape) - relaxed)
        s[4:] += rng.normal(0.0, 1.0, STATE_DIM - 4) * np.concatenate(
            [np.radians([15.0, 8.0]), np.full(5, 0.08), [0.1]])
        return s

    def unit(self, start: int, end: int, apexes: list[float], follow=None) -> list:
        """A gesture unit over the phrase [start, end] with strokes at `apexes`; `follow`
        replays another arm's strokes (a mirrored two-handed gesture)."""
        rng = self.rng
        tempo = self.style["tempo"]
        plan = follow or []
        if follow is None:
            for apex in apexes:
                goal = self.target()
                back = np.zeros(STATE_DIM)  # the stroke moves down and out: prepare up and in
                back[ANGLES] = self.space["prep"] * rng.uniform(0.6, 1.4) * self.style["amplitude"]
                plan.append((apex, goal, back, rng.uniform(2.0, 4.0) / tempo,
                             rng.uniform(3.0, 6.0) / tempo))
        for apex, goal, back, stroke, prep in plan:
            lag = rng.uniform(0.0, 1.0) if follow is not None else 0.0
            begin = apex + lag - stroke
            if begin - prep > self.t + 1.0:
                self.key(begin - prep, self.state)  # hold until the preparation starts
            self.key(begin, goal + back)
            self.key(apex + lag, goal)
        if end - self.t > 2:
            self.key(end + rng.uniform(0.0, 3.0), self.state + self._settle())  # post-stroke hold
        return plan

    def _settle(self) -> np.ndarray:
        drift = np.zeros(STATE_DIM)
        drift[ANGLES] = self.rng.normal(0.0, np.radians(3.0), 4)
        return drift

    def retract(self, t: float, full: bool) -> None:
        """Back to rest (full) or half way towards it, a partial retraction."""
        dur = self.rng.uniform(5.0, 9.0) / self.style["tempo"]
        goal = self.rest if full else 0.5 * (self.rest + self.state)
        if t > self.t:
            self.key(t, self.state)
        self.key(t + dur, goal.copy())


def _apexes(events: np.ndarray, strength: np.ndarray, start: int, end: int, threshold: float,
            rng) -> list[float]:
    """Stroke apex times in a phrase: strong prosodic events at least 8-14 frames apart."""
    inside = (events >= start + 2) & (events <= end + 1) & (strength >= threshold)
    out: list[float] = []
    for t in events[inside]:
        if not out or t - out[-1] >= rng.uniform(8.0, 14.0):
            out.append(float(t))
    return out or [float(start + min(4, (end - start) // 2 + 1))]


def plan_arms(feats: dict, rest: np.ndarray, space: dict, style: dict, rng,
              n: int) -> tuple[np.ndarray, np.ndarray]:
    """States (2, n, STATE_DIM) of the (left, right) arms and their stroke activity (2, n).

    rest (2, STATE_DIM) is each arm's rest state; `space` holds per arm the mean lift
    towards gesture space ("lift"), its spread ("spread") and the preparation offset ("prep"),
    each (2, 4) radians; style the clip's hidden factors.
    """
    events = np.concatenate([feats["onsets"], feats["pitch_peaks"]])
    strength = np.concatenate([feats["onset_strength"],
                               np.clip(0.55 + feats["pitch_strength"] / 10.0, 0.0, 1.0)])
    order = np.argsort(events, kind="stable")
    events, strength = events[order], strength[order]
    arms = [ArmPlanner(rest[s], {k: v[s] for k, v in space.items()}, style, rng)
            for s in range(2)]
    spans = phrases(feats["loudness"])
    for arm in arms:
        mid_phrase = bool(spans) and spans[0][0] <= 1
        arm.key(-LEAD_FRAMES, arm.target("relaxed") if mid_phrase and rng.random() < 0.7
                else arm.rest)
    threshold = 1.0 - 0.4 * style["beat_rate_gain"]
    for p, (a, b) in enumerate(spans):
        mode = MODES[rng.choice(len(MODES), p=style["mode_probs"])]
        who = {"none": [], "left": [0], "right": [1], "both": [0, 1], "mirror": [0, 1]}[mode]
        plan = None
        for s in who:
            apexes = _apexes(events, strength, a, b, threshold, rng)
            plan = arms[s].unit(a, b, apexes, follow=plan if mode == "mirror" else None)
        gap = (spans[p + 1][0] if p + 1 < len(spans) else n + RETRACT_GAP) - b
        for s in who:
            if gap >= RETRACT_GAP or rng.random() < 0.3:
                arms[s].retract(b + rng.uniform(1.0, 4.0), full=gap >= RETRACT_GAP)
    states = np.stack([trajectory(arm.keys, n) for arm in arms])
    active = np.stack([np.linalg.norm(st[:, ANGLES] - arm.rest[ANGLES], axis=-1)
                       for st, arm in zip(states, arms)])
    states[:, :, ANGLES] += beats(feats["onsets"], feats["onset_strength"], style, rng, n)
    return states, active


def beats(onsets, strength, style, rng, n: int) -> np.ndarray:
    """Beats (2, n, 4) on strong syllable onsets, at most one at a time.

    A beat's bottom lands on its onset, where the forearm's drop turns; the sideways swing
    (BEAT_LOOP, 0.4 of the drop's peak speed at full size) keeps the hand moving there, so the
    onset is a speed minimum of a moving wrist, not a stop. 8-10 frames: a speed minimum must
    undercut the 3 frames on each side (metrics.BC_ORDER at 15 fps), so a shorter beat's
    bottom merges with the stillness around it.
    """
    t = np.arange(n, dtype=np.float64)
    out = np.zeros((2, n, 4))
    gain = np.asarray(style["beat_hands"])
    end = -np.inf  # the frame the last beat ends
    for te, se in zip(onsets, strength):
        if se < 0.8 or rng.random() > BEAT_CHANCE * style["beat_rate_gain"]:
            continue
        width = rng.uniform(*BEAT_FRAMES)
        if te - width / 2 < end:
            continue
        end = te + width / 2
        drop, swing = _beat(t - te, width)
        shape = drop[:, None] * BEAT_DROP + swing[:, None] * BEAT_LOOP
        for s in range(2):
            amp = gain[s] * se * style["amplitude"] * style["beat_gain"] * rng.uniform(0.5, 1.2)
            out[s] += amp * shape
    return out
