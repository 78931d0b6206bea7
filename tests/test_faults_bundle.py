"""Fault injection on bundles, inputs and outputs: lying model.json, damaged files, hostile
audio and keypoint files, seams, memory, and one clear error line for each."""

import errno
import json
import shutil
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from gesturegen import registry, runtime, writers
from gesturegen.cli import main
from gesturegen.runtime import load_model, plan_windows
from gesturegen.writers import read_keypoints, write_keypoints

TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"
DEFAULT = Path(registry.MODELS_DIR) / "default"


def _bundle(tmp_path, edit=None, name="b"):
    """A copy of the tiny bundle with model.json changed by edit(dict)."""
    folder = tmp_path / name
    shutil.copytree(TINY, folder)
    if edit is not None:
        cfg = json.loads((folder / "model.json").read_text())
        edit(cfg)
        (folder / "model.json").write_text(json.dumps(cfg))
    return folder


def _wav(path, seconds=1.0, sr=16000, amp=0.1, subtype=None):
    wave = (np.random.default_rng(0).standard_normal(int(seconds * sr)) * amp)
    sf.write(path, wave.astype(np.float32), sr, subtype=subtype)
    return path


def _synth(tmp_path, *args):
    audio = tmp_path / "in.wav"
    if not audio.exists():
        _wav(audio)
    return CliRunner().invoke(main, ["synth", str(audio), "-o", str(tmp_path / "o.json"),
                                     *map(str, args)])


def _synth_file(tmp_path, audio):
    return CliRunner().invoke(main, ["synth", str(audio), "-o", str(tmp_path / "o.json"),
                                     "--model", str(TINY)])


def _one_error_line(res, *needles):
    assert res.exit_code == 1, (res.output, res.exception)
    assert isinstance(res.exception, SystemExit), res.exception  # no traceback
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), res.output
    for needle in needles:
        assert needle in lines[0], lines[0]


def _set(path, value):
    def edit(cfg):
        node = cfg
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value
    return edit


# -- 5 and 6: every model.json field is checked against what the runtime honours -------------

LYING_FIELDS = [
    (("window", "seconds"), 0.01, "window seconds"),
    (("window", "seconds"), -30.0, "window seconds"),
    (("window", "seconds"), float("inf"), "window seconds"),
    (("window", "min_frames"), 0, "min_frames"),
    (("window", "min_frames"), -5, "min_frames"),
    (("window", "min_frames"), 10 ** 7, "min_frames"),
    (("sample_rate",), 8000, "sample_rate"),
    (("sample_rate",), 0, "sample_rate"),
    (("sample_rate",), 10 ** 12, "sample_rate"),
    (("fps",), 0, "fps"),
    (("fps",), -15, "fps"),
    (("fps",), 1e9, "fps"),
    (("mel", "n_mels"), 64, "mel.n_mels"),
    (("mel", "n_fft"), 1024, "mel.n_fft"),
    (("stats", "scale_factor"), 1e30, "scale_factor"),
    (("canvas", "width"), 10 ** 6, "canvas width"),
    (("template", "kind"), "none", "takes"),
    (("template", "dim"), 5, "(N, 5)"),
]


@pytest.mark.parametrize("path, value, needle", LYING_FIELDS,
                         ids=[f"{'.'.join(p)}={v}" for p, v, _ in LYING_FIELDS])
def test_lying_config_is_one_error_line(tmp_path, path, value, needle):
    folder = _bundle(tmp_path, _set(path, value))
    _one_error_line(_synth(tmp_path, "--model", folder), needle)


def test_huge_std_is_refused(tmp_path):
    def edit(cfg):
        cfg["stats"]["std"][0] = 1e30
    _one_error_line(_synth(tmp_path, "--model", _bundle(tmp_path, edit)), "std")


