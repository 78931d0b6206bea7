"""Tests for gesturegen.writers: round trips, atomic writes, real OpenPose folders, bad input."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from gesturegen import writers
from gesturegen.writers import atomic_dir, atomic_path, read_keypoints, write_keypoints

FIXTURE = Path(__file__).parent / "fixtures" / "openpose_real"
META = {"fps": 15.0, "canvas": {"width": 1280, "height": 720},
        "audio": {"file": "speech.wav", "duration": 0.4, "sample_rate": 16000},
        "model": {"name": "tiny", "sha256": "ab" * 32},
        "template": {"mode": "sample", "seed": 3, "vector": np.arange(32, dtype=np.float32) / 7}}


def _kp(frames=6, seed=0):
    rng = np.random.default_rng(seed)
    kp = np.empty((frames, 137, 3), np.float32)
    kp[..., 0] = rng.uniform(0, 1280, (frames, 137))
    kp[..., 1] = rng.uniform(0, 720, (frames, 137))
    kp[..., 2] = rng.uniform(0, 1, (frames, 137))
    kp[:, 8:15] = 0  # legs never produced: x = y = c = 0
    return kp


def _listing(folder):
    return sorted(os.listdir(folder))


def test_output_format():
    assert writers.output_format("a/b.json") == "json"
    assert writers.output_format("b.NPZ") == "npz"
    assert writers.output_format("out/speech") == "openpose"
    for bad in ("x.mp4", "x.csv"):
        with pytest.raises(ValueError, match=bad):
            writers.output_format(bad)


def test_json_round_trip_and_layout(tmp_path):
    kp = _kp()
    path = tmp_path / "speech.json"
    assert write_keypoints(path, kp, META) == "json"
    doc = json.loads(path.read_text())
    assert list(doc)[:5] == ["format", "version", "layout", "fps", "num_frames"]
    assert doc["format"] == "gesturegen-keypoints" and doc["layout"] == "openpose-137"
    assert doc["num_frames"] == 6 and len(doc["frames"][0]) == 137
    back, meta = read_keypoints(path)
    assert back.dtype == np.float32 and back.shape == kp.shape
    np.testing.assert_allclose(back[..., :2], kp[..., :2], atol=0.005 + 1e-4)
    np.testing.assert_allclose(back[..., 2], kp[..., 2], atol=0.0005 + 1e-6)
    assert meta["canvas"] == META["canvas"] and meta["model"] == META["model"]
    np.testing.assert_allclose(meta["template"]["vector"], META["template"]["vector"], rtol=1e-6)
    # meta read back can be passed straight to the writer again
    write_keypoints(tmp_path / "again.json", back, meta)
    assert read_keypoints(tmp_path / "again.json")[1] == meta
    assert _listing(tmp_path) == ["again.json", "speech.json"]


def test_json_numbers_are_the_rounded_values_exactly(tmp_path):
    """Each number in the file parses to the very float64 json.dumps of the rounded values
    would give: negative, large (off-canvas) and tiny values, -0.0 written as 0."""
    kp = np.zeros((3, 137, 3), np.float32)
    rng = np.random.default_rng(3)
    kp[..., :2] = rng.uniform(-2000, 2000, (3, 137, 2))
    kp[0, :4, :2] = [[1e7 + 0.125, -4e6], [-0.004, 0.004], [0.005, 612.5], [-0.0, 1280]]
    kp[..., 2] = rng.uniform(0, 1, (3, 137))
    kp[1, :3, 2] = [0, 1, 0.0004]
    write_keypoints(tmp_path / "a.json", kp, META)
    frames = json.loads((tmp_path / "a.json").read_text())["frames"]
    expect = json.loads(json.dumps(writers._rounded(kp).tolist()))
    assert np.array(frames, dtype=np.float64).tolist() == expect


def test_json_rounding_keeps_files_small(tmp_path):
    write_keypoints(tmp_path / "a.json", _kp(frames=15), META)
    text = (tmp_path / "a.json").read_text()
    assert "-0.0" not in text
    # about 137 * 3 numbers of <= 7 characters a frame
    assert len(text) < 15 * 137 * 3 * 8 + 2000


def test_npz_round_trip_exact(tmp_path):
    kp = _kp()
    path = tmp_path / "speech.npz"
    write_keypoints(path, kp, META)
    with np.load(path, allow_pickle=False) as z:
        assert z["pose"].shape == (6, 3, 137) and z["pose"].dtype == np.float32
        assert float(z["fps"]) == 15.0 and z["template"].shape == (32,)
    back, meta = read_keypoints(path)
    np.testing.assert_array_equal(back, kp)
    assert meta["fps"] == 15.0 and meta["audio"] == META["audio"]
    assert _listing(tmp_path) == ["speech.npz"]


def test_npz_sdt_pack_style(tmp_path):
    """An SDT data-pack clip (pose + audio, nothing else) reads with default meta."""
    kp = _kp(frames=64)
    np.savez(tmp_path / "clip.npz", pose=kp.transpose(0, 2, 1), audio=np.zeros(68267, np.float32))
    back, meta = read_keypoints(tmp_path / "clip.npz")
    np.testing.assert_array_equal(back, kp)
    assert meta == {"fps": 15.0}


def test_openpose_round_trip_and_keys(tmp_path):
    kp = _kp(frames=3)
    out = tmp_path / "speech"
    assert write_keypoints(out, kp, META) == "openpose"
    names = _listing(out)
    assert names == [f"speech_{i:012d}_keypoints.json" for i in range(3)]
    doc = json.loads((out / names[1]).read_text())
    assert doc["version"] == 1.3 and len(doc["people"]) == 1
    person = doc["people"][0]
    assert list(person) == ["person_id", "pose_keypoints_2d", "face_keypoints_2d",
                            "hand_left_keypoints_2d", "hand_right_keypoints_2d",
                            "pose_keypoints_3d", "face_keypoints_3d", "hand_left_keypoints_3d",
                            "hand_right_keypoints_3d"]
    assert person["person_id"] == [-1]
    assert [len(person[k]) for k in list(person)[1:5]] == [75, 210, 63, 63]
    assert all(person[k] == [] for k in list(person)[5:])
    assert person["pose_keypoints_2d"][:3] == [round(float(v), d) for v, d in
                                               zip(kp[1, 0], (2, 2, 3))]
    back, meta = read_keypoints(out)
    np.testing.assert_allclose(back, kp, atol=0.005 + 1e-4)
    assert meta["fps"] == 15.0
    assert _listing(tmp_path) == ["speech"]


def test_openpose_overwrite_replaces_old_frames(tmp_path):
    out = tmp_path / "speech"
    write_keypoints(out, _kp(frames=5), META)
    write_keypoints(out, _kp(frames=2, seed=1), META)
    assert len(_listing(out)) == 2 and _listing(tmp_path) == ["speech"]
    np.testing.assert_allclose(read_keypoints(out)[0], _kp(frames=2, seed=1), atol=0.006)


def test_openpose_refuses_to_replace_foreign_folder(tmp_path):
    out = tmp_path / "mydata"
    out.mkdir()
    (out / "thesis.tex").write_text("precious")
    with pytest.raises(ValueError, match="mydata"):
        write_keypoints(out, _kp(), META)
    assert _listing(out) == ["thesis.tex"] and _listing(tmp_path) == ["mydata"]


def test_read_real_openpose_fixture():
    kp, meta = read_keypoints(FIXTURE)
    assert kp.shape == (4, 137, 3) and kp.dtype == np.float32 and meta["fps"] == 15.0
    k = np.arange(137)
    for frame in (0, 2):  # frame 2 has two people: the first is read
        np.testing.assert_allclose(kp[frame, :, 0], 100 + 3 * k + frame, atol=1e-3)
        np.testing.assert_allclose(kp[frame, :, 1], 200 + 2 * k + 0.5 * frame, atol=1e-3)
        np.testing.assert_allclose(kp[frame, :, 2], 0.5 + (k % 5) / 10, atol=1e-6)
    assert not kp[1].any()  # people: [] -> all zeros
    # frame 3: body only (face and hand arrays missing, extra keys present)
    np.testing.assert_allclose(kp[3, :25, 0], 100 + 3 * k[:25] + 3, atol=1e-3)
    assert not kp[3, 25:].any()


def test_read_single_openpose_frame_file():
    kp, _ = read_keypoints(FIXTURE / "interview_000000000000_keypoints.json")
    assert kp.shape == (1, 137, 3) and kp[0, 5, 0] == pytest.approx(115.0)


def test_openpose_frames_sorted_by_number(tmp_path):
    person = {"pose_keypoints_2d": [0.0] * 75}
    for frame in (10, 2, 1):
        person["pose_keypoints_2d"][0] = float(frame)
        (tmp_path / f"v_{frame}_keypoints.json").write_text(json.dumps({"people": [person]}))
    (tmp_path / "notes.txt").write_text("ignored")
    kp, _ = read_keypoints(tmp_path)
    assert kp[:, 0, 0].tolist() == [1.0, 2.0, 10.0]


# ---- atomicity ----------------------------------------------------------------------------

def test_atomic_path_keeps_extension_and_replaces(tmp_path):
    target = tmp_path / "sub" / "out.json"  # missing parent folder is created
    with atomic_path(target) as tmp:
        assert tmp.endswith(".json") and Path(tmp).parent == target.parent
        assert not target.exists()
        Path(tmp).write_text("new")
    assert target.read_text() == "new" and _listing(target.parent) == ["out.json"]


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_atomic_path_failure_leaves_old_file_and_no_temp(tmp_path, exc):
    target = tmp_path / "out.npz"
    target.write_text("old")
    with pytest.raises(exc):
        with atomic_path(target) as tmp:
            Path(tmp).write_text("half")
            raise exc("stopped mid-way")
    assert target.read_text() == "old" and _listing(tmp_path) == ["out.npz"]


def test_failed_writer_leaves_no_file(tmp_path, monkeypatch):
    """A writer that dies mid-way (here formatting the third frame) leaves nothing behind."""
    calls = {"n": 0}

    class Flaky(str):
        def __mod__(self, values):
            calls["n"] += 1
            if calls["n"] == 3:
                raise KeyboardInterrupt
            return str.__mod__(self, values)

    seen = []
    real_replace = os.replace
    real_format = writers._frame_format
    monkeypatch.setattr(writers, "_frame_format", lambda n: Flaky(real_format(n)))
    monkeypatch.setattr(writers.os, "replace", lambda a, b: seen.append(a) or real_replace(a, b))
    with pytest.raises(KeyboardInterrupt):
        write_keypoints(tmp_path / "a.json", _kp(), META)
    assert calls["n"] == 3 and seen == []  # died after writing 2 frames, before the rename
    assert _listing(tmp_path) == []


def test_failed_npz_overwrite_keeps_old(tmp_path, monkeypatch):
    path = tmp_path / "a.npz"
    write_keypoints(path, _kp(seed=1), META)
    before = path.read_bytes()

    def boom(fh, **arrays):
        fh.write(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(writers.np, "savez_compressed", boom)
    with pytest.raises(OSError):
        write_keypoints(path, _kp(seed=2), META)
    assert path.read_bytes() == before and _listing(tmp_path) == ["a.npz"]


def test_atomic_dir_failure_keeps_old_folder(tmp_path):
    out = tmp_path / "speech"
    write_keypoints(out, _kp(frames=2), META)
    before = _listing(out)
    with pytest.raises(KeyboardInterrupt):
        with atomic_dir(out) as tmp:
            (Path(tmp) / "speech_000000000000_keypoints.json").write_text("{}")
            raise KeyboardInterrupt
    assert _listing(out) == before and _listing(tmp_path) == ["speech"]


# ---- bad input ----------------------------------------------------------------------------

def test_write_rejects_bad_keypoints(tmp_path):
    for bad in (np.zeros((4, 121, 3)), np.zeros((0, 137, 3)), np.zeros((137, 3)),
                np.full((2, 137, 3), np.nan)):
        with pytest.raises(ValueError, match="x.json"):
            write_keypoints(tmp_path / "x.json", bad, META)
    with pytest.raises(ValueError, match="mp4"):
        write_keypoints(tmp_path / "x.mp4", _kp(), META)
    assert _listing(tmp_path) == []


def _bad_json_files(tmp):
    good = json.loads(json.dumps({"format": "gesturegen-keypoints", "version": 1,
                                  "layout": "openpose-137", "fps": 15.0, "num_frames": 1,
                                  "frames": np.zeros((1, 137, 3)).tolist()}))
    cases = {
        "garbage.json": "{not json",
        "list.json": "[1, 2]",
        "other.json": json.dumps({"format": "something-else"}),
        "noframes.json": json.dumps({**good, "frames": None}),
        "short.json": json.dumps({**good, "frames": np.zeros((1, 121, 3)).tolist()}),
        "ragged.json": json.dumps({**good, "frames": [[[1, 2, 3]] * 137, [[1, 2]] * 137]}),
        "count.json": json.dumps({**good, "num_frames": 5}),
        "future.json": json.dumps({**good, "version": 99}),
        "layout.json": json.dumps({**good, "layout": "coco-18"}),
        "nan.json": json.dumps(good).replace("0.0", "NaN", 1),
        "coco_keypoints.json": json.dumps({"people": [{"pose_keypoints_2d": [0.0] * 54}]}),
        "nopose_keypoints.json": json.dumps({"people": [{"face_keypoints_2d": [0.0] * 210}]}),
        "hand_keypoints.json": json.dumps({"people": [{"pose_keypoints_2d": [0.0] * 75,
                                                       "hand_left_keypoints_2d": [0.0] * 60}]}),
        "text_keypoints.json": json.dumps({"people": [{"pose_keypoints_2d": ["a"] * 75}]}),
        "bad.npz": "not a zip at all",
        "keypoints.csv": "1,2,3",
    }
    for name, text in cases.items():
        (tmp / name).write_text(text)
    np.savez(tmp / "nopose.npz", audio=np.zeros(10))
    np.savez(tmp / "shape.npz", pose=np.zeros((4, 137, 3), np.float32))
    (tmp / "trunc.npz").write_bytes((tmp / "shape.npz").read_bytes()[:100])
    return list(cases) + ["nopose.npz", "shape.npz", "trunc.npz", "missing.json"]


def test_read_bad_files_name_the_file(tmp_path):
    for name in _bad_json_files(tmp_path):
        with pytest.raises(ValueError, match=name.replace(".", r"\.")):
            read_keypoints(tmp_path / name)


def test_read_empty_or_broken_folder(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="empty"):
        read_keypoints(empty)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "b_000000000000_keypoints.json").write_text('{"version": 1.3}')
    with pytest.raises(ValueError, match="b_000000000000_keypoints.json"):
        read_keypoints(broken)


def test_the_cli_format_choices_are_the_registry_formats():
    from gesturegen.cli.options import FORMATS
    from gesturegen.formats import FORMAT_SUFFIX

    assert sorted(FORMATS) == sorted(FORMAT_SUFFIX)
