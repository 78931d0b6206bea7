"""Training recipes end to end on a tiny speaker: run folder, checkpoints, exact resume, CLI."""

import json
import os
import shutil

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from click.testing import CliRunner  # noqa: E402

import gesturegen.cli  # noqa: E402
from gesturegen.train import load_run  # noqa: E402
from gesturegen.train.loop import train  # noqa: E402
from gesturegen.train.runs import read_config, read_metrics  # noqa: E402
from gesturegen.train.setup import TrainOptions  # noqa: E402
from test_train_fixtures import one_torch_thread, tiny_speaker  # noqa: E402,F401

TINY = ["--preset", "tiny", "--batch-size", "4", "--quiet"]


def cli(*args):
    return CliRunner().invoke(gesturegen.cli.main, [str(a) for a in args])


def opts(data, out, **kw):
    base = dict(data=data, out=str(out), preset="tiny", batch_size=4, quiet=True, steps=6)
    return TrainOptions(**{**base, **kw})


@pytest.mark.parametrize("recipe", ["regression", "sdt-bp", "frame-bp", "vae"])
def test_recipe_writes_a_complete_run(tiny_speaker, tmp_path, recipe):
    run = tmp_path / "run"
    r = cli("train", "--recipe", recipe, "--data", tiny_speaker, "-o", run, "--steps", 3, *TINY)
    assert r.exit_code == 0, r.output
    config = json.loads((run / "config.json").read_text())
    assert config["recipe"] == recipe and config["preset"] == "tiny"
    assert config["hierarchical"] is True and config["data"]["num_train"] == 12
    assert len(config["stats"]["hierarchical"]["mean"]) == 242
    state = torch.load(run / "checkpoints" / "last.pt", weights_only=True)
    assert state["step"] == 3 and "optimizers" in state and "rng" in state
    assert (run / "checkpoints" / "step_0000003.pt").is_file()
    steps = [m for m in read_metrics(run) if "loss" in m]
    assert [m["step"] for m in steps] == [1, 2, 3]
    assert any("val_l1" in m for m in read_metrics(run))
    cfg, model, extras = load_run(run)
    assert not model.training and cfg["num_parameters"] == sum(
        p.numel() for p in model.parameters())
    if recipe == "regression":
        assert extras["templates"] is None and not (run / "templates.npy").exists()
    else:
        templates = np.load(run / "templates.npy")
        assert templates.shape[:2] == (12, 32)
        np.testing.assert_array_equal(templates, extras["templates"])
    if recipe == "vae":
        assert extras["vae"] is model


@pytest.mark.parametrize("head, loss", [("reference", "l1"), ("linear", "pixel")])
def test_sdt_vae_uses_the_vae_mu_as_fixed_templates(tiny_speaker, tmp_path, head, loss):
    train(opts(tiny_speaker, tmp_path / "vae", recipe="vae", steps=2, vae_head=head,
               pose_loss=loss))
    assert read_config(tmp_path / "vae")["options"]["pose_loss"] == loss
    train(opts(tiny_speaker, tmp_path / "gen", recipe="sdt-vae", vae=str(tmp_path / "vae"),
               pose_loss=loss))
    _, _, vae_extras = load_run(tmp_path / "vae")
    cfg, _, extras = load_run(tmp_path / "gen")
    np.testing.assert_array_equal(extras["templates"], vae_extras["templates"])
    assert cfg["template"]["kind"] == "vae" and extras["vae"] is not None
    assert read_config(tmp_path / "vae")["model"]["head"] == head == cfg["vae"]["head"]
    last = extras["vae"].encoder.blocks[-1]  # the linear head is a bare conv: no norm to undo
    assert isinstance(last, torch.nn.Conv1d) == (head == "linear")
    for a, b in zip(extras["vae"].state_dict().values(), vae_extras["vae"].state_dict().values()):
        assert torch.equal(a, b)


def _weights(run):
    state = torch.load(os.path.join(run, "checkpoints", "last.pt"), weights_only=True)
    return state