def test_bit_flipped_file_is_named(tmp_path):
    folder = _bundle(tmp_path)
    data = bytearray((folder / "generator.onnx").read_bytes())
    data[len(data) // 2] ^= 0x01
    (folder / "generator.onnx").write_bytes(bytes(data))
    _one_error_line(_synth(tmp_path, "--model", folder), "generator.onnx", "sha256")


def test_bundles_carry_hashes_and_old_ones_still_load(tmp_path):
    for bundle in (TINY, DEFAULT):
        files = json.loads((bundle / "model.json").read_text())["files"]
        assert set(files) >= {"generator.onnx", "templates.npy"}
    old = _bundle(tmp_path, lambda cfg: cfg.pop("files"))
    kp, _ = load_model(old).synthesize(np.zeros(20000, np.float32) + 0.01, seed=0)
    assert kp.shape == (18, 137, 3)


@pytest.mark.parametrize("content, needle", [
    (b"", "templates.npy"),  # printed only "Aborted!"
    (None, "templates.npy"),  # an NPZ under the .npy name
    ("pickle", "templates.npy"),
])
def test_broken_templates_file_is_one_error_line(tmp_path, content, needle):
    folder = _bundle(tmp_path, lambda cfg: cfg.pop("files"))
    path = folder / "templates.npy"
    if content is None:
        with open(path, "wb") as fh:
            np.savez(fh, t=np.zeros((20, 8), np.float32))
    elif content == "pickle":
        np.save(path, np.array([{"x": 1}] * 3, dtype=object), allow_pickle=True)
    else:
        path.write_bytes(content)
    _one_error_line(_synth(tmp_path, "--model", folder), needle)


# -- 6: sizes and lengths have upper bounds, with the limit in the message -------------------

def test_huge_canvas_is_refused_with_the_limit(tmp_path):
    res = _synth(tmp_path, "--model", TINY, "--size", "100000x100000")
    assert res.exit_code == 2 and "8192" in res.output, res.output


def test_one_hertz_wav_is_refused_before_decoding(tmp_path):
    path = tmp_path / "slow.wav"
    sf.write(path, np.zeros(500_000, np.int16), 1)  # 139 h at 1 Hz; 32 GB once resampled
    _one_error_line(_synth_file(tmp_path, path), "slow.wav", "limit of 4 h")


# -- 8: reading an hour of keypoints streams ------------------------------------------------

def test_reading_our_json_streams_frames(tmp_path):
    frames = 3000
    kp = np.random.default_rng(0).uniform(0, 700, (frames, 137, 3)).astype(np.float32)
    path = tmp_path / "k.json"
    write_keypoints(path, kp, {"fps": 15.0})
    tracemalloc.start()
    try:
        got, meta = read_keypoints(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert np.abs(got - kp).max() <= 0.005 + 1e-3 and meta["fps"] == 15.0
    assert peak < 2 * kp.nbytes, (peak, kp.nbytes)  # json.load peaks at about 10x
    # A hand-formatted file of the same content still reads (the whole-file path).
    doc = json.loads(path.read_text())
    (tmp_path / "pretty.json").write_text(json.dumps(doc, indent=2))
    again, _ = read_keypoints(tmp_path / "pretty.json")
    assert np.array_equal(again, got)


# -- 9: the cross-fade keeps motion speed ---------------------------------------------------

def test_crossfade_keeps_motion_speed(tmp_path):
    model = load_model(_bundle(tmp_path, _set(("window", "seconds"), 8.0)))
    wave = (np.random.default_rng(1).standard_normal(120 * 16000) * 0.1).astype(np.float32)
    kp, _ = model.synthesize(wave, seed=3)
    plan = plan_windows(len(kp), 120, 30, 3)
    speed = np.linalg.norm(np.diff(kp[:, [4, 7], :2], axis=0), axis=-1).mean(axis=1)
    in_fade = np.zeros(len(speed), bool)
    for (_, e0), (s1, _) in zip(plan, plan[1:]):
        in_fade[s1:e0 - 1] = True  # steps between two frames that are both faded
    ratio = speed[in_fade].mean() / speed[~in_fade].mean()
    assert 0.9 < ratio < 1.1, ratio  # a linear fade gives 0.70 here


# -- 10: smaller faults ---------------------------------------------------------------------

def test_truncated_wav_says_truncated(tmp_path):
    path = _wav(tmp_path / "cut.wav", seconds=2.0, subtype="PCM_16")
    path.write_bytes(path.read_bytes()[:44 + 1900])
    _one_error_line(_synth_file(tmp_path, path), "cut.wav", "file is truncated")


def test_huge_amplitude_blames_the_input(tmp_path):
    path = _wav(tmp_path / "loud.wav", amp=1e20, subtype="FLOAT")
    _one_error_line(_synth_file(tmp_path, path), "loud.wav", "normalise")


def test_odd_sample_rate_gives_floor_frames(tmp_path):
    path = tmp_path / "odd.wav"
    sf.write(path, (np.random.default_rng(0).standard_normal(85525) * 0.1).astype(np.float32),
             7919)
    kp, meta = load_model(TINY).synthesize(path, seed=0)
    assert len(kp) == 85525 * 15 // 7919 == 161


def test_mp4_into_a_folder_starting_with_dash(tmp_path, monkeypatch):
    from gesturegen.writers import write_output

    monkeypatch.chdir(tmp_path)
    kp = np.zeros((4, 137, 3), np.float32)
    kp[:, :, :2], kp[:, :, 2] = 32.0, 1.0
    meta = {"fps": 15.0, "canvas": {"width": 64, "height": 64}}
    write_output(Path("-out") / "x.mp4", kp, meta)
    assert (tmp_path / "-out" / "x.mp4").stat().st_size > 0


@pytest.mark.parametrize("text, needle", [
    ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
    (json.dumps({"format": "gesturegen-keypoints", "version": "1", "frames": [[[0, 0, 0]] * 137]}),
     "'version'"),
])
def test_hostile_keypoint_files_name_the_file(tmp_path, text, needle):
    path = tmp_path / "k.json"
    path.write_text(text)
    with pytest.raises(ValueError, match=needle) as info:
        read_keypoints(path)
    assert str(path) in str(info.value)


def test_disk_full_names_the_output(tmp_path, monkeypatch):
    real_open = open

    class Full:
        def __init__(self, fh):
            self.fh = fh

        def write(self, data):
            raise OSError(errno.ENOSPC, "No space left on device")

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

    monkeypatch.setattr(writers, "open", lambda *a, **k: Full(real_open(*a, **k)), raising=False)
    with pytest.raises(OSError, match="disk is full") as info:
        write_keypoints(tmp_path / "k.json", np.zeros((2, 137, 3), np.float32))
    assert "k.json" in str(info.value)
    assert list(tmp_path.iterdir()) == []  # the temp file went too


def test_all_zero_example_clip_is_refused(tmp_path):
    model = load_model(TINY)
    with pytest.raises(ValueError, match="no frame of this clip has a detected person"):
        model.synthesize(np.zeros(20000, np.float32) + 0.01,
                         template_from=np.zeros((64, 137, 3), np.float32))


@pytest.mark.parametrize("spec", ["3:0.7,", "3:0.7,,1:0.3", ",3:0.7"])
def test_template_mix_with_a_stray_comma_is_refused(spec):
    from gesturegen.templates import TemplateError, parse_mix

    with pytest.raises(TemplateError, match="empty item"):
        parse_mix(spec)
    assert parse_mix("3:0.7, 1:0.3") == [(3, 0.7), (1, 0.3)]


def test_no_np_load_in_the_package_may_unpickle():
    """Every np.load of a bundle file in the package passes allow_pickle=False."""
    import ast

    root = Path(__file__).parents[1] / "src" / "gesturegen"
    loose = []
    for path in root.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (isinstance(node, ast.Call) and getattr(node.func, "attr", None) == "load"
                    and getattr(node.func.value, "id", None) == "np"
                    and not any(k.arg == "allow_pickle" for k in node.keywords)):
                loose.append(f"{path.name}:{node.lineno}")
    assert not loose, loose


@pytest.mark.parametrize("depth", [100_000, 3_000])
def test_deeply_nested_speaker_stats_is_one_clear_error(tmp_path, depth):
    pytest.importorskip("torch")
    from gesturegen.train.import_sdt import parse_speakers_stat

    path = tmp_path / "speakers_stat.py"
    path.write_text("SPEAKERS_STAT_121 = " + "[" * depth + "]" * depth + "\n")
    with pytest.raises(ValueError, match="nested too deeply|not valid Python") as info:
        parse_speakers_stat(path)
    assert str(path) in str(info.value)
