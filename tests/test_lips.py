"""The lips shut in silence: how far per frame, how the points move, and the runtime's use."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from gesturegen import lips, skeleton
from gesturegen.config import CONFIG_FILE, ModelConfig
from gesturegen.frontend import frame_rms, silent_frames
from gesturegen.runtime import load_model

TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"
SR, FPS = 16000, 15
MOUTH = np.arange(skeleton.FACE.start + 48, skeleton.FACE.start + 68)


def _opening(kp):
    """Per frame, the inner lips' mean upper-to-lower vector (F, 2)."""
    return (kp[:, lips.INNER_LOWER_137, :2] - kp[:, lips.INNER_UPPER_137, :2]).mean(axis=1)


def test_closure_is_full_in_silence_half_between_two_words_and_none_in_sound():
    silent = np.array([1, 1, 0, 1, 0, 0, 1, 1, 0, 1, 0, 1], dtype=bool)
    got = lips.closure(silent)
    # a run from the start, a lone frame between sounds, a two-frame gap, a lone one, the end
    assert got.tolist() == [1, 1, 0, lips.BETWEEN_WORDS, 0, 0, 1, 1, 0, lips.BETWEEN_WORDS, 0, 1]
    assert lips.closure(np.zeros(0, bool)).shape == (0,)
    assert lips.closure(np.array([True])).tolist() == [1.0]


def test_shut_lips_narrows_the_opening_and_moves_only_the_lips():
    rng = np.random.default_rng(0)
    kp = rng.uniform(100, 600, (4, 137, 3)).astype(np.float32)
    kp[:, lips.INNER_LOWER_137, 1] = kp[:, lips.INNER_UPPER_137, 1] + 12.0  # open 12 px
    before = kp.copy()
    out = lips.shut_lips(kp, np.array([0.0, 0.5, 1.0, 0.25]))
    assert out is kp  # in place
    np.testing.assert_allclose(_opening(kp), _opening(before) * np.array([[1], [0.5], [0], [0.75]]),
                               atol=1e-4)
    moved = np.zeros(137, bool)
    moved[lips.UPPER_LIP_137] = moved[lips.LOWER_LIP_137] = True
    np.testing.assert_array_equal(kp[:, ~moved], before[:, ~moved])  # corners, face, body
    np.testing.assert_array_equal(kp[0], before[0])
    np.testing.assert_array_equal(kp[..., 2], before[..., 2])  # confidences kept
    # the two lips meet in the middle: the mouth's centre stays where it was
    np.testing.assert_allclose(kp[:, MOUTH, :2].mean(1), before[:, MOUTH, :2].mean(1), atol=1e-3)
    with pytest.raises(ValueError, match="4 frames"):
        lips.shut_lips(kp, np.ones(3))


def _speech_with_gaps():
    """4.5 s: noise bursts of 0.4 s with 0.2 s and 0.067 s (one frame) gaps between them."""
    rng = np.random.default_rng(3)
    parts = []
    for i in range(7):
        parts.append(rng.standard_normal(int(0.4 * SR)) * 0.2)
        parts.append(np.zeros(int((0.2 if i % 2 else 0.0667) * SR)))
    wave = np.concatenate(parts + [rng.standard_normal(int(0.4 * SR)) * 0.2])
    return (wave + rng.standard_normal(wave.size) * 1e-5).astype(np.float32)


@pytest.fixture(scope="module")
def bundles(tmp_path_factory):
    """The tiny bundle as it is (shut_lips off) and with shut_lips on."""
    folder = tmp_path_factory.mktemp("lips") / "tiny"
    shutil.copytree(TINY, folder)
    cfg = ModelConfig.load(folder / CONFIG_FILE)
    assert cfg.window.shut_lips is False
    cfg.window.shut_lips = True
    cfg.save(folder / CONFIG_FILE)
    assert ModelConfig.load(folder / CONFIG_FILE).window.shut_lips is True
    return load_model(TINY), load_model(folder)


def test_the_runtime_shuts_the_lips_in_the_silent_frames_only(bundles):
    plain, shut = bundles
    wave = _speech_with_gaps()
    a = plain.synthesize(wave, template_index=1)[0]
    b = shut.synthesize(wave, template_index=1)[0]
    silent = silent_frames(frame_rms(wave, len(a)))
    amount = lips.closure(silent)
    assert (amount == 1).sum() >= 6 and (amount == lips.BETWEEN_WORDS).sum() >= 2
    np.testing.assert_array_equal(a[~silent], b[~silent])  # speech: the model's own lips
    gap = lambda kp: np.linalg.norm(_opening(kp), axis=-1)  # noqa: E731
    assert np.abs(gap(a)[silent]).min() > 0.5  # the tiny model leaves them open
    np.testing.assert_allclose(gap(b)[amount == 1], 0, atol=1e-3)
    np.testing.assert_allclose(gap(b)[amount == 0.5], 0.5 * gap(a)[amount == 0.5], rtol=1e-4)
    still = np.ones(137, bool)
    still[lips.UPPER_LIP_137] = still[lips.LOWER_LIP_137] = False
    np.testing.assert_array_equal(a[:, still], b[:, still])


def test_shut_lips_must_be_a_boolean(tmp_path):
    path = tmp_path / CONFIG_FILE
    shutil.copy(TINY / CONFIG_FILE, path)
    d = json.loads(path.read_text())
    d["window"]["shut_lips"] = "yes"
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError, match="shut_lips must be true or false"):
        ModelConfig.load(path)
