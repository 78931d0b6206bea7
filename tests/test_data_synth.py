"""The synthetic speaker: layout, determinism, anatomy, audio-driven motion, hidden styles."""

import csv
import hashlib
from pathlib import Path

import numpy as np
import pytest

from gesturegen.audio import CLIP_FRAMES, CLIP_SAMPLES, mel_spectrogram
from gesturegen.data import speaker3d as s3
from gesturegen.data.babble import babble
from gesturegen.data.features import frame_energy, summary_features
from gesturegen.data.generate import make_synthetic
from gesturegen.data.sdt import CSV_COLUMNS, load_split, read_rows
from gesturegen.data.stats import load_stats
from gesturegen.data.synthetic import CANVAS, STYLE_COLUMNS, sample_style, simulate_clip
from gesturegen.skeleton import HAND_EDGES, PRODUCED_137

N_CLIPS = 96  # enough clips for a cross-validated probe to sit near chance; ~4 s to make


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    root = tmp_path_factory.mktemp("synth")
    make_synthetic(root, N_CLIPS, seed=7, speaker="spk", jobs=1)
    return root / "spk"


def _all_clips(speaker_dir):
    parts = [load_split(speaker_dir, s) for s in ("train", "dev", "test")]
    return (np.concatenate([p["pose"] for p in parts]), np.concatenate([p["audio"] for p in parts]),
            sum((p["pose_fn"] for p in parts), []))


def _styles(speaker_dir):
    with open(speaker_dir / "styles.csv", newline="") as f:
        return {r["pose_fn"]: r for r in csv.DictReader(f)}


def test_layout(synth):
    rows = read_rows(synth)
    assert len(rows) == N_CLIPS
    assert list(rows[0]) == CSV_COLUMNS + ["language", "voice"]
    assert {r["language"] for r in rows} == {"babble"}
    assert {r["dataset"] for r in rows} == {"train", "dev", "test"}
    with np.load(synth / rows[0]["pose_fn"]) as z:
        assert sorted(z.files) == ["audio", "pose"]
        assert z["pose"].shape == (CLIP_FRAMES, 3, 137) and z["pose"].dtype == np.float32
        assert z["audio"].shape == (CLIP_SAMPLES,) and z["audio"].dtype == np.float32
    styles = _styles(synth)
    assert set(styles) == {r["pose_fn"] for r in rows}
    first = next(iter(styles.values()))
    assert set(STYLE_COLUMNS) <= set(first)
    assert all(np.isfinite(float(first[c])) for c in STYLE_COLUMNS)
    stats = load_stats(synth)
    assert stats["num_clips"] == sum(r["dataset"] == "train" for r in rows)
    assert CANVAS[0] / 6 <= stats["shoulder_width"] <= CANVAS[0] / 4


def _digest(folder: Path) -> dict:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_same_seed_same_bytes_whatever_the_jobs(tmp_path):
    make_synthetic(tmp_path / "a", 10, seed=3, jobs=1)
    make_synthetic(tmp_path / "b", 10, seed=3, jobs=2)
    make_synthetic(tmp_path / "c", 10, seed=4, jobs=1)
    a, b, c = (_digest(tmp_path / x / "synth") for x in "abc")
    assert a == b
    assert a["clips/synth-000000.npz"] != c["clips/synth-000000.npz"]


def test_quiet_clips_rest_with_lips_shut_and_leave_the_others_as_they_were(tmp_path):
    from gesturegen.data.generate import ROOM_TONE_TOP_DB
    from gesturegen.skeleton import LIP_LOWER_137, LIP_UPPER_137

    make_synthetic(tmp_path / "plain", 20, seed=3, jobs=1)
    make_synthetic(tmp_path / "q", 20, seed=3, jobs=1, quiet=0.5)
    plain, q = _digest(tmp_path / "plain" / "synth"), _digest(tmp_path / "q" / "synth")
    rows = read_rows(tmp_path / "q" / "synth")
    quiet = [r for r in rows if r["language"] == "none"]
    assert 4 <= len(quiet) <= 16  # a share of 0.5 of 20 clips
    for r in rows:  # a speaking clip is the very same bytes as without quiet clips
        assert (q[r["pose_fn"]] == plain[r["pose_fn"]]) == (r["language"] != "none")
    speaking = load_split(tmp_path / "plain" / "synth", "train")["pose"]
    for r in quiet:
        with np.load(tmp_path / "q" / "synth" / r["pose_fn"]) as z:
            pose, wave = z["pose"], z["audio"]
        level = 10 * np.log10(np.mean(wave.astype(np.float64) ** 2) + 1e-30)
        assert level < ROOM_TONE_TOP_DB  # too faint to be heard as speech
        lips = np.abs(pose[:, 1, LIP_LOWER_137] - pose[:, 1, LIP_UPPER_137])
        gap_speaking = np.abs(speaking[:, :, 1, LIP_LOWER_137] - speaking[:, :, 1, LIP_UPPER_137])
        assert lips.max() < 0.25 * gap_speaking.max()  # shut
        wrist = np.linalg.norm(np.diff(pose[:, :2, [4, 7]], axis=0), axis=1).mean()
        wrist_speaking = np.linalg.norm(np.diff(speaking[:, :, :2, [4, 7]], axis=1), axis=2).mean()
        assert wrist < 0.5 * wrist_speaking  # at rest
    with pytest.raises(ValueError, match="quiet"):
        make_synthetic(tmp_path / "bad", 2, quiet=1.5)


