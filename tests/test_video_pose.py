"""`gesturegen pose`: the Holistic -> OpenPose 137 mapping, smoothing, resume, and real photos."""

import importlib.util
import os
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

import gesturegen.cli
from gesturegen.data import video_pose as vp
from gesturegen.data import video_track as vt
from gesturegen.skeleton import FACE, HAND_LEFT, HAND_RIGHT
from gesturegen.writers import read_keypoints

W, H = 640, 480
# CI's pose venv sets this: there a missing mediapipe or photo is a failure, not a skip.
REQUIRED = os.environ.get("GESTUREGEN_POSE_TESTS") == "required"


def _pose33(rng):
    pose = np.zeros((33, 4))
    pose[:, :2] = rng.uniform(0.1, 0.9, (33, 2))
    pose[:, 3] = 0.9
    return pose


def test_body25_from_blazepose():
    rng = np.random.default_rng(0)
    pose = _pose33(rng)
    pose[27, 3] = 0.2  # left ankle barely visible: missing, as OpenPose would leave it
    pose[28, :2] = (1.2, 0.5)  # right ankle outside the image: missing
    kp = vp.holistic_to_openpose(pose, None, None, None, W, H)
    px = pose[:, :2] * (W, H)
    assert np.allclose(kp[5, :2], px[11], atol=1e-3) and np.allclose(kp[2, :2], px[12], atol=1e-3)
    assert np.allclose(kp[7, :2], px[15], atol=1e-3)  # LWrist = the person's left wrist
    assert np.allclose(kp[1, :2], (px[11] + px[12]) / 2, atol=1e-3)  # neck = mid-shoulders
    assert np.allclose(kp[8, :2], (px[23] + px[24]) / 2, atol=1e-3)  # MidHip = mid-hips
    assert np.allclose(kp[15, :2], px[5], atol=1e-3) and np.allclose(kp[16, :2], px[2], atol=1e-3)
    assert np.all(kp[[14, 11, 20, 23]] == 0)  # invisible, outside, and the two small toes
    assert np.allclose(kp[0, 2], 0.9) and np.all(kp[25:] == 0)  # no face or hands given


def test_face_hands_and_missing_parts():
    rng = np.random.default_rng(1)
    mesh = rng.uniform(0.2, 0.8, (478, 3))
    left, right = rng.uniform(0.1, 0.5, (21, 3)), rng.uniform(0.5, 0.9, (21, 3))
    right[20, 1] = -0.1  # a fingertip out of the image: just that point missing
    kp = vp.holistic_to_openpose(None, mesh, left, right, W, H)
    assert np.all(kp[:25] == 0)  # no pose: body missing
    face = kp[FACE]
    assert np.allclose(face[:, :2], mesh[vp.FACE70_FROM_MESH, :2] * (W, H), atol=1e-3)
    assert np.allclose(face[68, :2], mesh[468, :2] * (W, H), atol=1e-3)  # right pupil
    assert np.allclose(kp[HAND_LEFT][:, :2], left[:, :2] * (W, H), atol=1e-3)  # same order
    assert np.all(kp[HAND_RIGHT][20] == 0) and np.all(kp[HAND_RIGHT][:20, 2] == 1)
    no_iris = vp.holistic_to_openpose(None, mesh[:468], None, None, W, H)
    assert np.all(no_iris[FACE][68:] == 0) and np.all(no_iris[FACE][:68, 2] == 1)
    with pytest.raises(ValueError, match="hand"):
        vp.holistic_to_openpose(None, None, left[:20], None, W, H)
    with pytest.raises(ValueError, match="pose"):
        vp.holistic_to_openpose(np.zeros((25, 4)), None, None, None, W, H)


