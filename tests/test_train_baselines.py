"""The paper's baselines end to end at tiny size: audio2body, moglow and s2g on a synthetic
speaker: train, export (parity), synthesise from the CLI."""

import json

import numpy as np
import pytest
import soundfile as sf

torch = pytest.importorskip("torch")

import torch.nn.functional as F  # noqa: E402
from click.testing import CliRunner  # noqa: E402

import gesturegen.cli  # noqa: E402
from gesturegen import audio  # noqa: E402
from gesturegen.data.generate import make_synthetic  # noqa: E402
from gesturegen.runtime import load_model  # noqa: E402
from gesturegen.train import load_run  # noqa: E402
from gesturegen.train.audio2body import DELAY, Audio2Body, dct_matrix, resample_linear  # noqa: E402
from gesturegen.train.moglow import (AUDIO_FUTURE, AUDIO_PAST, POSE_CONTEXT, MoGlow,  # noqa: E402
                                     step_condition)
from gesturegen.train.runs import read_metrics  # noqa: E402
from test_train_fixtures import one_torch_thread  # noqa: E402,F401

TINY = ["--preset", "tiny", "--batch-size", "4", "--quiet"]


def cli(*args):
    return CliRunner().invoke(gesturegen.cli.main, [str(a) for a in args])


@pytest.fixture(scope="module")
def synth_speaker(tmp_path_factory):
    """12 babble clips of the synthetic speaker (10 train, 1 dev, 1 test)."""
    root = tmp_path_factory.mktemp("synth")
    return make_synthetic(root, 12, seed=0, audio="babble", jobs=1)["speaker_dir"]


@pytest.fixture(scope="module")
def wave_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("audio") / "speech.wav"
    rng = np.random.default_rng(1)
    sf.write(path, (rng.standard_normal(int(5.3 * audio.SAMPLE_RATE)) * 0.1).astype(np.float32),
             audio.SAMPLE_RATE)
    return path


def _frames(path):
    doc = json.loads(path.read_text())
    assert doc["num_frames"] == audio.num_frames(int(5.3 * audio.SAMPLE_RATE))
    return doc, np.asarray(doc["frames"], np.float32)


def test_mfcc_front_end_pieces():
    d = dct_matrix(80, 20)
    np.testing.assert_allclose(d.T @ d, np.eye(20), atol=1e-5)  # orthonormal columns
    for t, n in [(427, 64), (2401, 360), (30, 64)]:
        x = torch.randn(2, 3, t)
        ref = F.interpolate(x, size=n, mode="linear")
        assert torch.allclose(resample_linear(x, n), ref, atol=1e-4)
        assert torch.allclose(resample_linear(x, torch.tensor(n)), ref, atol=1e-4)


def test_audio2body_hears_only_the_delay_ahead():
    torch.manual_seed(0)
    model = Audio2Body("tiny").eval()
    mel = torch.rand(1, 80, 427)
    later = mel.clone()
    later[:, :, 300:] *= 5.0  # louder from mel frame 300 (pose frame 45) on
    a, b = model(mel, 64), model(later, 64)
    first = 300 * 64 // 427 - DELAY - 2  # pose frames whose audio window ends before the change
    assert torch.allclose(a[:, :first], b[:, :first])
    assert not torch.allclose(a[:, first + DELAY + 4:], b[:, first + DELAY + 4:])


def test_audio2body_trains_exports_and_synthesises(synth_speaker, wave_file, tmp_path):
    run, bundle = tmp_path / "run", tmp_path / "bundle"
    r = cli("train", "--recipe", "audio2body", "--data", synth_speaker, "-o", run, "--steps", 3,
            *TINY)
    assert r.exit_code == 0, r.output
    config, model, _ = load_run(run)
    assert config["options"]["lr"] == 1e-3 and config["template"]["kind"] == "none"
    basis = model.pca_basis.numpy()
    np.testing.assert_allclose(basis @ basis.T, np.eye(len(basis)), atol=1e-4)
    assert [m["step"] for m in read_metrics(run) if "mse" in m] == [1, 2, 3]
    r = cli("export", run, "-o", bundle)
    assert r.exit_code == 0, r.output
    cfg = json.loads((bundle / "model.json").read_text())
    assert cfg["export"]["exporter"] == "torch.onnx torchscript"
    assert max(cfg["export"]["parity"]["max_abs_diff"]) <= 1e-4
    assert cfg["export"]["parity"]["frames"] == [64, 145, 360]  # any length, F frames
    out = tmp_path / "a.json"
    r = cli("synth", wave_file, "-o", out, "--model", bundle)
    assert r.exit_code == 0, r.output
    _, frames = _frames(out)
    assert np.all(np.isfinite(frames))
    r = cli("synth", wave_file, "-o", tmp_path / "b.json", "--model", bundle, "--temperature", 1)
    assert r.exit_code == 2 and "not a flow" in r.output