@pytest.mark.parametrize("recipe", ["sdt-bp", "vae"])
def test_interrupted_and_resumed_equals_uninterrupted(tiny_speaker, tmp_path, recipe):
    # 12 clips / batch 4 = 3 steps an epoch: 7 steps cross two epoch boundaries, the stop at 4
    # falls mid-epoch; the LR schedule is on (decay at 90% of the steps)
    whole, part = tmp_path / "whole", tmp_path / "part"
    train(opts(tiny_speaker, whole, recipe=recipe, steps=7, seed=3))
    train(opts(tiny_speaker, part, recipe=recipe, steps=7, seed=3, stop_after=4))
    assert _weights(part)["step"] == 4
    train(TrainOptions(resume=str(part), quiet=True))
    a, b = _weights(whole), _weights(part)
    assert b["step"] == 7
    for key in a["model"]:
        assert torch.allclose(a["model"][key].float(), b["model"][key].float(), atol=1e-6), key
    if recipe == "sdt-bp":
        assert torch.allclose(a["templates"], b["templates"], atol=1e-6)
    la = [m["loss"] for m in read_metrics(whole) if "loss" in m]
    lb = [m["loss"] for m in read_metrics(part) if "loss" in m]
    assert len(lb) == 7 and np.allclose(la, lb, atol=1e-6)


def test_loss_goes_down_and_templates_move(tiny_speaker, tmp_path):
    summary = train(opts(tiny_speaker, tmp_path / "r", recipe="sdt-bp", steps=30, lr=1e-3))
    losses = [m["l1"] for m in read_metrics(tmp_path / "r") if "l1" in m]
    assert np.mean(losses[-5:]) < np.mean(losses[:5])
    assert summary["step"] == 30
    templates = np.load(tmp_path / "r" / "templates.npy")
    assert np.abs(templates).max() > 0 and np.all(np.isfinite(templates))


def test_global_pose_norm_and_bf16_options(tiny_speaker, tmp_path):
    run = tmp_path / "g"
    r = cli("train", "--recipe", "regression", "--data", tiny_speaker, "-o", run, "--steps", 2,
            "--global-pose", "--norm", "BN", "--precision", "bf16", "--template-dim", 8, *TINY)
    assert r.exit_code == 0, r.output
    cfg, model, _ = load_run(run)
    assert cfg["hierarchical"] is False and cfg["norm"] == "BN"
    assert cfg["options"]["precision"] == "bf16"
    assert any(isinstance(m, torch.nn.BatchNorm1d) for m in model.modules())


def test_resume_without_steps_keeps_the_last_budget(tiny_speaker, tmp_path):
    # a resume that extends the run to 6 steps makes 6 the run's total: resuming it again
    # without --steps must neither stop short nor print "step 6/4"
    run = tmp_path / "r"
    train(opts(tiny_speaker, run, recipe="regression", steps=4))
    train(TrainOptions(resume=str(run), steps=6, quiet=True, stop_after=5))
    assert _weights(run)["step"] == 5
    summary = train(TrainOptions(resume=str(run), quiet=True))
    assert (summary["step"], summary["total"]) == (6, 6)
    r = cli("train", "--resume", run)
    assert r.exit_code == 0, r.output
    assert "step 6/6" in r.output


def test_init_starts_a_new_run_from_another_runs_weights(tiny_speaker, tmp_path):
    first = tmp_path / "first"
    train(opts(tiny_speaker, first, recipe="sdt-bp", steps=4))
    second = tmp_path / "second"
    train(opts(tiny_speaker, second, recipe="sdt-bp", steps=1, lr=1e-12, init=str(first)))
    _, a, _ = load_run(first)
    _, b, extras = load_run(second)
    assert extras["step"] == 1  # a new run: its own step count, not the first run's
    for (name, pa), pb in zip(a.state_dict().items(), b.state_dict().values()):
        if pa.dtype.is_floating_point and "running" not in name:  # BN stats move without lr
            assert torch.allclose(pa, pb, atol=1e-6), name
    # the weights' step is recorded: a first run killed after logging past its last
    # checkpoint, or resumed later, must not change what the fine-tune says it started from
    assert read_config(second)["init_step"] == 4
    with open(first / "metrics.jsonl", "a") as f:
        f.write(json.dumps({"step": 9, "epoch": 9, "time": 99.0, "loss": 1.0}) + "\n")
    from gesturegen.train.export import _run_summary
    assert _run_summary(second, read_config(second), {})[0]["init"]["steps"] == 4
    # a fine-tuning run resumes from its own weights and still says where it started
    train(TrainOptions(resume=str(second), steps=2, quiet=True))
    _, _, extras = load_run(second)
    assert extras["step"] == 2 and read_config(second)["options"]["init"] == str(first)
    with pytest.raises(ValueError, match="give one of them"):
        train(TrainOptions(resume=str(second), init=str(first), steps=3, quiet=True))
    with pytest.raises(ValueError, match="--init"):  # another layout is refused, by name
        train(opts(tiny_speaker, tmp_path / "third", recipe="regression", init=str(first)))
    with pytest.raises(ValueError, match="--init"):
        train(opts(tiny_speaker, tmp_path / "x", recipe="sdt-bp", init=str(tmp_path / "none")))
    shutil.rmtree(first / "checkpoints")  # a resume needs its own weights, not the start's
    train(TrainOptions(resume=str(second), steps=3, quiet=True))
    assert load_run(second)[2]["step"] == 3


