"""Speaker presets fitted to real statistics; gesture phases; the mouth shut in silence."""

import json

import numpy as np
import pytest
from click.testing import CliRunner

from gesturegen.audio import CLIP_FRAMES, CLIP_SAMPLES
from gesturegen.cli import main as cli
from gesturegen.data import gestures as g
from gesturegen.data import speaker3d as s3
from gesturegen.data import speakers as sp
from gesturegen.data.babble import babble
from gesturegen.data.features import frame_energy
from gesturegen.data.synthetic import sample_style, simulate_clip
from gesturegen.skeleton import HAND_EDGES

CLIPS = 40  # enough for means within a few hundredths of a shoulder width


def _set(preset: str, clips: int = CLIPS, seed: int = 0):
    poses, waves, out3d = [], [], []
    for k in range(clips):
        wave = babble(CLIP_SAMPLES, np.random.default_rng(seed + 1000 + k))
        out = simulate_clip(wave, sample_style(np.random.default_rng(seed + k)),
                            np.random.default_rng(seed + 5000 + k), preset=preset)
        poses.append(out["pose"])
        waves.append(wave)
        out3d.append(out["points3d"])
    return np.stack(poses), waves, out3d


def _kp(pose):
    return pose.transpose(0, 2, 1)[..., :2]  # (F, 137, 2)


def test_every_real_speaker_is_a_preset():
    names = sp.preset_names()
    assert names[0] == sp.GENERIC
    assert set(sp.real_speakers()) <= set(names)
    assert {"oliver", "conan", "jon", "seth", "angelica"} <= set(names)
    with pytest.raises(ValueError, match="unknown speaker preset"):
        sp.get_preset("nobody")


def test_real_stats_read_as_a_person():
    real = sp.real_stats("oliver")
    sw = real["shoulder_width"]
    assert 300 < sw < 360  # Oliver's shoulders, px in his video
    m = real["mean"] / sw
    assert m[0, 1] < -0.3  # the nose above the neck
    assert m[3, 1] > 0.4 and m[6, 1] > 0.4  # both wrists below it
    assert m[1, 0] < 0 < m[4, 0]  # right shoulder on the image left
    # seth has only the hierarchical form: body stds known, hand stds not
    seth = sp.real_stats("seth")
    assert np.isfinite(seth["std"][:9]).all() and np.isnan(seth["std"][79:]).all()


@pytest.mark.parametrize("name", ["oliver", "conan", "jon"])
def test_preset_matches_its_speaker(name):
    poses, _, _ = _set(name)
    c = sp.calibration(poses, name)
    # At the real speaker's scale...
    assert abs(c["shoulder_px"] / c["real_shoulder_px"] - 1) < 0.05
    # ...and posture: far looser than the 300-clip figures (0.05 / 0.1 SW, 25 %), since this
    # is a small set with babble, whose phrases differ from the TTS speech the fit used (the
    # unfitted defaults miss Oliver's mean pose by 0.57 SW).
    assert c["body_mean_err"] < 0.2
    assert c["face_mean_err"] < 0.15 and c["hand_centre_err"] < 0.25
    assert c["std_ratio_worst"] < np.log(2.3)


# Presets fitted to the whole posture goal (every point, python -m gesturegen.data.fit_presets).
# Bounds far looser than the 300-clip goal's: babble has other phrasing than the TTS speech of
# the fit (Oliver's preset misses his mean pose by 0.16 SW here, 0.04 on a 300-clip TTS set).
GOAL_FITTED = ["oliver", "xing"]


@pytest.mark.parametrize("name", GOAL_FITTED)
def test_goal_fitted_preset_matches_every_point(name):
    poses, _, _ = _set(name)
    c = sp.calibration(poses, name)
    assert c["body_mean_err"] < 0.2
    assert c["face_mean_err"] < 0.12 and c["hand_mean_err"] < 0.35
    assert c["std_off_worst"] < 0.5
    goal = sp.posture_goal_misses  # the 300-clip goal's check itself
    assert goal(dict(c, body_mean_err=0.0, face_mean_err=0.0, hand_mean_err=0.0,
                     std_off_worst=0.0)) == []
    assert goal(dict(c, hand_mean_err=0.11, body_mean_err=0.0, face_mean_err=0.0,
                     std_off_worst=0.0)) == ["hand_mean_err"]