def test_moglow_steps_invert_the_flow():
    torch.manual_seed(0)
    model = MoGlow("tiny").eval()
    for p in model.couplings.parameters():  # non-trivial couplings (their last layer starts 0)
        p.data += 0.05 * torch.randn_like(p)
    x, feats = torch.randn(2, 12, 242), torch.randn(2, 12, 20)
    cond = model.conditions(feats, x)
    with torch.no_grad():
        z, _ = model.encode(x, cond)
        inverses = [c.inverse_weight() for c in model.convs]
        h, c = model.zero_state(2)
        fp = F.pad(feats, (0, 0, AUDIO_PAST, AUDIO_FUTURE))
        xp = F.pad(x, (0, 0, POSE_CONTEXT, 0))
        for t in range(12):
            step = step_condition(xp[:, t:t + POSE_CONTEXT],
                                  fp[:, t:t + AUDIO_PAST + 1 + AUDIO_FUTURE])
            assert torch.equal(step, cond[:, t])  # training and sampling see the same layout
            xt, h, c = model.reverse_step(z[:, t], step, h, c, inverses)
            assert torch.allclose(xt, x[:, t], atol=1e-4), t


def test_moglow_trains_exports_and_samples_by_seed(synth_speaker, wave_file, tmp_path):
    run, bundle = tmp_path / "run", tmp_path / "bundle"
    # a low LR keeps a 3-step flow's samples bounded, so pixel parity measures the export
    r = cli("train", "--recipe", "moglow", "--data", synth_speaker, "-o", run, "--steps", 3,
            "--lr", 1e-4, *TINY)
    assert r.exit_code == 0, r.output
    nll = [m["nll"] for m in read_metrics(run) if "nll" in m]
    assert len(nll) == 3 and np.all(np.isfinite(nll))
    r = cli("export", run, "-o", bundle)
    assert r.exit_code == 0, r.output
    cfg = json.loads((bundle / "model.json").read_text())
    assert cfg["model_kind"] == "flow" and cfg["flow"]["steps"] == 16
    parity = cfg["export"]["parity"]
    assert parity["step_max_abs_diff"] <= 1e-4 and parity["sample_max_abs_px"] <= 1e-3
    runs = {}
    for name, args in {"s3": ["--seed", 3], "s3b": ["--seed", 3], "s4": ["--seed", 4],
                       "t0a": ["--seed", 3, "--temperature", 0],
                       "t0b": ["--seed", 4, "--temperature", 0]}.items():
        out = tmp_path / f"{name}.json"
        r = cli("synth", wave_file, "-o", out, "--model", bundle, *args)
        assert r.exit_code == 0, r.output
        doc, runs[name] = _frames(out)
    assert doc["template"]["mode"] == "flow" and doc["template"]["temperature"] == 0
    np.testing.assert_array_equal(runs["s3"], runs["s3b"])
    assert np.abs(runs["s3"] - runs["s4"]).max() > 1.0  # another seed, another take
    np.testing.assert_array_equal(runs["t0a"], runs["t0b"])  # no noise: the seed is moot
    model = load_model(bundle)
    keypoints, _ = model.synthesize(np.zeros(8000, np.float32), seed=0)  # shorter than a clip
    assert keypoints.shape == (audio.num_frames(8000), 137, 3) and np.isfinite(keypoints).all()


def test_s2g_exports_like_an_imported_s2g_bundle(synth_speaker, wave_file, tmp_path):
    run, bundle = tmp_path / "run", tmp_path / "bundle"
    r = cli("train", "--recipe", "s2g", "--data", synth_speaker, "-o", run, "--steps", 2, *TINY)
    assert r.exit_code == 0, r.output
    r = cli("export", run, "-o", bundle)
    assert r.exit_code == 0, r.output
    # import-sdt of a released S2G checkpoint writes these files and this configuration
    assert sorted(p.name for p in bundle.iterdir()) == [
        "README.md", "generator.onnx", "generator.opt.json", "generator.opt.onnx", "model.json"]
    cfg = json.loads((bundle / "model.json").read_text())
    assert (cfg["template"]["kind"], cfg["norm"], cfg["hierarchical"]) == ("none", "BN", False)
    assert cfg["model_kind"] == "generator"
    r = cli("synth", wave_file, "-o", tmp_path / "s.json", "--model", bundle)
    assert r.exit_code == 0, r.output
    _frames(tmp_path / "s.json")
