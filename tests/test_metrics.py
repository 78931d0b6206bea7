"""gesturegen.metrics on inputs whose answers are known by hand."""

import math

import numpy as np
import pytest

from gesturegen import metrics as M
from gesturegen import skeleton as sk

SR = 16000


def clip(frames=8, seed=0, points=137):
    """A random frames-major clip (F, P, 3); unproduced 137 points get wild values on purpose."""
    rng = np.random.default_rng(seed)
    kp = np.ones((frames, points, 3), np.float32)
    kp[..., :2] = rng.uniform(-200, 200, (frames, points, 2))
    if points == sk.NUM_KEYPOINTS:
        kp[:, ~sk.PRODUCED_137, :2] = 1e6  # never produced: must not count
    return kp


def test_l2_is_the_shift_length_and_ignores_unproduced_points_and_neck():
    gt = clip()
    pred = gt.copy()
    pred[:, sk.PRODUCED_137, :2] += np.array([3.0, 4.0], np.float32)
    pred[:, ~sk.PRODUCED_137, :2] = -5e6
    pred[:, sk.NECK, :2] += 100.0  # the neck is the origin, outside the 121 compared points
    assert M.l2_distance(pred, gt) == pytest.approx(5.0, abs=1e-4)


def test_layouts_agree():
    gt, pred = clip(seed=1), clip(seed=2)
    ref = M.l2_distance(pred, gt)
    # channel-first (F, 3, 137), the 121-landmark form, and a batch of one clip
    assert M.l2_distance(sk.channels_first(pred), sk.channels_first(gt)) == pytest.approx(ref)
    assert M.l2_distance(pred[:, sk.KEEP_121], gt[:, sk.KEEP_121]) == pytest.approx(ref)
    assert M.l2_distance(pred[None], gt[None]) == pytest.approx(ref)
    model_space = np.swapaxes(pred[:, sk.KEEP_121, :2], -1, -2)  # (F, 2, 121)
    assert M.l2_distance(model_space, gt[:, sk.KEEP_121, :2]) == pytest.approx(ref)


def test_bad_inputs_raise_value_error():
    with pytest.raises(ValueError, match="137 or 121"):
        M.l2_distance(np.zeros((4, 50, 3)), np.zeros((4, 50, 3)))
    with pytest.raises(ValueError, match="frames differ"):
        M.l2_distance(clip(4), clip(5))
    bad = clip()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        M.l2_distance(bad, clip())
    with pytest.raises(ValueError, match="at least 3 frames"):
        M.jitter(clip(2))


def lips(openings, points=137):
    """A clip whose mouth opening (px) per frame is `openings`; everything else is zero."""
    kp = np.zeros((len(openings), points, 3), np.float32)
    up, lo = (sk.LIP_UPPER_137, sk.LIP_LOWER_137) if points == 137 else (sk.LIP_UPPER, sk.LIP_LOWER)
    kp[:, up, :2] = [10.0, 20.0]
    kp[:, lo, 0] = 10.0
    kp[:, lo, 1] = 20.0 + np.asarray(openings, np.float32)
    return kp


def test_lip_opening_uses_face_62_and_66():
    assert np.allclose(M.lip_opening(lips([0, 1.5, 3])), [0, 1.5, 3])
    assert np.allclose(M.lip_opening(lips([2, 5], points=121)), [2, 5])


def test_lip_sync_error_by_hand():
    # |d - d^| = 1, 0, 2 -> mean 1; max d^ = 4 -> E_lip = 1 / (4 + 1e-4)
    one = M.lip_sync_error(lips([2, 2, 2]), lips([1, 2, 4]))
    assert one == pytest.approx(1 / (4 + 1e-4))
    # two clips average their own normalised errors: (0.25 + 0) / 2
    two = M.lip_sync_error(np.stack([lips([2, 2, 2]), lips([3, 3, 3])]),
                           np.stack([lips([1, 2, 4]), lips([3, 3, 3])]))
    assert two == pytest.approx(0.5 / (4 + 1e-4))
    assert M.lip_sync_error(lips([1, 2]), lips([1, 2])) == 0.0


