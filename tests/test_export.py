"""gesturegen export: a run folder becomes a bundle that matches torch; quantization checks."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

torch = pytest.importorskip("torch")

from gesturegen import audio, sessions  # noqa: E402
from gesturegen.cli import main  # noqa: E402
from gesturegen.config import ModelConfig, WindowConfig, bundle_hashes  # noqa: E402
from gesturegen.runtime import load_model  # noqa: E402
from gesturegen.train import build_generator, runs  # noqa: E402
from gesturegen.train import quantize  # noqa: E402
from gesturegen.train.export import TRAINED_PAUSE_SECONDS, TRAINED_WINDOW_SECONDS  # noqa: E402

TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"
DIM = 8


def _stats():
    tiny = json.loads((TINY / "model.json").read_text())["stats"]
    part = {"mean": tiny["mean"], "std": tiny["std"]}
    return {"format": "gesturegen-speaker-stats", "version": 1, "speaker": "tiny",
            "num_clips": 6, "shoulder_width": 300.0, "scale_factor": 1.1,
            "relative": part, "hierarchical": part}


def _run(tmp_path, recipe="sdt-bp", kind="bp", model_kind="generator") -> Path:
    """A run folder as `gesturegen train` writes it (config.json, checkpoint, metrics)."""
    run = tmp_path / f"run-{recipe}"
    torch.manual_seed(0)
    gen = build_generator("tiny", template_dim=DIM).eval()
    config = {
        "format": runs.RUN_FORMAT, "version": runs.RUN_VERSION, "recipe": recipe,
        "preset": "tiny", "norm": "IN*", "hierarchical": True,
        "template": {"kind": kind, "dim": DIM, "num": 6},
        "model": {"kind": model_kind, "preset": "tiny", "norm": "IN*", "template_dim": DIM,
                  "num_parameters": 1},
        "num_parameters": 1, "stats": _stats(),
        "data": {"path": "/somewhere/tiny", "num_train": 6, "num_val": 2}, "vae": None,
        "seed": 0, "sample_rate": 16000, "fps": 15, "clip_frames": 64,
    }
    run.mkdir()
    runs.write_json(runs.config_path(run), config)
    runs.save_checkpoint(run, {"model": gen.state_dict(), "templates": torch.randn(6, DIM)}, 20)
    log = runs.MetricsLog(run)
    log.write(step=20, time=12.5, loss=0.3)
    log.write(step=20, val_l1=0.42)
    return run


def test_the_parity_limit_scales_with_the_poses_never_below_the_tolerance():
    from gesturegen.train.onnx_check import PARITY_TOL, parity_limit

    assert parity_limit({"max_abs_diff": [1e-5], "max_abs_ref": [0.2, 0.5]}) == PARITY_TOL
    assert parity_limit({"max_abs_diff": [1e-5], "max_abs_ref": [0.2, 4.0]}) == 4 * PARITY_TOL
    assert parity_limit({"max_abs_diff": [1e-5]}) == PARITY_TOL  # a report from before


def test_export_run_matches_torch_for_any_length(tmp_path):
    run = _run(tmp_path)
    out = tmp_path / "bundle"
    res = CliRunner().invoke(main, ["export", str(run), "-o", str(out), "--name", "t"])
    assert res.exit_code == 0, res.output
    cfg = ModelConfig.load(out / "model.json")
    assert cfg.name == "t" and cfg.template_kind == "bp" and cfg.num_templates == 6
    assert cfg.scale_factor == 1.1 and cfg.training["steps"] == 20
    assert cfg.training["wall_time_s"] == 12.5 and cfg.metrics["val_l1"] == 0.42
    parity = cfg.export["parity"]
    assert max(parity["max_abs_diff"]) <= 1e-4 and len(parity["max_abs_ref"]) == 3
    assert cfg.window.seconds == TRAINED_WINDOW_SECONDS < WindowConfig().seconds
    assert cfg.window.pause_seconds == TRAINED_PAUSE_SECONDS > WindowConfig().pause_seconds == 0
    assert cfg.window.shut_lips and not WindowConfig().shut_lips
    assert "| training: steps | 20 |" in (out / "README.md").read_text()
    _, gen, extras = __import__("gesturegen.train", fromlist=["load_run"]).load_run(run)
    model = load_model(out)
    assert np.allclose(model.templates, extras["templates"])
    # export saved the optimised graph for this CPU, so the session below runs it
    assert sessions.usable_optimized(out / "generator.onnx", lambda: model.sha256) is not None
    rng = np.random.default_rng(5)
    for n in (70013, 96013, 160159):  # none a multiple of 160; >= 64 frames (no padding)
        wave = (rng.standard_normal(n) * 0.1).astype(np.float32)
        frames = audio.num_frames(n)
        mel = audio.mel_spectrogram(wave[:frames * 16000 // 15])
        tpl = rng.standard_normal(DIM).astype(np.float32)
        with torch.no_grad():
            ref = gen(torch.from_numpy(mel)[None], frames, torch.from_numpy(tpl)[None])
        got = model._run(wave, frames, tpl)  # one pass, no mirrored edges: the raw graph
        assert got.shape == (frames, 2, 121)
        assert np.abs(got - ref.numpy()[0]).max() <= 1e-4
    (out / "extra.txt").write_text("kept?")
    other = tmp_path / "not-a-bundle"
    other.mkdir()
    (other / "data.csv").write_text("x")
    res = CliRunner().invoke(main, ["export", str(run), "-o", str(other)])
    assert res.exit_code == 1 and "not a model bundle" in res.output
    assert (other / "data.csv").is_file() and not list(tmp_path.glob(".not-a-bundle*"))


def test_export_refuses_what_the_runtime_cannot_run(tmp_path):
    vae_run = _run(tmp_path, recipe="frame-bp", kind="frame-bp")
    res = CliRunner().invoke(main, ["export", str(vae_run), "-o", str(tmp_path / "b")])
    assert res.exit_code == 1 and "frame-wise" in res.output
    res = CliRunner().invoke(main, ["export", str(tmp_path / "nope"), "-o", str(tmp_path / "b")])
    assert res.exit_code == 1 and "not a training run" in res.output
    assert not (tmp_path / "b").exists()


@pytest.fixture()
def tiny_copy(tmp_path):
    folder = tmp_path / "q"
    shutil.copytree(TINY, folder)
    return folder, ModelConfig.load(folder / "model.json")


@pytest.mark.parametrize("kind", ["int8", "bf16"])
def test_quantized_generator_is_measured_in_pixels(tiny_copy, kind):
    folder, cfg = tiny_copy
    size = (folder / "generator.onnx").stat().st_size
    q = quantize.quantize_in_place(folder / "generator.onnx", cfg, kind, force=True)
    assert q["kind"] == kind and np.isfinite(q["mean_px"]) and q["max_px"] >= q["mean_px"]
    assert not (folder / "generator_fp32.onnx").exists()
    if kind == "bf16":
        assert q["mean_px"] < 0.5 and (folder / "generator.onnx").stat().st_size < size
    cfg.files = bundle_hashes(folder)  # as export does once the generator is final
    cfg.save(folder / "model.json")
    kp, _ = load_model(folder).synthesize(np.zeros(40000, np.float32) + 0.01)
    assert kp.shape == (37, 137, 3) and np.all(np.isfinite(kp))


def test_int8_calibrated_on_recorded_speech(tiny_copy):
    folder, cfg = tiny_copy
    speech = sorted((Path(__file__).parents[1] / "examples" / "real_speech").glob("*.flac"))
    feeds = list(quantize.speech_feeds(cfg, speech, count=3))
    assert len(feeds) == 3  # cut at even steps from the 4.3 s clips; shorter files passed over
    for f in feeds:
        assert f["mel"].shape[:2] == (1, 80)
        assert f["num_frames"][0] == audio.num_frames(audio.CLIP_SAMPLES)
        assert f["template"].shape == (1, cfg.template_dim)
    with pytest.raises(ValueError, match="no calibration audio"):
        list(quantize.speech_feeds(cfg, [p for p in speech if "arctic" in p.name]))  # 3-4 s
    q = quantize.quantize_in_place(folder / "generator.onnx", cfg, "int8", force=True,
                                   calibration=speech)
    assert q["kind"] == "int8" and np.isfinite(q["mean_px"])
    cfg.files = bundle_hashes(folder)  # as export does once the generator is final
    cfg.save(folder / "model.json")
    kp, _ = load_model(folder).synthesize(np.zeros(40000, np.float32) + 0.01)
    assert kp.shape == (37, 137, 3) and np.all(np.isfinite(kp))


def test_quantized_worse_than_a_pixel_is_refused_without_force(tiny_copy, monkeypatch):
    folder, cfg = tiny_copy
    before = (folder / "generator.onnx").read_bytes()
    monkeypatch.setattr(quantize, "QUANT_MAX_PX", 0.0)
    with pytest.raises(ValueError, match="--force"):
        quantize.quantize_in_place(folder / "generator.onnx", cfg, "bf16", force=False)
    assert (folder / "generator.onnx").read_bytes() == before


def test_export_refuses_a_vae_that_sees_poses_differently(tmp_path):
    from gesturegen.train import build_template_vae

    gen_run = _run(tmp_path)
    vae_run = tmp_path / "run-vae"
    vae_run.mkdir()
    vae = build_template_vae("tiny", code_dim=DIM)
    config = json.loads(Path(runs.config_path(gen_run)).read_text())
    config.update(recipe="vae", hierarchical=False, norm="BN",
                  model={"kind": "vae", "preset": "tiny", "norm": "BN", "template_dim": DIM,
                         "num_parameters": 1})
    runs.write_json(runs.config_path(vae_run), config)
    runs.save_checkpoint(vae_run, {"model": vae.state_dict(), "templates": torch.randn(6, DIM)}, 5)
    out = tmp_path / "bundle"
    res = CliRunner().invoke(main, ["export", str(gen_run), "--vae", str(vae_run), "-o", str(out)])
    assert res.exit_code == 1 and "another form" in res.output
    assert not out.exists()


def test_evaluate_exports_a_run_folder_first(tmp_path):
    """`gesturegen evaluate --model RUN` exports the run to a bundle first (as `export` does);
    the eval package itself takes bundles only."""
    from gesturegen.eval import evaluate as ev
    from test_evaluate import make_speaker

    run = _run(tmp_path)
    speaker = make_speaker(tmp_path / "data")
    with pytest.raises(ValueError, match="a training run, not a model bundle"):
        ev.resolve_bundle(run)
    out = tmp_path / "results.json"
    res = CliRunner().invoke(main, ["--quiet", "evaluate", "--model", str(run), "--data",
                                    str(speaker), "--samples", "1", "-o", str(out)])
    assert res.exit_code == 0, res.output
    row = json.loads(out.read_text())["rows"][0]
    assert row["spec"] == str(run) and row["model"] == run.name and row["template_kind"] == "bp"


def test_seed_sampling_is_the_bundles_choice(tmp_path):
    from gesturegen.cli.export import SEED_SAMPLINGS
    from gesturegen.config import SEED_SAMPLINGS as KNOWN
    from gesturegen.templates import draw

    assert SEED_SAMPLINGS == KNOWN  # the CLI's copy (kept for --help's speed) is the config's
    run = _run(tmp_path)
    for how in KNOWN:
        out = tmp_path / how
        res = CliRunner().invoke(main, ["export", str(run), "-o", str(out), "-q",
                                        "--seed-sampling", how])
        assert res.exit_code == 0, res.output
        model = load_model(out)
        assert json.loads((out / "model.json").read_text())["template"]["seed_sampling"] == how
        vec, meta = model.resolve_template(seed=4)
        expect = draw(4, how, DIM, model.templates)
        assert np.allclose(vec, expect) and meta["sampling"] == how
    assert not np.allclose(load_model(tmp_path / "fitted").resolve_template(seed=4)[0],
                           load_model(tmp_path / "normal").resolve_template(seed=4)[0])