def test_a_model_bundle_starts_a_run_and_gives_its_template_vae(tiny_speaker, tmp_path):
    from gesturegen import audio
    from gesturegen.config import ModelConfig
    from gesturegen.runtime import load_model
    from gesturegen.train.export import export_run

    vae, gen, bundle = tmp_path / "vae", tmp_path / "gen", tmp_path / "bundle"
    train(opts(tiny_speaker, vae, recipe="vae", steps=2))
    train(opts(tiny_speaker, gen, recipe="sdt-vae", vae=str(vae), steps=3))
    export_run(gen, bundle)
    tuned = tmp_path / "tuned"  # lr ~0: the fine-tune's weights stay the bundle's
    train(opts(tiny_speaker, tuned, recipe="sdt-vae", vae=str(bundle), init=str(bundle),
               frame_energy=True, steps=1, lr=1e-12))
    config, model, extras = load_run(tuned)
    assert config["model"]["frame_energy"] and model.frame_energy and config["init_step"] == 3
    assert config["vae"]["model"] == str(bundle) and config["vae"]["preset"] == "tiny"
    # the bundle's VAE (its batch norms folded at export, unfolded here) gives the templates
    # the VAE run gave, and the energy inputs start at zero: the model it came from
    np.testing.assert_allclose(extras["templates"], load_run(gen)[2]["templates"], atol=1e-4)
    assert float(model.energy_in.weight.detach().abs().max()) < 1e-9
    groups = torch.load(tuned / "checkpoints" / "last.pt")["optimizers"]["model"]["param_groups"]
    assert [g.get("lr_scale", 1.0) for g in groups] == [1.0, 10.0]  # the new conv learns faster
    assert groups[1]["lr"] == pytest.approx(10 * groups[0]["lr"])
    wave = np.random.default_rng(0).standard_normal(audio.CLIP_SAMPLES).astype(np.float32)
    frames = audio.num_frames(len(wave))
    mel = audio.mel_spectrogram(wave * 0.1)[None]
    code = extras["templates"][:1]
    with torch.no_grad():
        ours = model(torch.from_numpy(mel), frames, torch.from_numpy(code)).numpy()
    runtime = load_model(bundle)._generator.run(
        ["poses"], {"mel": mel, "num_frames": np.array([frames]), "template": code})[0]
    np.testing.assert_allclose(ours, runtime, atol=1e-3)
    with torch.no_grad():  # an energy conv that is heard, exported: it says whence, and
        model.energy_in.weight.fill_(0.1)  # digital silence (zero padding) stays finite
        torch.save({**torch.load(tuned / "checkpoints" / "last.pt"),
                    "model": model.state_dict()}, tuned / "checkpoints" / "last.pt")
        export_run(tuned, tmp_path / "tuned_bundle")
        zeros = np.zeros_like(mel)
        ours = model(torch.from_numpy(zeros), frames, torch.from_numpy(code)).numpy()
    runtime = load_model(tmp_path / "tuned_bundle")._generator.run(
        ["poses"], {"mel": zeros, "num_frames": np.array([frames]), "template": code})[0]
    assert np.isfinite(runtime).all()
    np.testing.assert_allclose(ours, runtime, atol=1e-3)
    card = ModelConfig.load(tmp_path / "tuned_bundle" / "model.json")
    assert card.training["init"] == {"model": "bundle", "recipe": "sdt-vae", "steps": 3,
                                     "wall_time_s": card.training["init"]["wall_time_s"]}
    assert "after 3 steps of model bundle" in card.description
    with pytest.raises(ValueError, match="known"):  # a name that is no model
        train(opts(tiny_speaker, tmp_path / "x", recipe="sdt-vae", vae=str(bundle),
                   init="no-such-model"))
    with pytest.raises(ValueError, match="--frame-energy goes with"):
        train(opts(tiny_speaker, tmp_path / "y", recipe="vae", frame_energy=True))
