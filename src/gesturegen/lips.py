"""The lips in silence: a bundle may shut the mouth in the frames the runtime hears as silent.

Our models close the lips after a word, as their speaker does, but leave them part-open in the
silent frame before the next word and in a one-frame (67 ms) gap between two words: on
recorded speech the default's lips were shut in 0.73 of the silent frames, its speaker's in
1.00 (docs/results.md (r), (v)). `window.shut_lips` in model.json asks the runtime to close
them there from the audio, as the pause pass renders long pauses from silence.
"""

from __future__ import annotations

import numpy as np

from gesturegen import skeleton

# OpenPose face points (137 indexing) that move with the upper lip and with the lower one:
# the outer lip's middle five and the inner lip's middle three; the four corners stay.
UPPER_LIP_137 = skeleton.FACE.start + np.array([49, 50, 51, 52, 53, 61, 62, 63])
LOWER_LIP_137 = skeleton.FACE.start + np.array([59, 58, 57, 56, 55, 67, 66, 65])
# the facing inner-lip points of skeleton's 121 form, in 137 indexing
INNER_UPPER_137 = skeleton.KEEP_121[skeleton.INNER_UPPER_121]
INNER_LOWER_137 = skeleton.KEEP_121[skeleton.INNER_LOWER_121]
# A silent frame with sound on both sides is shut this far: lips that part again 67 ms later
# pass half-way, where a full closure every word would make the mouth snap shut and open.
BETWEEN_WORDS = 0.5


def closure(silent: np.ndarray) -> np.ndarray:
    """How far to shut the lips in each frame, 0..1, from which frames are silent (F,) bool:
    1 in a silent frame, BETWEEN_WORDS in one with a sounding frame either side, 0 in sound."""
    silent = np.asarray(silent, dtype=bool)
    amount = silent.astype(np.float32)
    if silent.size >= 3:
        lone = silent[1:-1] & ~silent[:-2] & ~silent[2:]
        amount[1:-1][lone] = BETWEEN_WORDS
    return amount


def shut_lips(keypoints: np.ndarray, amount: np.ndarray) -> np.ndarray:
    """Keypoints (F, 137, C) with each frame's inner-lip opening narrowed by `amount` (F,)
    (1: the inner lips meet), in place: the upper lip and the lower one each move half the
    way along the opening, the outer lip with the inner; returns the array."""
    amount = np.asarray(amount, dtype=np.float32)
    if amount.shape != keypoints.shape[:1]:
        raise ValueError(f"shut_lips: {keypoints.shape[0]} frames but {amount.shape} amounts")
    opening = (keypoints[:, INNER_LOWER_137, :2] - keypoints[:, INNER_UPPER_137, :2]).mean(axis=1)
    step = (0.5 * amount)[:, None] * opening  # (F, 2)
    keypoints[:, UPPER_LIP_137, :2] += step[:, None]
    keypoints[:, LOWER_LIP_137, :2] -= step[:, None]
    return keypoints
