"""gesturegen.realism on hand-made takes whose answers are known."""

import math

import numpy as np
import pytest

from gesturegen import metrics as M
from gesturegen import realism as R

SR, FPS = 16000, 15.0
SW = 100.0  # px between the shoulders of the test body
FINGERS = np.stack([np.linspace(-20, 20, 20), np.full(20, 40.0)], axis=1)  # wrist-relative


def body(frames=60):
    """A still upper body, SW 100 px: arms hanging, hands 20 finger points 40 px below the
    wrists, lips 10 px apart; every other point missing (c = 0, x = y = 0)."""
    kp = np.zeros((frames, 137, 3))
    pose = {2: (-50, 0), 3: (-60, 80), 4: (-60, 160), 5: (50, 0), 6: (60, 80), 7: (60, 160),
            87: (0, -100), 91: (0, -90)}
    for k, xy in pose.items():
        kp[:, k] = [500 + xy[0], 300 + xy[1], 1.0]
    place_hands(kp)
    return kp


def place_hands(kp, right=FINGERS, left=FINGERS):
    """Hand points follow the wrists: 116.. on wrist 4, 95.. on wrist 7, fingers `right`/`left`
    (20, 2) or (F, 20, 2) relative to the wrist."""
    for root, wrist, fingers in ((116, 4, right), (95, 7, left)):
        kp[:, root] = kp[:, wrist]
        kp[:, root + 1:root + 21, :2] = kp[:, wrist, None, :2] + fingers
        kp[:, root + 1:root + 21, 2] = 1.0
    return kp


def move_wrist(kp, wrist, dxy):
    """Shift a wrist (and its hand) by dxy (F, 2) px."""
    kp[:, wrist, :2] += dxy
    return place_hands(kp)


def test_a_still_body_has_no_speed_strokes_range_or_shape_change():
    m = R.measures(body())
    for key in ("speed_mean", "speed_p99", "stroke_fraction", "range_x", "range_y",
                "hand_shape", "bone_cv_upper", "bone_cv_fore", "shoulder_cv"):
        assert m[key] == pytest.approx(0.0, abs=1e-9), key
    assert m["wrist_gap"] == pytest.approx(120 / SW)
    assert m["lip_gap_mean"] == pytest.approx(10 * 320 / SW)
    assert math.isnan(m["lr_corr"]) and math.isnan(m["smoothness"])  # nothing moves: undefined
    assert set(m) == set(R.UNITS) - set(R.AUDIO_KEYS) - {"diversity"}


def test_constant_speed_range_and_strokes():
    f = 61
    kp = move_wrist(body(f), 4, np.stack([3.0 * np.arange(f), np.zeros(f)], axis=1))
    m = R.measures(kp)
    assert m["speed_mean"] == pytest.approx(1.5)  # 3 % SW on wrist 4, 0 on wrist 7, pooled
    assert m["speed_p99"] == pytest.approx(3.0)
    assert m["stroke_fraction"] == 0.0  # 3 % SW is under the 5 % stroke speed
    assert m["range_x"] == pytest.approx((0.9 * 180 / SW + 0) / 2)  # P95 - P5 of a ramp
    assert m["range_y"] == pytest.approx(0.0)
    assert m["smoothness"] == pytest.approx(0.0, abs=1e-9)  # no acceleration
    assert m["hand_shape"] == pytest.approx(0.0, abs=1e-9)  # the hand moves rigidly
    fast = R.measures(move_wrist(body(f), 7, np.stack([np.zeros(f), 6.0 * np.arange(f)], 1)))
    assert fast["stroke_fraction"] == 1.0 and fast["speed_mean"] == pytest.approx(3.0)


def test_missing_frames_are_skipped_not_read_as_jumps():
    f = 61
    kp = move_wrist(body(f), 4, np.stack([3.0 * np.arange(f), np.zeros(f)], axis=1))
    drop = np.random.default_rng(0).random(f) < 0.2
    kp[np.ix_(drop, [4, 7])] = 0.0  # x = y = c = 0: missing, as writers store it
    m = R.measures(kp)
    assert m["speed_p99"] == pytest.approx(3.0) and m["speed_mean"] == pytest.approx(1.5)
    kp[:, 7] = 0.0
    m = R.measures(kp)
    assert m["speed_mean"] == pytest.approx(3.0)  # wrist 4 alone
    assert math.isnan(m["lr_corr"]) and math.isnan(m["wrist_gap"])
    assert math.isfinite(m["bone_cv_upper"])