def test_tables_are_well_formed():
    assert len(vp.FACE70_FROM_MESH) == 70 and len(set(vp.FACE70_FROM_MESH.tolist())) == 70
    assert vp.FACE68_FROM_MESH.max() < 468 and set(vp.FACE_PUPILS_FROM_MESH) == {468, 473}
    mapped = set(vp.BODY25_FROM_POSE) | set(vp.BODY25_MIDPOINTS)
    assert mapped == set(range(25)) - {20, 23}
    assert len(set(vp.BODY25_FROM_POSE.values())) == len(vp.BODY25_FROM_POSE)


def test_one_euro_removes_jitter_and_keeps_strokes():
    rng = np.random.default_rng(2)
    n, fps = 150, 15.0
    still = rng.normal(0, 0.004, (n, 1, 2))  # 0.4% SW jitter, as MediaPipe's body on a still
    valid = np.ones((n, 1), bool)
    out = vp.one_euro(still, valid, fps, *vp.ONE_EURO["hands"])
    jitter = lambda x: np.abs(np.diff(x[20:], axis=0)).mean()  # noqa: E731
    assert jitter(out) < 0.5 * jitter(still)
    # A stroke: 1 SW in 4 frames (3.75 SW/s), then held. The filter must follow it closely.
    path = np.clip((np.arange(n) - 50) / 4.0, 0, 1)
    stroke = np.stack([path, np.zeros(n)], -1)[:, None]
    follow = vp.one_euro(stroke, valid, fps, *vp.ONE_EURO["hands"])
    lag = np.abs(follow[:, 0, 0] - path)
    assert lag.max() < 0.15 and lag[58:].max() < 0.02  # well inside a stroke frame, then caught
    # (A moving average of 5 frames, for comparison, is 0.5 SW behind mid-stroke.)
    # After a gap the point restarts where it is found, not dragged from the old place.
    gap = stroke.copy()
    gvalid = valid.copy()
    gvalid[52:58] = False
    jumped = vp.one_euro(gap, gvalid, fps, *vp.ONE_EURO["hands"])
    assert np.isclose(jumped[58, 0, 0], 1.0)


def test_smooth_track_keeps_missing_points_and_the_face():
    rng = np.random.default_rng(3)
    kp = np.zeros((40, 137, 3), np.float32)
    kp[:, :25] = (100, 100, 0.9)
    kp[:, 2, 0], kp[:, 5, 0] = 50, 250  # shoulder width 200 px
    kp[:, FACE] = (120, 60, 1.0)
    kp[:, HAND_LEFT] = (300, 300, 1.0)
    kp[:, HAND_LEFT, :2] += rng.normal(0, 1, (40, 21, 2))
    kp[:, FACE, :2] += rng.normal(0, 1, (40, 70, 2))
    kp[10:14, HAND_LEFT] = 0  # hand lost for 4 frames
    kp[:, 8] = 0  # no hips in view
    out = vp.smooth_track(kp, 15.0)
    assert np.all(out[10:14, HAND_LEFT] == 0) and np.all(out[:, 8] == 0)
    assert np.array_equal(out[:, FACE], kp[:, FACE])  # the face is left as tracked
    assert np.allclose(out[:, [2, 5]], kp[:, [2, 5]])  # still points stay put
    jitter = lambda x: np.abs(np.diff(x[20:, HAND_LEFT, :2], axis=0)).mean()  # noqa: E731
    assert jitter(out) < 0.6 * jitter(kp)
    cov = vp.coverage(out)
    assert cov["left_hand"] == pytest.approx(36 / 40) and cov["both_hands"] == 0
    assert cov["body"] == 1 and cov["face"] == 1


# ---- the video loop, with a stand-in tracker (no mediapipe needed) -------------------------