def test_frechet_identical_sets_are_zero_and_shift_gives_its_square():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(32, 32)) / 4
    x = rng.normal(size=(500, 32)) @ a + 1.0
    assert abs(M.frechet_from_samples(x, x)) < 1e-6
    shift = rng.normal(size=32)
    assert M.frechet_from_samples(x, x + shift) == pytest.approx(shift @ shift, rel=1e-6)


def test_frechet_closed_form_diagonal():
    # tr(S1 + S2 - 2 (S1 S2)^(1/2)) = (1 + 4 + 4 + 1) - 2 (2 + 2) = 2, plus ||(1, 2)||^2 = 5
    d = M.frechet_distance([0, 0], np.diag([1.0, 4.0]), [1, 2], np.diag([4.0, 1.0]))
    assert d == pytest.approx(7.0)


def test_frechet_matches_scipy_sqrtm_and_survives_singular_covariances():
    scipy_linalg = pytest.importorskip("scipy.linalg")
    rng = np.random.default_rng(1)
    x, y = rng.normal(size=(40, 6)), rng.normal(size=(50, 6)) * 1.5 + 0.3
    s1, s2 = np.cov(x, rowvar=False), np.cov(y, rowvar=False)
    covmean = scipy_linalg.sqrtm(s1 @ s2).real
    ref = np.sum((x.mean(0) - y.mean(0)) ** 2) + np.trace(s1 + s2 - 2 * covmean)
    assert M.frechet_from_samples(x, y) == pytest.approx(ref, rel=1e-8)
    # Fewer samples than dimensions: rank-deficient covariances. The distance stays a
    # distance: zero to itself, symmetric, a pure shift gives its square, and it is at least
    # the means' term (the covariance term is a squared Bures distance, >= 0).
    a, b = rng.normal(size=(5, 32)), rng.normal(size=(6, 32)) * 2
    assert abs(M.frechet_from_samples(a, a)) < 1e-6
    d = M.frechet_from_samples(a, b)
    assert d == pytest.approx(M.frechet_from_samples(b, a), rel=1e-6)
    shift = rng.normal(size=32)
    assert M.frechet_from_samples(a, a + shift) == pytest.approx(shift @ shift, rel=1e-6)
    gap = a.mean(0) - b.mean(0)
    assert d > gap @ gap + 1.0  # b's spread is 4x a's: the covariance term is well above 0
    with pytest.raises(ValueError, match="at least 2"):
        M.frechet_from_samples(x[:1], y)
    with pytest.raises(ValueError, match="must be"):
        M.frechet_distance(np.zeros(3), np.eye(3), np.zeros(2), np.eye(2))


def test_ftd_reports_mu_and_mu_logvar():
    rng = np.random.default_rng(2)
    mu, lv = rng.normal(size=(20, 4)), rng.normal(size=(20, 4))
    out = M.ftd(mu, mu + 1.0, lv, lv)
    assert out["ftd_mu"] == pytest.approx(4.0, rel=1e-6)
    assert out["ftd_mu_logvar"] == pytest.approx(4.0, rel=1e-6)  # logvar halves are equal
    assert set(M.ftd(mu, mu)) == {"ftd_mu"}


def clicks(times, seconds=4.27, seed=0):
    """Quiet noise with a sharp noise burst at each time (s)."""
    rng = np.random.default_rng(seed)
    w = rng.normal(0, 1e-4, int(seconds * SR)).astype(np.float32)
    for t in times:
        i = int(t * SR)
        w[i:i + 800] += (rng.normal(0, 0.3, 800) * np.exp(-np.arange(800) / 200)).astype(np.float32)
    return w