def test_a_body_with_nothing_gives_nan_everywhere_not_an_error():
    wave = np.random.default_rng(0).normal(0, 0.1, SR * 4).astype(np.float32)
    m = R.measures(np.zeros((60, 137, 3)), wave)
    assert set(m) == set(R.UNITS) - {"diversity"}
    assert m.pop("silent_frames") == 0  # no lips, so no silent frame is counted
    assert all(math.isnan(v) for v in m.values())
    no_shoulders = body()
    no_shoulders[:, [2, 5], 2] = 0.0
    m = R.measures(no_shoulders)
    assert math.isnan(m["speed_mean"]) and math.isnan(m["lip_gap_mean"])
    assert m["bone_cv_fore"] == pytest.approx(0.0)  # needs no shoulder width
    assert math.isnan(R.measures(body(1))["speed_mean"])  # one frame has no motion


def test_lockstep_wrists_correlate_1_and_mirrored_ones_minus_1():
    f = 90
    walk = np.cumsum(np.random.default_rng(1).normal(0, 4, f))
    dy = np.stack([np.zeros(f), walk], axis=1)
    same = move_wrist(move_wrist(body(f), 4, dy), 7, dy)
    assert R.measures(same)["lr_corr"] == pytest.approx(1.0)
    mirrored = move_wrist(move_wrist(body(f), 4, dy), 7, -dy)
    assert R.measures(mirrored)["lr_corr"] == pytest.approx(-1.0)


def test_a_forearm_turning_about_the_elbow_keeps_its_length():
    f = 60
    angle = np.linspace(0, np.pi / 2, f)  # wrist 4 circles elbow 3 at the forearm's 80 px
    kp = body(f)
    kp[:, 4, :2] = kp[:, 3, :2] + 80 * np.stack([np.sin(angle), np.cos(angle)], axis=1)
    place_hands(kp)
    m = R.measures(kp)
    assert m["bone_cv_fore"] == pytest.approx(0.0, abs=1e-9) and m["speed_mean"] > 0
    kp[:, 4, 1] += 10 * np.sin(np.arange(f))  # now the forearm stretches
    assert R.measures(kp)["bone_cv_fore"] > 1.0


def test_hand_shape_of_a_known_oscillation():
    f = 60
    wiggle = np.zeros((f, 20, 2))
    wiggle[:, :, 0] = 4.0 * np.where(np.arange(f) % 2, 1, -1)[:, None]  # +-4 px, mean 0
    fingers = np.broadcast_to(np.stack([np.zeros(20), np.full(20, 40.0)], 1), (f, 20, 2))
    kp = place_hands(body(f), right=fingers + wiggle, left=fingers)
    # right hand: every point is 4 px from its mean and sqrt(40^2 + 4^2) px from the wrist
    expected = 100 * 4 / math.hypot(40, 4) / 2  # the left hand's 0 averaged in
    assert R.measures(kp)["hand_shape"] == pytest.approx(expected)


def test_noise_raises_smoothness():
    f = 150
    t = np.arange(f) / FPS
    path = 40 * np.stack([np.sin(np.pi * t), np.cos(np.pi * t)], axis=1)
    clean = R.measures(move_wrist(move_wrist(body(f), 4, path), 7, -path))["smoothness"]
    assert clean == pytest.approx(np.pi / FPS, rel=0.01)  # |a| / |v| of a circle = w dt
    noise = np.random.default_rng(2).normal(0, 3, (2, f, 2))
    noisy = R.measures(move_wrist(move_wrist(body(f), 4, path + noise[0]), 7,
                                  -path + noise[1]))["smoothness"]
    assert noisy > clean + 0.5


def envelope_wave(seconds=6.0, seed=0):
    """A 220 Hz tone whose amplitude follows a slow envelope, and that envelope per frame."""
    t = np.arange(int(seconds * SR)) / SR
    env = 0.3 * (1 + np.sin(2 * np.pi * 0.8 * t)) ** 2
    wave = env * np.sin(2 * np.pi * 220 * t)
    return wave.astype(np.float32), env


def test_frame_rms_of_a_steady_tone():
    t = np.arange(SR * 2) / SR
    rms = R.frame_rms(0.5 * np.sin(2 * np.pi * 300 * t), 1000, FPS, SR)
    assert rms.shape == (30,)  # the audio covers 30 frames, fewer than asked
    assert np.allclose(rms, 0.5 / math.sqrt(2), rtol=0.01)


def test_a_mouth_opening_with_the_energy_tracks_it():
    wave, env = envelope_wave()
    f = int(len(wave) * FPS / SR)
    kp = body(f)
    frame_env = np.array([env[int((i + 0.5) * SR / FPS)] for i in range(f)])
    kp[:, 91, 1] = kp[:, 87, 1] + 1 + 20 * frame_env
    m = R.measures(kp, wave)
    assert m["lip_energy_r"] > 0.98
    kp[:, 91, 1] = kp[:, 87, 1] + 1 + np.random.default_rng(0).uniform(0, 20, f)
    assert abs(R.measures(kp, wave)["lip_energy_r"]) < 0.3


