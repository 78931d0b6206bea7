"""Runtime synthesize on the tiny bundle: frame counts, template modes, determinism, CLI."""

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

from gesturegen import skeleton
from gesturegen.cli import main
from gesturegen.runtime import load_model
from gesturegen.skeleton import keypoints_to_model_space, model_space_to_keypoints
from gesturegen.templates import TemplateError, sample

TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"
SR = 16000


def _wave(n, seed=0):
    rng = np.random.default_rng(seed)
    t = np.arange(n) / SR
    return (rng.standard_normal(n) * 0.1 * (1 + np.sin(2 * np.pi * 3 * t))).astype(np.float32)


@pytest.fixture(scope="module")
def model():
    return load_model(TINY)


@pytest.mark.parametrize("n", [1067, 1599, 16000, 16001, 68267, 100037])
def test_frame_count_is_floor_n_fps_over_sr(model, n):
    kp, meta = model.synthesize(_wave(n), seed=1)
    assert kp.shape == (n * 15 // SR, 137, 3) and kp.dtype == np.float32
    assert np.all(np.isfinite(kp))
    assert meta["fps"] == 15.0 and meta["canvas"] == {"width": 1280, "height": 720}


def test_keypoint_layout_invariants(model):
    kp, _ = model.synthesize(_wave(40000), seed=2)
    produced = skeleton.PRODUCED_137
    assert np.all(kp[:, produced, 2] == 1) and np.all(kp[:, ~produced] == 0)
    assert np.allclose(kp[:, skeleton.NECK, :2], model.config.anchor)


def test_seed_modes(model):
    w = _wave(30000)
    a, ma = model.synthesize(w)
    b, mb = model.synthesize(w, seed=0)
    c, mc = model.synthesize(w, seed=5)
    draw = [round(float(v), 6) for v in sample(0, 8)]
    assert np.array_equal(a, b) and ma["template"] == mb["template"] == {
        "mode": "sample", "seed": 0, "sampling": "normal", "vector": draw}
    assert mc["template"]["seed"] == 5 and mc["template"]["vector"] != draw
    assert not np.array_equal(a, c)


def test_index_and_mix(model):
    w = _wave(30000)
    rows = model.templates
    _, m3 = model.synthesize(w, template_index=3)
    assert np.allclose(m3["template"]["vector"], rows[3], atol=1e-6)
    _, mix = model.synthesize(w, template_mix="3:1,17:3")
    assert np.allclose(mix["template"]["vector"], 0.25 * rows[3] + 0.75 * rows[17], atol=1e-5)
    same, _ = model.synthesize(w, template=0.25 * rows[3] + 0.75 * rows[17])
    via_mix, _ = model.synthesize(w, template_mix=[(3, 0.5), (17, 1.5)])
    assert np.allclose(same, via_mix, atol=1e-3)
    for bad in ("3:0.5,foo", "", "3:-1,4:2"):
        with pytest.raises(TemplateError):
            model.synthesize(w, template_mix=bad)
    with pytest.raises(TemplateError, match=r"valid indices are 0\.\.19"):
        model.synthesize(w, template_index=20)
    with pytest.raises(TemplateError, match="at most one"):
        model.synthesize(w, seed=1, template_index=2)
    with pytest.raises(TemplateError, match="8 values"):
        model.synthesize(w, template=np.zeros(5))


def test_template_from_example(model, tmp_path):
    from gesturegen.writers import write_keypoints

    kp, meta = model.synthesize(_wave(16000 * 6), template_index=4)
    vec, tmeta = model.resolve_template(template_from=kp)
    assert vec.shape == (8,) and np.all(np.isfinite(vec)) and tmeta["mode"] == "example"
    path = tmp_path / "clip.json"
    write_keypoints(path, kp, meta)
    out, m2 = model.synthesize(_wave(20000), template_from=path)
    assert m2["template"]["example"] == "clip.json" and np.allclose(
        m2["template"]["vector"], vec, atol=1e-2)  # JSON keeps 0.01 px
    # Model space -> pixels -> model space is the identity for poses whose shoulders sit at
    # the mean (the way back rescales by the shoulder width, which these keep).
    poses = np.clip(np.random.default_rng(4).standard_normal((30, 2, 121)), -3, 3)
    poses[:, :, [1, 4]] = 0.0  # 121 indices of the two shoulders
    pixels = model_space_to_keypoints(poses.astype(np.float32), model.config)
    back = keypoints_to_model_space(pixels, model.config)
    np.testing.assert_allclose(back, poses, atol=1e-3)
    with pytest.raises(ValueError, match="at least 64 frames"):
        model.synthesize(_wave(20000), template_from=kp[:40])


def test_template_from_needs_an_encoder(tmp_path):
    bundle = tmp_path / "bp"
    shutil.copytree(TINY, bundle)
    for f in ("template_encoder.onnx", "template_decoder.onnx"):
        (bundle / f).unlink()
    cfg = json.loads((bundle / "model.json").read_text())
    cfg["template"]["kind"] = "bp"
    (bundle / "model.json").write_text(json.dumps(cfg))
    m = load_model(bundle)
    kp, _ = m.synthesize(_wave(16000 * 5))
    with pytest.raises(TemplateError, match="needs a VAE model"):
        m.synthesize(_wave(16000), template_from=kp)


@pytest.mark.parametrize("wave, message", [
    (np.full(20000, np.nan, np.float32), "NaN"),
    (np.zeros((2, 20000), np.float32), "mono"),
    (np.zeros(500, np.float32), "shorter than one pose frame"),
])
def test_bad_waves(model, wave, message):
    with pytest.raises(ValueError, match=message):
        model.synthesize(wave)


def test_other_canvas_scales_and_centres(model):
    w = _wave(30000)
    a, _ = model.synthesize(w, seed=1)
    b, mb = model.synthesize(w, seed=1, size=(640, 360))
    assert mb["canvas"] == {"width": 640, "height": 360}
    produced = skeleton.PRODUCED_137
    assert np.allclose(b[:, produced, :2], a[:, produced, :2] / 2, atol=1e-3)


def _write_wav(path, n, seed=0, sr=SR):
    sf.write(path, _wave(n, seed), sr)
    return path


def test_cli_synth_outputs_are_byte_identical(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _write_wav(tmp_path / "talk.wav", 50000)
    r = CliRunner()
    res = r.invoke(main, ["synth", "talk.wav", "--model", str(TINY)])
    assert res.exit_code == 0, res.output
    first = (tmp_path / "talk.json").read_bytes()
    doc = json.loads(first)
    assert doc["num_frames"] == 50000 * 15 // SR and doc["template"]["seed"] == 0
    assert doc["audio"]["file"] == "talk.wav" and len(doc["model"]["sha256"]) == 64
    os.remove(tmp_path / "talk.json")
    assert r.invoke(main, ["synth", "talk.wav", "--model", str(TINY)]).exit_code == 0
    assert (tmp_path / "talk.json").read_bytes() == first
    res = r.invoke(main, ["synth", "talk.wav", "--model", str(TINY), "-o", "v.npz",
                          "--num-samples", "3", "--seed", "7"])
    assert res.exit_code == 0, res.output
    files = [tmp_path / f"v_{k}.npz" for k in range(3)]
    poses = [np.load(f)["pose"] for f in files]
    assert not np.array_equal(poses[0], poses[1])
    again = r.invoke(main, ["synth", "talk.wav", "--model", str(TINY), "-o", "w.npz",
                            "--seed", "8"])
    assert again.exit_code == 0
    assert np.array_equal(np.load(tmp_path / "w.npz")["pose"], poses[1])  # variant k = seed+k


@pytest.mark.parametrize("args, code, text", [
    (["--template", "50"], 2, "0..19"),
    (["--template", "1", "--seed", "2"], 2, "one template option"),
    (["--template", "1", "--num-samples", "2"], 2, "--num-samples"),
    (["--model", "nope"], 1, "known:"),
    (["--size", "641x360"], 2, "even"),
    (["-o", "out.xyz"], 2, "unknown output format"),  # checked before any work
])
def test_cli_synth_errors(tmp_path, monkeypatch, args, code, text):
    monkeypatch.chdir(tmp_path)
    _write_wav(tmp_path / "a.wav", 20000)
    argv = ["synth", "a.wav"] + (args if "--model" in args else ["--model", str(TINY)] + args)
    res = CliRunner().invoke(main, argv)
    assert res.exit_code == code and text in res.output, res.output


def test_cli_missing_and_broken_audio(tmp_path):
    (tmp_path / "bad.wav").write_bytes(b"RIFF not really")
    for name in ("missing.wav", "bad.wav"):
        res = CliRunner().invoke(main, ["synth", str(tmp_path / name), "--model", str(TINY),
                                        "-o", str(tmp_path / "o.json")])
        assert res.exit_code == 1 and res.output.startswith("error:"), res.output
    assert not (tmp_path / "o.json").exists()


def test_cli_openpose_folder_and_info(tmp_path):
    _write_wav(tmp_path / "a.wav", 20000)
    out = tmp_path / "frames"
    res = CliRunner().invoke(main, ["synth", str(tmp_path / "a.wav"), "--model", str(TINY),
                                    "-o", str(out), "--template", "2"])
    assert res.exit_code == 0, res.output
    assert len(list(out.glob("frames_*_keypoints.json"))) == 20000 * 15 // SR
    res = CliRunner().invoke(main, ["info", str(TINY)])
    assert res.exit_code == 0 and "preset tiny" in res.output and "20 learned" in res.output
    assert "seeds: normal" in res.output  # where --seed draws: the fixture's model.json says


def test_runtime_and_cli_import_without_torch(tmp_path):
    _write_wav(tmp_path / "a.wav", 20000)
    code = f"""
import sys
sys.modules["torch"] = None
from click.testing import CliRunner
import gesturegen.cli, gesturegen.runtime, gesturegen.batch, gesturegen.templates
import gesturegen.cli.synth
from gesturegen.cli import main
r = CliRunner().invoke(main, ["synth", {str(tmp_path / 'a.wav')!r}, "--model", {str(TINY)!r},
                              "-o", {str(tmp_path / 'a.json')!r}])
assert r.exit_code == 0, r.output
assert "torch" not in [m for m in sys.modules if sys.modules[m] is not None]
print("ok")
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr


def test_template_from_a_foreign_clip_with_missing_points(model):
    kp, _ = model.synthesize(_wave(16000 * 5), template_index=1)
    foreign = kp.copy()
    foreign[..., :2] = (foreign[..., :2] - 640) * 2.5 + 900  # bigger person, elsewhere
    foreign[::3, 95:116] = 0  # left hand lost every third frame
    foreign[5, skeleton.NECK] = 0  # a frame without a neck
    foreign[7, 30, :2] = 1e5  # a wild detection
    z = keypoints_to_model_space(foreign, model.config)
    assert np.all(np.isfinite(z)) and np.abs(z).max() <= 8
    assert np.all(z[5] == 0) and np.all(z[::3, :, 79:100] == 0)
    same = keypoints_to_model_space(kp, model.config)
    ok = np.ones(len(kp), bool)
    ok[::3] = ok[5] = ok[7] = False
    assert np.allclose(z[ok], same[ok], atol=1e-2)  # rescaled by the shoulder width
    vec, meta = model.resolve_template(template_from=foreign)
    assert np.all(np.isfinite(vec)) and meta["example_frames"] == len(kp)


def test_digital_silence_is_heard_as_a_16_bit_recordings_dither(model, monkeypatch):
    from gesturegen import runtime
    from gesturegen.frontend import dither_digital_silence

    wave = _wave(3 * SR)
    wave[SR:] = 0  # speech, then two seconds of digital silence
    kp = model.synthesize(wave, seed=0)[0]
    assert wave[-1] == 0  # the caller's array is left as it was
    np.testing.assert_array_equal(kp, model.synthesize(dither_digital_silence(wave), seed=0)[0])
    monkeypatch.setattr(runtime, "dither_digital_silence", lambda w, in_place: w)
    assert not np.array_equal(kp, model.synthesize(wave, seed=0)[0])  # it is what changed them
