"""Training features and targets: identical to the runtime's for the same clip, invertible."""

import os

import numpy as np
import pytest

from gesturegen import audio, skeleton
from gesturegen.data.stats import load_stats
from gesturegen.train.data import CLIP_AUDIO, MEL_FRAMES, crop_pad, load_clips, form_stats
from test_train_fixtures import one_torch_thread, tiny_speaker, write_speaker  # noqa: F401

BUNDLE = os.path.join(os.path.dirname(__file__), "fixtures", "tiny_bundle")


class _Capture:
    """Stands in for the generator's onnxruntime session and keeps what it was fed."""

    def __init__(self, session):
        self.session, self.feeds = session, None

    def get_inputs(self):
        return self.session.get_inputs()

    def run(self, names, feeds):
        self.feeds = feeds
        return self.session.run(names, feeds)


def test_clip_constants_follow_the_reference():
    assert CLIP_AUDIO == 68266  # parse_audio_length(68267, 16000, 15)
    assert MEL_FRAMES == 427
    assert audio.num_frames(audio.CLIP_SAMPLES) == 64  # 68267 samples, cropped to 68266
    assert crop_pad(np.ones(10)).shape == (CLIP_AUDIO,) and crop_pad(np.ones(10))[10] == 0
    assert crop_pad(np.ones(70000)).shape == (CLIP_AUDIO,)


def test_train_and_runtime_features_are_identical(tiny_speaker, tmp_path, monkeypatch):
    import soundfile as sf

    from gesturegen import runtime
    from gesturegen.runtime import load_model

    monkeypatch.setattr(runtime, "EDGE_FRAMES", 0)  # the clip alone, as training hears it

    stats = load_stats(tiny_speaker)
    clips = load_clips(tiny_speaker, "train", stats, hierarchical=True)
    with np.load(os.path.join(tiny_speaker, clips.names[0])) as z:
        wave = z["audio"]
    wav = tmp_path / "clip.wav"
    sf.write(wav, wave, audio.SAMPLE_RATE, subtype="FLOAT")  # lossless round trip
    model = load_model(BUNDLE)
    capture = _Capture(model._generator)
    model._generator = capture
    keypoints, _ = model.synthesize(str(wav), seed=0)
    assert keypoints.shape[0] == 64
    fed = capture.feeds["mel"][0]
    assert fed.shape == clips.mel[0].shape == (80, MEL_FRAMES)
    np.testing.assert_array_equal(fed, clips.mel[0])
    assert int(np.ravel(capture.feeds["num_frames"])[0]) == 64


@pytest.mark.parametrize("hierarchical", [True, False])
def test_targets_invert_to_the_neck_relative_pose(tiny_speaker, hierarchical):
    stats = load_stats(tiny_speaker)
    clips = load_clips(tiny_speaker, "train", stats, hierarchical=hierarchical)
    assert clips.poses.shape == (12, 64, 2, 121) and clips.poses.dtype == np.float32
    mean, std = form_stats(stats, hierarchical)
    rel = skeleton.denormalize(clips.poses[0], mean, std)
    if hierarchical:
        rel = skeleton.to_global(rel)
    with np.load(os.path.join(tiny_speaker, clips.names[0])) as z:
        expect = skeleton.to_relative(z["pose"])[0][:, :2]
    np.testing.assert_allclose(rel, expect, atol=1e-3)
    # normalised with the speaker's own statistics: roughly zero mean, unit spread
    assert abs(float(clips.poses.mean())) < 0.5 and 0.3 < float(clips.poses.std()) < 3


def test_fingerprint_follows_the_clips(tmp_path):
    a = write_speaker(str(tmp_path), name="a", n_train=3, n_dev=0)
    b = write_speaker(str(tmp_path), name="b", n_train=4, n_dev=0)
    fa = load_clips(a, "train", load_stats(a), True).fingerprint()
    fb = load_clips(b, "train", load_stats(b), True).fingerprint()
    assert fa != fb and fa == load_clips(a, "train", load_stats(a), True).fingerprint()


def test_bad_statistics_are_refused():
    stats = {"hierarchical": {"mean": [0.0] * 242, "std": [0.0] * 242}}
    with pytest.raises(ValueError, match="std"):
        form_stats(stats, True)
    with pytest.raises(ValueError, match="relative"):
        form_stats(stats, False)