def test_long_pauses_rest_mid_clip_and_leave_the_other_clips_as_they_were(tmp_path):
    from gesturegen.data.generate import PAUSE_SECONDS
    from gesturegen.skeleton import LIP_LOWER_137, LIP_UPPER_137

    make_synthetic(tmp_path / "plain", 20, seed=3, jobs=1)
    make_synthetic(tmp_path / "p", 20, seed=3, jobs=1, pauses=0.5)
    plain, paused = _digest(tmp_path / "plain" / "synth"), _digest(tmp_path / "p" / "synth")
    rows = read_rows(tmp_path / "p" / "synth")
    with_pause = [r for r in rows if r["pause"]]
    assert 4 <= len(with_pause) <= 16  # a share of 0.5 of 20 clips
    for r in rows:  # a clip without a pause is the very same bytes as without the option
        assert (paused[r["pose_fn"]] == plain[r["pose_fn"]]) == (not r["pause"])
    for r in with_pause:
        a, b = (float(x) for x in r["pause"].split()[1].rstrip(" s").split("-"))
        assert PAUSE_SECONDS[0] - 0.01 <= b - a <= PAUSE_SECONDS[1] + 0.01 and a >= 0.29
        with np.load(tmp_path / "p" / "synth" / r["pose_fn"]) as z:
            pose = z["pose"]
        mid = slice(int((a + (b - a) / 3) * 15), int((b - (b - a) / 3) * 15))  # its middle third
        lips = np.abs(pose[:, 1, LIP_LOWER_137] - pose[:, 1, LIP_UPPER_137])
        assert lips[mid].max() < 0.25 * lips.max()  # shut in the middle of the pause
        speed = np.linalg.norm(np.diff(pose[:, :2, [4, 7]], axis=0), axis=1).mean(axis=1)
        assert speed[mid].max() < 0.5 * speed.max()  # no stroke there: breath and drift only
    with pytest.raises(ValueError, match="long-pauses"):
        make_synthetic(tmp_path / "bad", 2, pauses=-0.1)


def _clip(k=0, style=None, wave=None):
    rng = np.random.default_rng(k)
    style = sample_style(rng) if style is None else style
    wave = babble(CLIP_SAMPLES, rng) if wave is None else wave
    return simulate_clip(wave, style, np.random.default_rng(100 + k)), style, wave


def test_bone_lengths_constant_in_3d():
    for k in range(4):
        pts = _clip(k)[0]["points3d"]
        for i, j in s3.BONES_137 + HAND_EDGES:
            length = np.linalg.norm(pts[:, i] - pts[:, j], axis=-1)
            assert length.max() - length.min() < 1e-9, (i, j)


def test_shoulder_line_within_3_percent(synth):
    poses, _, _ = _all_clips(synth)
    width = np.linalg.norm(poses[:, :, :2, 2] - poses[:, :, :2, 5], axis=-1)
    dev = np.abs(width / width.mean(axis=1, keepdims=True) - 1.0)
    assert dev.max() < 0.03


def test_joint_ranges_and_canvas(synth):
    for k in range(4):
        out = _clip(k)[0]
        lo, hi = s3.ARM_LIMITS[:, 0], s3.ARM_LIMITS[:, 1]
        assert np.all(out["angles"] >= lo) and np.all(out["angles"] <= hi)
        pts = out["points3d"]
        for sh, el, wr in [(2, 3, 4), (5, 6, 7)]:
            u, f = pts[:, el] - pts[:, sh], pts[:, wr] - pts[:, el]
            cos = np.sum(u * f, -1) / np.linalg.norm(u, axis=-1) / np.linalg.norm(f, axis=-1)
            elbow = np.arccos(np.clip(cos, -1, 1))
            assert np.all(elbow >= lo[3] - 1e-6) and np.all(elbow <= hi[3] + 1e-6)
    poses, _, _ = _all_clips(synth)
    xy = poses[:, :, :2, PRODUCED_137]
    assert xy[:, :, 0].min() > 0 and xy[:, :, 0].max() < CANVAS[0]
    assert xy[:, :, 1].min() > 0 and xy[:, :, 1].max() < CANVAS[1]
    assert np.all(poses[:, :, :, ~PRODUCED_137] == 0)
    conf = poses[:, :, 2, PRODUCED_137]
    assert conf.min() >= 0.6 and conf.max() <= 0.95


