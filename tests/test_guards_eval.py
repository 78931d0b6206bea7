"""Guards on evaluate: clips spread over the split, the FTD extractor sees the scale the
runtime does, and the mismatched-audio BC really mismatches."""

import numpy as np
import pytest

from gesturegen.eval import evaluate as ev
from gesturegen import metrics as M
from gesturegen import skeleton as sk
from gesturegen.runtime import load_model

pytest.importorskip("onnx")
from test_evaluate import N_CLIPS, make_bundle, make_speaker  # noqa: E402 - its tiny world


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("guard-eval")
    return {"vae": make_bundle(root / "vae", "vae", scale=2.0), "speaker": make_speaker(root)}


def test_fewer_clips_than_the_split_are_spread_over_it(world):
    _, _, info = ev.load_clips(world["speaker"], "test", max_clips=N_CLIPS)
    assert info["num_clips"] == N_CLIPS
    all_rel, _, _ = ev.load_clips(world["speaker"], "test", max_clips=None)
    some, _, info = ev.load_clips(world["speaker"], "test", max_clips=3)
    assert info["num_clips"] == 3 and info["available_clips"] == N_CLIPS
    np.testing.assert_array_equal(some[0], all_rel[0])  # the first clip ...
    np.testing.assert_array_equal(some[-1], all_rel[-1])  # ... and the last one
    assert not any(np.array_equal(some[1], all_rel[i]) for i in (0, 1, N_CLIPS - 1))


def test_extractor_codes_match_the_runtime_encoder(world):
    """Comparison-space pixels / the VAE's scale are its stored pixels, as the runtime has it."""
    rel, _, _ = ev.load_clips(world["speaker"], "test", max_clips=None)  # (N, 64, 121, 2)
    extractor = ev.Extractor.load(world["vae"])
    mu, _ = extractor.encode(rel)
    model = load_model(world["vae"])
    cfg = model.config
    stored = np.swapaxes(rel, -1, -2) / cfg.scale_factor
    poses = sk.normalize(sk.to_hierarchical(stored), cfg.mean, cfg.std)
    np.testing.assert_allclose(mu, model.encode_template(poses), rtol=1e-4, atol=1e-5)


def test_mismatched_audio_beat_consistency_uses_another_clips_audio(world):
    rel, audio, _ = ev.load_clips(world["speaker"], "test", max_clips=None)
    row = ev.ground_truth_row(rel, audio)
    ref = M.joint_mean_speed(rel, 15.0)
    own = [M.beat_consistency(c, a, 15.0, reference_speed=ref) for c, a in zip(rel, audio)]
    other = [M.beat_consistency(c, audio[(i + N_CLIPS // 2) % N_CLIPS], 15.0,
                                reference_speed=ref) for i, c in enumerate(rel)]
    assert row["bc"] == pytest.approx(np.mean(own))
    assert row["bc_mismatched_audio"] == pytest.approx(np.mean(other))
    assert abs(np.mean(other) - np.mean(own)) > 1e-6  # the two really differ on this data