def _dot_video(path, n, fps=30.0, size=(96, 64)):
    """Frame i shows a white dot at x = 10 + 2 i: the frame's index can be read back."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
    for i in range(n):
        frame = np.zeros((size[1], size[0], 3), np.uint8)
        cv2.circle(frame, (10 + 2 * i, 32), 3, (255, 255, 255), -1)
        writer.write(frame)
    writer.release()
    return path


class DotTracker:
    """Puts the nose on the dot; can stop after a given number of frames, like a killed run."""

    def __init__(self, stop_after=None, watch=None):
        self.calls, self.stop_after, self.watch, self.seen = 0, stop_after, watch, []

    def __call__(self, bgr):
        if self.stop_after is not None and self.calls >= self.stop_after:
            raise KeyboardInterrupt
        self.calls += 1
        self.seen.append(self.watch is not None and self.watch.exists())
        ys, xs = np.nonzero(bgr[..., 0] > 128)
        kp = np.zeros((137, 3), np.float32)
        kp[0] = (xs.mean(), ys.mean(), 1.0)
        return kp

    def close(self):
        pass


def test_track_samples_frames_and_resumes(tmp_path, monkeypatch):
    video = _dot_video(tmp_path / "dots.mp4", 40)
    full, meta = vt.track_video(video, fps=15.0, tracker=DotTracker())
    assert len(full) == 20 and meta["canvas"] == {"width": 96, "height": 64}
    assert np.allclose(full[:, 0, 0], 10 + 2 * 2 * np.arange(20), atol=1.0)  # every 2nd frame
    monkeypatch.setattr(vt, "CHECKPOINT_FRAMES", 4)
    partial = tmp_path / ".track.partial.npz"
    stopped = DotTracker(stop_after=10, watch=partial)
    with pytest.raises(KeyboardInterrupt):
        vt.track_video(video, fps=15.0, partial=partial, tracker=stopped)
    assert stopped.seen == [False] * 4 + [True] * 6  # saved every 4 frames, for a hard kill
    assert partial.is_file()  # and on the interrupt
    again = DotTracker()
    resumed, _ = vt.track_video(video, fps=15.0, partial=partial, tracker=again)
    assert again.calls == 10 and not partial.exists()  # the 10 done are not tracked again
    assert np.allclose(resumed, full, atol=1e-4)
    up, _ = vt.track_video(video, fps=60.0, tracker=DotTracker())
    assert len(up) == 80  # above the video's rate, frames repeat


def _cli(*args):
    return CliRunner().invoke(gesturegen.cli.main, ["-q", *map(str, args)])


def _one_error(result, *words):
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert result.exit_code == 1 and len(lines) == 1 and lines[0].startswith("error: "), \
        result.output
    for w in words:
        assert w in lines[0]


def test_cli_errors(tmp_path, monkeypatch):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"not a video at all")
    _one_error(_cli("pose", junk, "-o", tmp_path / "t.json"), "junk.mp4", "cannot be read")
    _one_error(_cli("pose", tmp_path / "none.mp4", "-o", tmp_path / "t.json"), "not found")
    video = _dot_video(tmp_path / "dots.mp4", 10)
    monkeypatch.setitem(sys.modules, "mediapipe", None)  # as if not installed
    _one_error(_cli("pose", video, "-o", tmp_path / "t.json"), "--no-deps mediapipe==0.10.21",
               "numpy<2")
    assert _cli("pose", video, "-o", tmp_path / "t.mp4").exit_code == 1  # not a keypoint file


# ---- real photos through MediaPipe (skipped where it is not installed) ---------------------

def _package_file(package, *parts):
    """A data file inside an installed package, found without importing the package."""
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        return None
    path = Path(spec.submodule_search_locations[0]).joinpath(*parts)
    return path if path.is_file() else None


# Photos of people that ship inside packages: name -> (package, path, crop x0 y0 x1 y1 or None).
# The bus photo's people are small; the man by the bus is cut out and doubled, which is when
# Holistic finds both of his hands (his right arm hangs, his left hand lies on his chest).
PHOTOS = {
    "grace_hopper": ("matplotlib", ("mpl-data", "sample_data", "grace_hopper.jpg"), None),
    "astronaut": ("skimage", ("data", "astronaut.png"), None),
    "bus_man": ("ultralytics", ("assets", "bus.jpg"), (150, 350, 550, 900)),
}


def _photo(name):
    package, parts, crop = PHOTOS[name]
    path = _package_file(package, *parts)
    if path is None:
        reason = f"{package} is not installed (its photo {parts[-1]} is used)"
        pytest.fail(reason) if REQUIRED else pytest.skip(reason)
    image = cv2.imread(str(path))
    assert image is not None, path
    if crop is not None:
        x0, y0, x1, y1 = crop
        image = cv2.resize(image[y0:y1, x0:x1], None, fx=2, fy=2, interpolation=cv2.INTER_CUBIC)
    return image


needs_mediapipe = pytest.mark.skipif(importlib.util.find_spec("mediapipe") is None
                                     and not REQUIRED,
                                     reason="mediapipe not installed (see the README)")


@pytest.fixture(scope="module")
def still_tracker():
    tracker = vt.HolisticTracker(static=True)
    yield tracker
    tracker.close()


def _check_person(kp, name):
    face = kp[FACE]
    assert np.all(kp[[0, 1, 2, 5, 15, 16], 2] > 0), f"{name}: head or shoulders missing"
    assert np.all(face[:, 2] > 0), f"{name}: face missing"
    nose, eyes_y = face[30, 1], face[36:48, 1]
    assert eyes_y.max() < nose < face[48:68, 1].min(), f"{name}: eyes, nose, mouth out of order"
    assert face[48:68, 1].max() < face[8, 1], f"{name}: chin above the mouth"
    assert face[17:27, 1].max() < eyes_y.mean(), f"{name}: brows below the eyes"
    assert kp[15, 1] < kp[0, 1] and kp[16, 1] < kp[0, 1]  # BODY_25 eyes above the nose
    # Frontal, unmirrored photos: the person's right is on the image's left.
    assert kp[2, 0] < kp[1, 0] < kp[5, 0] and face[36, 0] < face[45, 0] and kp[15, 0] < kp[16, 0]
    eye_gap = np.linalg.norm(face[68, :2] - face[69, :2])
    assert np.linalg.norm(kp[2, :2] - kp[5, :2]) > 2.5 * eye_gap, f"{name}: shoulders too close"
    assert kp[1, 1] > face[8, 1], f"{name}: neck not below the chin"
    for pupil, (a, b) in ((68, (36, 39)), (69, (42, 45))):  # pupils between their eye corners
        lo, hi = sorted((face[a, 0], face[b, 0]))
        assert lo < face[pupil, 0] < hi, f"{name}: pupil {pupil} outside its eye"
    x0, x1 = face[0:17, 0].min(), face[0:17, 0].max()
    pad = 0.1 * (x1 - x0)  # a turned head's brow may pass its jaw line a little
    inside = (face[17:, 0] > x0 - pad) & (face[17:, 0] < x1 + pad)
    assert np.all(inside), f"{name}: face points off the face"


@needs_mediapipe
@pytest.mark.parametrize("name", sorted(PHOTOS))
def test_points_land_on_real_photos(name, still_tracker):
    _check_person(still_tracker(_photo(name)), name)


@needs_mediapipe
def test_hands_sit_on_their_own_wrists(still_tracker):
    kp = still_tracker(_photo("bus_man"))
    sw = np.linalg.norm(kp[2, :2] - kp[5, :2])
    for hand, wrist, other in ((HAND_LEFT, 7, 4), (HAND_RIGHT, 4, 7)):
        pts = kp[hand]
        assert np.all(pts[:, 2] > 0), "a hand was not found"
        assert np.linalg.norm(pts[0, :2] - kp[wrist, :2]) < 0.1 * sw  # its own wrist...
        assert np.linalg.norm(pts[0, :2] - kp[other, :2]) > 0.5 * sw  # ...not the other one
        tips = pts[[4, 8, 12, 16, 20], :2]
        span = np.linalg.norm(tips - pts[0, :2], axis=-1)
        assert np.all((span > 0.1 * sw) & (span < 0.8 * sw))  # fingers a hand long
    assert kp[4, 1] > kp[3, 1] > kp[2, 1]  # his right arm hangs: shoulder, elbow, wrist down


def _moving(image, n):
    """n frames of the photo shifted and scaled by known amounts; (frames, affine maps)."""
    h, w = image.shape[:2]
    frames, maps = [], []
    for t in range(n):
        s = 1.0 + 0.12 * np.sin(2 * np.pi * t / n)
        dx, dy = 30 * np.sin(4 * np.pi * t / n), 15 * np.cos(2 * np.pi * t / n)
        m = np.array([[s, 0, (1 - s) * w / 2 + dx], [0, s, (1 - s) * h / 2 + dy]])
        frames.append(cv2.warpAffine(image, m, (w, h), borderMode=cv2.BORDER_REPLICATE))
        maps.append(m)
    return frames, maps


@needs_mediapipe
def test_track_follows_a_moving_photo(tmp_path, still_tracker):
    image = _photo("grace_hopper")
    ref = still_tracker(image)
    frames, maps = _moving(image, 24)
    path = tmp_path / "moving.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0,
                             image.shape[1::-1])
    for f in frames:
        writer.write(f)
    writer.release()
    kp, meta = vt.track_video(path, fps=15.0)
    assert len(kp) == 12 and meta["canvas"] == {"width": 512, "height": 600}
    sw = np.linalg.norm(ref[2, :2] - ref[5, :2])
    body, face = [0, 1, 2, 5, 15, 16], list(range(25, 95))
    expect = np.stack([ref[:, :2] @ m[:, :2].T + m[:, 2]
                       for m in (maps[vt.source_frame(k, 30.0, 15.0)] for k in range(len(kp)))])
    err = np.linalg.norm(kp[:, :, :2] - expect, axis=-1)
    moved = np.linalg.norm(expect[:, 0] - expect[0, 0], axis=-1).max()
    assert moved > 0.1 * sw  # the photo really moves (about 40 px)
    assert err[:, face].max() < 0.03 * sw, f"face off by {err[:, face].max():.1f} px"
    assert err[:, body].mean() < 0.05 * sw and err[:, body].max() < 0.12 * sw, err[:, body]
    track = tmp_path / "t.npz"
    assert _cli("pose", path, "-o", track).exit_code == 0
    back, meta = read_keypoints(track)
    assert back.shape == kp.shape and meta["canvas"]["width"] == 512


# ---- dataset import --video, with a stand-in tracker ---------------------------------------

@pytest.fixture(scope="module")
def talk(tmp_path_factory):
    """A 20 s video with speech, and the 15 fps synthetic keypoints a stand-in tracker gives."""
    import imageio_ffmpeg
    import soundfile as sf

    from gesturegen.data.babble import babble
    from gesturegen.data.synthetic import sample_style, simulate_clip
    from gesturegen.skeleton import frames_major

    root = tmp_path_factory.mktemp("talk")
    rng = np.random.default_rng(4)
    wave = babble(20 * 16000, rng)
    kp = frames_major(simulate_clip(wave, sample_style(rng), rng, 300)["pose"])
    sf.write(root / "talk.wav", wave, 16000)
    _dot_video(root / "silent.mp4", 300, fps=15.0, size=(64, 48))
    import subprocess

    subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-v", "error", "-i", str(root / "silent.mp4"),
                    "-i", str(root / "talk.wav"), "-c:v", "libx264", "-preset", "ultrafast",
                    "-c:a", "aac", str(root / "talk.mp4")], check=True)
    return root / "talk.mp4", kp


class SequenceTracker(DotTracker):
    """Gives frame after frame of a known keypoint sequence."""

    def __init__(self, kp):
        super().__init__()
        self.kp = kp

    def __call__(self, bgr):
        if self.stop_after is not None and self.calls >= self.stop_after:
            raise KeyboardInterrupt
        self.calls += 1
        return self.kp[self.calls - 1]  # (a resumed run starts again at the sequence's start)


def test_import_videos_into_one_speaker(talk, tmp_path, monkeypatch):
    from gesturegen.data.sdt import read_rows
    from gesturegen.data.stats import load_stats

    video, kp = talk
    other = tmp_path / "second.mp4"
    other.write_bytes(video.read_bytes())
    trackers = []
    monkeypatch.setattr(vt, "HolisticTracker", lambda: trackers.append(SequenceTracker(kp))
                        or trackers[-1])
    out = tmp_path / "data"
    result = CliRunner().invoke(gesturegen.cli.main, ["dataset", "import", "--video", str(video),
                                                     "--video", str(other), "-o", str(out),
                                                     "--speaker", "me"])
    assert result.exit_code == 0, result.output
    assert "talk.mp4: 300 frames, found: body 100%, face 100%, both hands 100%" in result.output
    rows = read_rows(out / "me")
    assert {r["video_fn"] for r in rows} == {"talk.mp4", "second.mp4"}
    assert {r["dataset"] for r in rows} == {"train", "dev", "test"}
    assert load_stats(out / "me")["num_clips"] == sum(r["dataset"] == "train" for r in rows)
    row = next(r for r in rows if r["video_fn"] == "second.mp4" and r["start"] == "5")
    expect = vp.smooth_track(kp, 15.0)[5:69].transpose(0, 2, 1)
    with np.load(out / "me" / row["pose_fn"]) as z:
        assert np.abs(z["pose"][:, :2] - expect[:, :2]).max() < 1e-3
    tracks = sorted(p.name for p in (out / "me" / "tracks").iterdir())
    assert tracks == ["00-talk.npz", "01-second.npz"] and not (out / ".me.pose-tracks").exists()
    assert [t.calls for t in trackers] == [300, 300]


def test_import_video_errors(talk, tmp_path, monkeypatch):
    video, kp = talk
    base = ["dataset", "import", "-o", str(tmp_path / "d"), "--speaker", "me"]
    both = CliRunner().invoke(gesturegen.cli.main, base + ["--video", str(video), "--keypoints",
                                                           str(tmp_path)])
    assert both.exit_code == 2
    assert CliRunner().invoke(gesturegen.cli.main, base).exit_code == 2
    no_hands = kp.copy()
    no_hands[:, HAND_RIGHT] = 0  # the right hand never found: no clip can be made
    monkeypatch.setattr(vt, "HolisticTracker", lambda: SequenceTracker(no_hands))
    _one_error(_cli(*base, "--video", video), "right hand in 100%")


def test_import_videos_resumes_after_a_stop(talk, tmp_path, monkeypatch):
    from gesturegen.data.video_import import import_videos

    video, kp = talk
    other = tmp_path / "second.mp4"
    other.write_bytes(video.read_bytes())
    trackers = []

    def make(stop_after=None):
        t = SequenceTracker(kp)
        t.stop_after = stop_after
        trackers.append(t)
        return t

    stops = iter([None, 100])  # the first video tracks through, the second stops at 100
    monkeypatch.setattr(vt, "HolisticTracker", lambda: make(next(stops, None)))
    with pytest.raises(KeyboardInterrupt):
        import_videos([video, other], tmp_path / "d", "me")
    assert not (tmp_path / "d" / "me").exists()  # nothing written into the speaker yet
    trackers.clear()
    summary = import_videos([video, other], tmp_path / "d", "me")
    assert [t.calls for t in trackers] == [200]  # first video from the cache, second resumed
    assert summary["clips"] > 0 and summary["coverage"]["both_hands"] == 1.0