def test_audio_onsets_find_the_clicks():
    times = [0.5, 1.2, 2.0, 3.1]
    on = M.audio_onsets(clicks(times))
    for t in times:
        assert np.min(np.abs(on - t)) < 0.03
    assert M.audio_onsets(np.zeros(SR, np.float32)).size == 0


def test_local_minima_match_scipy_argrelextrema():
    signal = pytest.importorskip("scipy.signal")
    v = np.random.default_rng(3).normal(size=200)
    for order in (1, 3):
        ref = signal.argrelextrema(v, np.less, order=order)[0]
        assert np.array_equal(M._local_minima(v, order), ref)


def swaying(frames=64):
    """Every point moves right at 10 - 3 sin(2 pi / 15) cos(2 pi n / 15) px/frame (central
    differences): speed minima exactly at frames 15, 30, 45, 60 = 1, 2, 3, 4 s at 15 fps."""
    n = np.arange(frames, dtype=np.float64)
    kp = np.zeros((frames, sk.NUM_LANDMARKS, 2))
    kp[..., 0] = (10 * n - 3 * np.sin(2 * np.pi * n / 15))[:, None]
    return kp


def test_motion_beats_are_the_speed_minima():
    for beats in M.motion_beats(swaying()):
        assert np.allclose(beats, [1.0, 2.0, 3.0, 4.0])
    # a minimum slower than 0.3 x the reference speed is not a beat
    assert all(b.size == 0 for b in M.motion_beats(swaying(), reference_speed=1e3))


def test_beat_consistency_by_hand():
    on_beat = M.beat_consistency(swaying(), clicks([1.0, 2.0, 3.0]))
    assert on_beat == pytest.approx(1.0, abs=0.01)  # onsets within ~10 ms of a motion beat
    off_beat = M.beat_consistency(swaying(), clicks([1.5, 2.5, 3.5]))
    assert off_beat == pytest.approx(math.exp(-0.5 ** 2 / (2 * 0.3 ** 2)), abs=0.03)
    still = np.zeros((64, sk.NUM_LANDMARKS, 2))
    assert M.beat_consistency(still, clicks([1.0])) == 0.0  # no motion beats at all
    assert math.isnan(M.beat_consistency(swaying(), np.zeros(68267, np.float32)))


def test_l1_diversity_sample_diversity_and_jitter_by_hand():
    a = np.zeros((2, sk.NUM_LANDMARKS, 2))
    a[1, :, 0] = 2.0  # mean pose x = 1: every frame is 1 px (L1) from it at every point
    assert M.l1_diversity(a) == pytest.approx(1.0)
    assert M.l1_diversity(np.stack([a, a])) == pytest.approx(1.0)
    samples = np.zeros((3, 4, sk.NUM_LANDMARKS, 2))
    samples[1] += [3.0, 4.0]
    samples[2] += [6.0, 8.0]  # pairwise 5, 10, 5
    assert M.sample_diversity(samples) == pytest.approx(20 / 3)
    with pytest.raises(ValueError, match="K >= 2"):
        M.sample_diversity(samples[:1])
    t = np.arange(10, dtype=np.float64)
    steady = np.zeros((10, sk.NUM_LANDMARKS, 2))
    steady[..., 0] = 7 * t[:, None]
    assert M.jitter(steady) == pytest.approx(0.0)
    steady[..., 1] = (t ** 2)[:, None]  # second difference of t^2 is 2
    assert M.jitter(steady) == pytest.approx(2.0)


def test_linear_probe_r2_recovers_a_linear_factor_and_not_noise():
    rng = np.random.default_rng(4)
    x = rng.normal(size=(300, 8))
    y = np.stack([x @ rng.normal(size=8), rng.normal(size=300)], axis=1)
    r2 = M.linear_probe_r2(x, y)
    assert r2[0] > 0.99 and r2[1] < 0.1
    assert M.linear_probe_r2(x, y[:, 0]).shape == (1,)
    with pytest.raises(ValueError, match="N >="):
        M.linear_probe_r2(x[:5], y[:5])