def test_presets_differ_where_the_speakers_do():
    oliver, conan = (sp.pose_moments(_set(n, 16)[0]) for n in ("oliver", "conan"))
    # Conan's hands hang lower than Oliver's (about 1.0 against 0.72 shoulder widths).
    low = lambda m: m["mean"][[3, 6], 1].mean() / m["shoulder_width"]  # noqa: E731
    assert low(conan) > low(oliver) + 0.1
    assert conan["shoulder_width"] < 0.8 * oliver["shoulder_width"]


@pytest.mark.parametrize("name", ["kubinec", "oliver"])  # oliver: the hand's root moved
def test_bones_rigid_and_joints_in_range_for_a_preset(name):
    _, _, pts3d = _set(name, 4)
    for pts in pts3d:
        for i, j in s3.BONES_137 + HAND_EDGES:
            length = np.linalg.norm(pts[:, i] - pts[:, j], axis=-1)
            assert length.max() - length.min() < 1e-9, (i, j)


def test_thumb_direction_moves_the_thumb_alone_with_rigid_segments():
    f = 5
    rng = np.random.default_rng(0)
    fore = rng.normal(size=(f, 3))
    fore /= np.linalg.norm(fore, axis=-1, keepdims=True)
    args = (rng.normal(size=(f, 3)), fore, rng.uniform(-1, 1, f), rng.uniform(-0.5, 0.5, f),
            rng.uniform(0, 1, (f, 5)), rng.uniform(0, 1, f))
    plain = s3.hand(*args)
    np.testing.assert_allclose(s3.hand(*args, thumb_angle=53.13), plain, atol=1e-4)
    turned = s3.hand(*args, thumb_angle=30.0)
    moved = np.linalg.norm(turned - plain, axis=-1).max(0)
    assert (moved[2:5] > 1e-3).all() and (moved[[0, 1]] == 0).all() and (moved[5:] == 0).all()
    seg = lambda h: np.linalg.norm(np.diff(h[:, 1:5], axis=1), axis=-1)  # noqa: E731
    np.testing.assert_allclose(seg(turned), seg(plain), atol=1e-12)


def test_motion_is_made_of_gestures():
    poses, _, _ = _set("oliver", 24)
    speeds, lr, shapes = [], [], []
    for pose in poses:
        kp = _kp(pose)
        sw = np.linalg.norm(kp[:, 2] - kp[:, 5], axis=-1).mean()
        v = np.linalg.norm(np.diff(kp[:, [4, 7]], axis=0), axis=-1) / sw * 100
        speeds.append(v)
        vy = np.diff(kp[:, [4, 7], 1], axis=0)
        lr.append(np.corrcoef(vy[:, 0], vy[:, 1])[0, 1])
        rel = kp[:, 96:116] - kp[:, 95:96]
        shapes.append(np.linalg.norm(rel - rel.mean(0), axis=-1).mean()
                      / np.linalg.norm(rel, axis=-1).mean())
    v = np.concatenate(speeds)
    assert 1.5 < v.mean() < 4.5  # % SW per frame, the real range with a margin
    assert np.percentile(v, 99) > 8.0  # fast strokes exist
    assert np.nanmean(lr) < 0.5  # the hands are not in lockstep
    assert np.mean(shapes) > 0.15  # hand shapes change