def test_motion_scale_like_the_paper_data(synth):
    poses, _, _ = _all_clips(synth)
    speed = np.linalg.norm(np.diff(poses[:, :, :2, [4, 7]], axis=1), axis=2)
    assert 5.0 < speed.mean() < 12.0  # paper data: 6-10 px/frame on average
    assert 20.0 < np.percentile(speed, 99) < 70.0
    lips = np.linalg.norm(poses[:, :, :2, 25 + 62] - poses[:, :, :2, 25 + 66], axis=-1)
    assert lips.min() >= 0.0 and lips.max() < 32.0 and 5.0 < lips.mean() < 12.0


def test_a_clip_starts_and_ends_mid_talk(synth):
    """A clip is a stretch of talk going on: its wrists move at its first and last frames
    as in its middle (simulated from its first frame, clips began with a lurch, the first step
    3x the median, and slowed to 0.7x at the end)."""
    poses, _, _ = _all_clips(synth)
    speed = np.linalg.norm(np.diff(poses[:, :, :2, [4, 7]], axis=1), axis=2).mean(axis=(0, 2))
    middle = np.median(speed[8:-8])
    assert 0.7 < speed[:3].mean() / middle < 1.3
    assert 0.7 < speed[-3:].mean() / middle < 1.3


def test_mouth_follows_energy_in_every_clip(synth):
    poses, audio, _ = _all_clips(synth)
    lips = np.linalg.norm(poses[:, :, :2, 25 + 62] - poses[:, :, :2, 25 + 66], axis=-1)
    for lip, wave in zip(lips, audio):
        assert np.corrcoef(lip, frame_energy(wave, CLIP_FRAMES))[0, 1] > 0.6


def test_same_audio_two_styles_differ():
    base, style, wave = _clip(0)
    other = dict(style, rest_height=1.0 - style["rest_height"], amplitude=1.1,
                 handedness=-style["handedness"] or 1.0, arm_spread=1.0 - style["arm_spread"])
    out = simulate_clip(wave, other, np.random.default_rng(100))
    wrists = lambda o: o["pose"][:, :2, [4, 7]]  # noqa: E731
    assert np.linalg.norm(wrists(base) - wrists(out), axis=1).mean() > 25.0
    # ...while the audio-driven parts stay: same lip track up to head pose.
    lip = lambda o: np.linalg.norm(o["pose"][:, :2, 87] - o["pose"][:, :2, 91], axis=1)  # noqa
    assert np.corrcoef(lip(base), lip(out))[0, 1] > 0.9


def test_audio_drives_beats():
    style = sample_style(np.random.default_rng(1))
    style.update(amplitude=1.0, beat_rate_gain=1.5)
    silent = np.random.default_rng(2).normal(0, 1e-4, CLIP_SAMPLES).astype(np.float32)
    quiet = simulate_clip(silent, style, np.random.default_rng(3))["pose"]
    speech = simulate_clip(babble(CLIP_SAMPLES, np.random.default_rng(4)), style,
                           np.random.default_rng(3))["pose"]
    move = lambda p: np.linalg.norm(np.diff(p[:, :2, [4, 7]], axis=0), axis=1).mean()  # noqa
    assert move(speech) > 1.5 * move(quiet)


def _ridge_cv_r2(x, y, alpha=1.0, folds=4):
    """Out-of-fold R^2 of a ridge regression from x (n, d) to y (n,)."""
    n = len(y)
    pred = np.empty(n)
    for f in range(folds):
        test = np.arange(n) % folds == f
        mu, sd = x[~test].mean(0), x[~test].std(0) + 1e-9
        xt, xv = (x[~test] - mu) / sd, (x[test] - mu) / sd
        yt = y[~test] - y[~test].mean()
        w = np.linalg.solve(xt.T @ xt + alpha * np.eye(x.shape[1]), xt.T @ yt)
        pred[test] = xv @ w + y[~test].mean()
    return 1.0 - np.sum((y - pred) ** 2) / np.sum((y - y.mean()) ** 2)


def _audio_features(wave):
    mel = np.log(mel_spectrogram(wave) + 1e-8)
    bands = mel.reshape(8, 10, -1).mean(axis=(1, 2))
    return np.concatenate([summary_features(wave, CLIP_FRAMES), bands])


def test_audio_does_not_predict_style(synth):
    poses, audio, names = _all_clips(synth)
    styles = _styles(synth)
    x = np.stack([_audio_features(w) for w in audio])
    for col in STYLE_COLUMNS:
        y = np.array([float(styles[n][col]) for n in names])
        assert _ridge_cv_r2(x, y, alpha=10.0) <= 0.1, col
    # The probe itself works: it predicts an audio-driven quantity, the mean lip opening.
    lips = np.linalg.norm(poses[:, :, :2, 87] - poses[:, :, :2, 91], axis=-1)
    assert _ridge_cv_r2(x, lips.mean(1) / lips.max(1), alpha=10.0) > 0.3