def test_silence_closes_the_mouth_or_not():
    t = np.arange(SR * 4) / SR
    steady = (0.3 * np.sin(2 * np.pi * 220 * t)).astype(np.float32)
    wave = steady.copy()
    wave[SR * 2:] = np.random.default_rng(0).normal(0, 1e-5, SR * 2)  # 2 s of room hiss
    kp = body(60)
    kp[:, 91, 1] = kp[:, 87, 1] + np.where(np.arange(60) < 30, 10.0, 0.5)  # 0.5 px at SW 100
    assert R.measures(kp, wave)["mouth_closed_silent"] == 1.0
    assert R.measures(kp, wave)["silent_frames"] == 30  # the 2 s of hiss at 15 fps
    kp[:, 91, 1] = kp[:, 87, 1] + 10.0  # 10 px at SW 100 = 32 px at SW 320: open
    assert R.measures(kp, wave)["mouth_closed_silent"] == 0.0
    assert math.isnan(R.measures(kp, steady)["mouth_closed_silent"])  # never silent
    assert R.measures(kp, np.zeros(SR * 4, np.float32))["mouth_closed_silent"] == 0.0


def click_wave(seconds, seed):
    """Noise bursts at irregular times 0.5-1.3 s apart, a quiet floor between them."""
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.5, 1.3, int(seconds)))
    times = times[times < seconds - 0.5]
    w = rng.normal(0, 1e-4, int(seconds * SR)).astype(np.float32)
    for t in times:
        i = int(t * SR)
        w[i:i + 800] += (rng.normal(0, 0.3, 800) * np.exp(-np.arange(800) / 200)).astype(np.float32)
    return w


def beat_motion(frames, beat_frames):
    """x path whose np.gradient speed is 3.5 at each beat frame and rises 1 px/frame per frame
    away from it (until halfway to the next): strict speed minima exactly at the beats."""
    n = np.arange(frames)
    nearest = beat_frames[np.abs(n[:, None] - 0.5 - beat_frames[None]).argmin(axis=1)]
    step = 3.0 + np.abs(n - 0.5 - nearest)  # x(n) - x(n-1)
    return np.stack([np.cumsum(step), np.zeros(frames)], axis=1)


def test_beats_on_the_onsets_score_high_and_random_beats_do_not():
    seconds = 30
    wave = click_wave(seconds, seed=3)
    f = int(seconds * FPS)
    onsets = np.round(M.audio_onsets(wave) * FPS).astype(int)
    assert onsets.size > 15
    path = beat_motion(f, onsets)
    on_beat = R.measures(move_wrist(move_wrist(body(f), 4, path), 7, path), wave)["beat_z"]
    assert on_beat > 4.0
    rng = np.random.default_rng(4)
    random_z = []
    for _ in range(4):
        fake = np.sort(rng.choice(np.arange(5, f - 5), onsets.size, replace=False))
        path = beat_motion(f, fake)
        random_z.append(R.measures(move_wrist(move_wrist(body(f), 4, path), 7, path),
                                   wave)["beat_z"])
    assert abs(np.mean(random_z)) < 1.0 and max(random_z) < on_beat / 2
    assert math.isnan(R.measures(body(f), wave)["beat_z"])  # a still body has no beats


def test_diversity_is_the_mean_pairwise_shift_over_points_produced_in_both():
    a = body(20)
    b, c = a.copy(), a.copy()
    b[..., :2] += [3.0, 4.0]
    c[..., :2] += [6.0, 8.0]
    b[:, 4] = [1e6, 1e6, 0.0]  # missing in b: never compared
    assert R.diversity([a, b]) == pytest.approx(5.0)
    assert R.diversity([a, b, c]) == pytest.approx((5 + 10 + 5) / 3)
    with pytest.raises(ValueError, match="at least 2"):
        R.diversity([a])
    with pytest.raises(ValueError, match="shape"):
        R.diversity([a, a[:10]])


def test_bad_shapes_and_audio_raise_value_error():
    for bad in (np.zeros((10, 137, 2)), np.zeros((137, 3)), np.zeros((0, 137, 3)),
                np.zeros((10, 121, 3))):
        with pytest.raises(ValueError, match="137, 3"):
            R.measures(bad)
    with pytest.raises(ValueError, match="mono"):
        R.measures(body(), np.zeros((2, SR), np.float32))
    with pytest.raises(ValueError, match="16000 Hz"):
        R.measures(body(), np.zeros(SR, np.float32), sample_rate=8000)
    with pytest.raises(ValueError, match="NaN"):
        R.measures(body(), np.full(SR, np.nan, np.float32))