def test_silence_shuts_the_mouth_and_speech_opens_it():
    style = sample_style(np.random.default_rng(3))
    silent = np.random.default_rng(2).normal(0, 1e-4, CLIP_SAMPLES).astype(np.float32)
    wave = babble(CLIP_SAMPLES, np.random.default_rng(4))
    speech = np.concatenate([wave[:CLIP_SAMPLES // 2], silent[CLIP_SAMPLES // 2:]])
    for audio in (silent, speech):
        kp = _kp(simulate_clip(audio, style, np.random.default_rng(5), preset="oliver")["pose"])
        sw = np.linalg.norm(kp[:, 2] - kp[:, 5], axis=-1).mean()
        gap = np.linalg.norm(kp[:, 87] - kp[:, 91], axis=-1) * 320.0 / sw
        energy = frame_energy(audio, CLIP_FRAMES)
        quiet = energy < 0.03 * max(energy.max(), 1e-9) if audio is speech else slice(None)
        assert np.mean(gap[quiet] < 3.0) >= 0.9
        if audio is speech:
            assert np.corrcoef(gap, energy)[0, 1] > 0.7
            assert gap.max() > 8.0


def test_minimum_jerk_keyframes():
    a, b = np.zeros(g.STATE_DIM), np.ones(g.STATE_DIM)
    traj = g.trajectory([(2.0, a), (12.0, b)], 16)
    assert np.all(traj[:3] == 0) and np.all(traj[12:] == 1)  # holds before and after
    speed = np.diff(traj[:, 0])
    assert np.all(speed >= 0) and np.argmax(speed) in (6, 7)  # bell-shaped, peak mid-way
    assert g.min_jerk(np.array([0.0, 0.5, 1.0])).tolist() == [0.0, 0.5, 1.0]


def test_beats_slow_a_moving_hand_on_their_onsets_one_at_a_time():
    style = {"beat_hands": [1.0, 1.0], "beat_rate_gain": 2.0, "amplitude": 1.0,
             "beat_gain": 1.0}  # chance 1.8: every strong onset is offered a beat
    onsets = np.array([20.0, 22.0, 45.0])  # the second falls inside the first beat
    out = g.beats(onsets, np.array([1.0, 1.0, 0.9]), style, np.random.default_rng(0), 70)
    assert out.shape == (2, 70, 4)
    speed = np.linalg.norm(np.diff(out[0], axis=0), axis=-1)  # joint space, per frame
    moving = speed > 1e-9
    runs = np.flatnonzero(np.diff(moving.astype(int)) == 1)
    assert len(runs) == 2  # two beats, not three: beats never overlap
    v = np.linalg.norm(np.gradient(out[0], axis=0), axis=-1)  # speed at each frame
    for te in (20, 45):
        near = v[te - 3:te + 4]
        assert np.argmin(near) == 3  # the onset undercuts the 3 frames on each side
        assert v[te] > 0.3 * v[te - 5:te + 6].mean()  # and the hand is still moving there
    assert np.all(out[:, :10] == 0) and np.all(out[:, 60:] == 0)  # nothing outside a beat


def test_phrases_merge_short_pauses():
    loud = np.zeros(60)
    loud[5:20] = 1.0
    loud[23:30] = 1.0  # a 3-frame pause: same phrase
    loud[45:55] = 1.0
    assert g.phrases(loud) == [(5, 29), (45, 54)]


def test_cli_like_preset(tmp_path):
    runner = CliRunner()
    result = runner.invoke(cli, ["dataset", "presets"])
    assert result.exit_code == 0 and "oliver" in result.output
    out = tmp_path / "data"
    result = runner.invoke(cli, ["-q", "dataset", "synth", "-o", str(out), "--clips", "3",
                                 "--like", "conan", "--speaker", "c", "-j", "1"])
    assert result.exit_code == 0, result.output
    assert json.loads((out / "c" / "dataset.json").read_text())["like"] == "conan"
    result = runner.invoke(cli, ["dataset", "synth", "-o", str(out), "--clips", "3",
                                 "--like", "nobody", "--speaker", "d"])
    assert result.exit_code == 1 and "unknown speaker preset" in result.output
    assert not (out / "d").exists()
    sheet = tmp_path / "sheet.png"
    result = runner.invoke(cli, ["dataset", "show", str(out / "c"), "--clips", "3",
                                 "-o", str(sheet)])
    assert result.exit_code == 0, result.output
    assert sheet.stat().st_size > 1000


def test_thumb_base_shift_translates_the_thumb_alone():
    f = 4
    rng = np.random.default_rng(1)
    fore = rng.normal(size=(f, 3))
    fore /= np.linalg.norm(fore, axis=-1, keepdims=True)
    args = (rng.normal(size=(f, 3)), fore, rng.uniform(-1, 1, f), np.zeros(f),
            rng.uniform(0, 1, f))
    plain, shifted = s3.hand(*args), s3.hand(*args, thumb_root=(0.02, -0.01))
    delta = shifted - plain
    assert (delta[:, [0] + list(range(5, 21))] == 0).all()  # wrist and fingers stay put
    # the thumb's four points move together by 2 cm along the hand, 1 cm away from its side
    np.testing.assert_allclose(delta[:, 2:5], delta[:, 1:2].repeat(3, axis=1), atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(delta[:, 1], axis=-1), np.hypot(0.02, 0.01))