def test_summarize_pools_silent_frames_over_clips():
    # 9 silent frames all shut and 151 with 60 shut: 69 of 160, not the clips' mean 0.70.
    rows = [{"mouth_closed_silent": 1.0, "silent_frames": 9, "speed_mean": 1.0},
            {"mouth_closed_silent": 60 / 151, "silent_frames": 151, "speed_mean": 3.0},
            {"mouth_closed_silent": math.nan, "silent_frames": 0, "speed_mean": 2.0}]
    s = R.summarize(rows)
    assert s["mouth_closed_silent"] == pytest.approx(69 / 160)
    assert s["silent_frames"] == pytest.approx(160 / 3) and s["speed_mean"] == 2.0
    # without counts (older rows) it stays the clips' mean
    assert R.summarize([{"mouth_closed_silent": 1.0}, {"mouth_closed_silent": 0.5}])[
        "mouth_closed_silent"] == pytest.approx(0.75)


def test_summarize_ignores_nan_and_goals_say_met_or_not_measured():
    s = R.summarize([{"speed_mean": 1.0, "lr_corr": math.nan}, {"speed_mean": 3.0, "lr_corr": 0.2},
                     {"speed_mean": 2.0, "lr_corr": math.nan}])
    assert s == {"speed_mean": 2.0, "lr_corr": pytest.approx(0.2)}
    assert math.isnan(R.summarize([{"beat_z": math.nan}])["beat_z"])
    with pytest.raises(ValueError):
        R.summarize([])
    goals = {k: (v, g, met) for k, v, g, met in R.check_goals(s)}
    assert goals["speed_mean"][1:] == (">= 2", True) and goals["lr_corr"][2] is True
    assert goals["hand_shape"][2] is None and math.isnan(goals["hand_shape"][0])
    assert {k for k, _, _ in R.GOALS} <= set(R.UNITS)
    assert not any(met for _, _, _, met in R.check_goals({"speed_mean": 1.99}))


def test_format_table_has_a_column_per_row_and_a_unit_per_line():
    model = R.measures(body())
    text = R.format_table({"model": model, "Oliver": R.OLIVER}, goals="model")
    lines = text.splitlines()
    assert lines[0].split() == ["measure", "unit", "model", "Oliver", "goal"]
    speed = next(x for x in lines if x.startswith("speed_mean"))
    assert "% SW/frame" in speed and "2.65" in speed and speed.endswith(">= 2 NO")
    lr = next(x for x in lines if x.startswith("lr_corr"))
    assert lr.split()[2] == "-" and lr.endswith("<= 0.5 -")  # NaN: not measured
    assert len(lines) == 2 + len(set(model) | set(R.OLIVER))
    only = R.format_table({"a": {"beat_z": 2.0}}, keys=["beat_z"]).splitlines()
    assert len(only) == 3 and only[2].split() == ["beat_z", "z", "2.00"]


def test_analyze_cli_prints_the_table_and_writes_json(tmp_path):
    import json

    import soundfile as sf
    from click.testing import CliRunner

    from gesturegen.cli import main
    from gesturegen.writers import read_keypoints, write_keypoints

    f = 60
    path = 40 * np.stack([np.sin(np.arange(f) / 3), np.cos(np.arange(f) / 5)], axis=1)
    write_keypoints(tmp_path / "take.json", move_wrist(body(f), 4, path), {"fps": FPS})
    wave, _ = envelope_wave(4.0)
    sf.write(tmp_path / "speech.wav", wave, SR)
    out = tmp_path / "res" / "realism.json"
    r = CliRunner().invoke(main, ["analyze", str(tmp_path / "take.json"), "--audio",
                                  str(tmp_path / "speech.wav"), "--json", str(out)])
    assert r.exit_code == 0, r.output
    header = r.output.splitlines()[1].split()
    assert header == ["measure", "unit", "take", "Oliver", "goal"]
    assert "lip_energy_r" in r.output and "goals met:" in r.output
    doc = json.loads(out.read_text())
    kp, _ = read_keypoints(tmp_path / "take.json")
    from gesturegen.audio import load_audio
    expected = R.measures(kp, load_audio(tmp_path / "speech.wav"))
    assert doc["format"] == "gesturegen-realism" and doc["num_frames"] == f
    for k, v in expected.items():
        assert (doc["measures"][k] is None) if math.isnan(v) else doc["measures"][k] == \
            pytest.approx(v), k
    assert {g["key"] for g in doc["goals"]} == {k for k, _, _ in R.GOALS}
    r = CliRunner().invoke(main, ["analyze", str(tmp_path / "take.json")])
    assert r.exit_code == 0 and "beat_z" not in r.output and "no audio" in r.output
    r = CliRunner().invoke(main, ["analyze", str(tmp_path / "missing.json")])
    assert r.exit_code == 1 and r.output.startswith("error:") and "missing.json" in r.output


def test_realism_and_analyze_never_import_torch():
    import subprocess
    import sys

    code = ("import sys; sys.modules['torch'] = None; import gesturegen.realism, "
            "gesturegen.cli.analyze; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr
