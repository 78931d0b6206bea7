"""The Speech2Gesture motion discriminator: the s2g recipe and --motion-gan on SDT recipes."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from click.testing import CliRunner  # noqa: E402

import gesturegen.cli  # noqa: E402
from gesturegen.train import load_run  # noqa: E402
from gesturegen.train.discriminator import (AUDIO_CUES, MotionDiscriminator,  # noqa: E402
                                            MotionGAN, audio_cues,
                                            shifted_soundtracks)
from gesturegen.train.loop import train  # noqa: E402
from gesturegen.train.runs import read_metrics  # noqa: E402
from gesturegen.train.setup import TrainOptions  # noqa: E402
from test_train_fixtures import one_torch_thread, tiny_speaker  # noqa: E402,F401

TINY = ["--preset", "tiny", "--batch-size", "4", "--quiet"]


def cli(*args):
    return CliRunner().invoke(gesturegen.cli.main, [str(a) for a in args])


def _state(run):
    return torch.load(run / "checkpoints" / "last.pt", weights_only=True)


def test_discriminator_scores_motion_only():
    torch.manual_seed(0)
    d = MotionDiscriminator("tiny").eval()
    poses = torch.randn(2, 64, 2, 121)
    scores = d(poses)
    assert scores.shape == (2, 15)  # 63 differences -> /2 -> /2 -> k3 -> k3
    assert torch.allclose(d(poses + 3.0), scores, atol=1e-5)  # a constant offset has no motion
    assert not torch.allclose(d(poses * 2), scores, atol=1e-3)


def test_pose_discriminator_sees_where_the_body_is():
    torch.manual_seed(0)
    d = MotionDiscriminator("tiny", on="pose").eval()
    poses = torch.randn(2, 64, 2, 121)
    assert d(poses).shape == (2, 16)  # 64 poses -> /2 -> /2 -> k3 -> k3
    assert not torch.allclose(d(poses + 3.0), d(poses), atol=1e-3)  # an offset is seen
    with pytest.raises(ValueError, match="motion, pose"):
        MotionDiscriminator("tiny", on="velocity")


def _tone_mel(start_s: float, seconds: float = 4.0):
    """A power mel (1, 80, T) at 100 steps/s: near-silence, then a loud tone from start_s."""
    mel = torch.full((1, 80, int(seconds * 100)), 1e-9)
    mel[..., int(start_s * 100):] = 1.0
    return mel


def test_audio_cues_mark_the_onset_frame_and_the_silence():
    cues = audio_cues(_tone_mel(1.0), 60)  # 4 s at 15 fps
    assert cues.shape == (1, AUDIO_CUES, 60)
    level, relative, onsets = cues[0]
    assert int(onsets.argmax()) in (14, 15, 16)  # the tone starts at 1 s, frame 15
    assert onsets[:12].abs().max() < 1e-6 and onsets[20:].abs().max() < 1e-6  # steady: no rise
    assert onsets.max() > 0.5  # a 90 dB rise reads at order 1
    assert relative[:12].max() < 0.05 and relative[20:].min() > 0.99  # silent, then loudest
    assert level[20:].min() > level[:12].max()


def test_a_hearing_discriminator_tells_the_timing_apart():
    torch.manual_seed(0)
    d = MotionDiscriminator("tiny", on="pose", hears=True).eval()
    poses = torch.randn(2, 64, 2, 121)
    early, late = _tone_mel(1.0).expand(2, -1, -1), _tone_mel(3.0).expand(2, -1, -1)
    assert d(poses, early).shape == (2, 16)
    assert not torch.allclose(d(poses, early), d(poses, late), atol=1e-4)  # the audio is heard
    face_moves = poses.clone()
    face_moves[..., 9:79] += torch.randn(2, 64, 2, 70)
    assert torch.allclose(d(face_moves, early), d(poses, early))  # it judges the body only
    assert MotionDiscriminator("tiny", hears=True).seq[0].conv.in_channels == 2 * 51 + AUDIO_CUES
    with pytest.raises(ValueError, match="mel"):
        d(poses)


def test_shifted_soundtracks_put_each_clip_out_of_step_with_itself():
    mel = torch.rand(6, 80, 427)
    shifted = shifted_soundtracks(mel, seed=3)
    assert torch.equal(shifted, shifted_soundtracks(mel, seed=3))  # resumable: seeded
    for m, s in zip(mel, shifted):
        k = [k for k in range(427) if torch.equal(m.roll(k, dims=-1), s)]
        assert len(k) == 1 and 50 <= k[0] <= 427 - 50  # its own sound, 0.5 s or more away
    with pytest.raises(ValueError, match="too short"):
        shifted_soundtracks(torch.rand(2, 80, 100), seed=0)


def test_the_hearing_step_scores_real_motion_on_shifted_audio_as_fake():
    torch.manual_seed(0)
    gan = MotionGAN("tiny", 0.1, 1e-3, "cpu", on="pose", hears=True)
    real, fake, mel = torch.randn(4, 64, 2, 121), torch.randn(4, 64, 2, 121), torch.rand(4, 80, 427)
    logs = gan.step(real, fake, mel)
    assert {"d_real", "d_fake", "d_shifted"} <= set(logs) and gan.steps == 1
    assert gan.state_dict()["steps"] == 1
    deaf = MotionGAN("tiny", 0.1, 1e-3, "cpu", on="pose")
    assert "d_shifted" not in deaf.step(real, fake)


def test_gan_audio_trains_resumes_and_needs_a_discriminator(tiny_speaker, tmp_path):
    run = tmp_path / "hearing-gan"
    r = cli("train", "--recipe", "sdt-bp", "--data", tiny_speaker, "-o", run, "--steps", 2,
            "--motion-gan", 0.1, "--gan-audio", *TINY)
    assert r.exit_code == 0, r.output
    assert json.loads((run / "config.json").read_text())["options"]["gan_audio"] is True
    assert "d_fake" in read_metrics(run)[-2]
    r = cli("train", "--resume", run, "--steps", 3, "--quiet")  # the stored option comes back
    assert r.exit_code == 0, r.output
    assert _state(run)["step"] == 3
    r = cli("train", "--recipe", "sdt-bp", "--data", tiny_speaker, "-o", tmp_path / "deaf",
            "--steps", 1, "--gan-audio", *TINY)
    assert r.exit_code != 0 and "--motion-gan" in r.output


def test_gan_on_pose_trains_and_is_recorded(tiny_speaker, tmp_path):
    run = tmp_path / "pose-gan"
    r = cli("train", "--recipe", "sdt-bp", "--data", tiny_speaker, "-o", run, "--steps", 2,
            "--motion-gan", 0.1, "--gan-on", "pose", *TINY)
    assert r.exit_code == 0, r.output
    assert json.loads((run / "config.json").read_text())["options"]["gan_on"] == "pose"
    assert "d_fake" in read_metrics(run)[-2]


def test_gan_step_trains_the_discriminator_apart_from_the_generator():
    torch.manual_seed(0)
    gan = MotionGAN("tiny", weight=0.1, lr=1e-3, device="cpu")
    real, fake = torch.randn(4, 64, 2, 121), torch.randn(4, 64, 2, 121, requires_grad=True)
    g = gan.generator_loss(fake)
    g.backward()
    assert fake.grad is not None and float(fake.grad.abs().sum()) > 0
    before = [p.detach().clone() for p in gan.net.parameters()]
    d_losses = [float(gan.step(real, fake)["d_gan"]) for _ in range(5)]
    assert all(np.isfinite(d_losses)) and d_losses[-1] < d_losses[0]
    assert any(not torch.equal(a, b) for a, b in zip(before, gan.net.parameters()))


def test_s2g_recipe_is_the_global_pose_bn_generator_with_a_discriminator(tiny_speaker, tmp_path):
    run = tmp_path / "s2g"
    r = cli("train", "--recipe", "s2g", "--data", tiny_speaker, "-o", run, "--steps", 3, *TINY)
    assert r.exit_code == 0, r.output
    config = json.loads((run / "config.json").read_text())
    assert config["hierarchical"] is False and config["norm"] == "BN"
    assert config["template"]["kind"] == "none" and config["options"]["motion_gan"] == 0.1
    state = _state(run)
    assert set(state["discriminator"]) == {"model", "optimizer", "steps"}
    steps = [m for m in read_metrics(run) if "d_gan" in m]
    assert len(steps) == 3 and len({m["d_gan"] for m in steps}) == 3
    assert all(m["loss"] == pytest.approx(m["l1"] + m["g_gan"], rel=1e-5) for m in steps)
    _, model, extras = load_run(run)
    assert extras["templates"] is None and model.template_dim == 0
    assert any(isinstance(m, torch.nn.BatchNorm1d) for m in model.modules())


def test_motion_gan_option_resumes_exactly(tiny_speaker, tmp_path):
    whole, part = tmp_path / "whole", tmp_path / "part"
    kw = dict(recipe="sdt-bp", data=tiny_speaker, preset="tiny", batch_size=4, quiet=True,
              steps=5, seed=2, motion_gan=0.1)
    train(TrainOptions(out=str(whole), **kw))
    train(TrainOptions(out=str(part), stop_after=3, **kw))
    train(TrainOptions(resume=str(part), quiet=True))
    a, b = _state(whole), _state(part)
    assert b["step"] == 5 and a["discriminator"]["model"].keys() == b["discriminator"][
        "model"].keys()
    for key, value in a["discriminator"]["model"].items():
        assert torch.allclose(value.float(), b["discriminator"]["model"][key].float(),
                              atol=1e-6), key
    for key, value in a["model"].items():
        assert torch.allclose(value.float(), b["model"][key].float(), atol=1e-6), key
    da = [m["d_gan"] for m in read_metrics(whole) if "d_gan" in m]
    db = [m["d_gan"] for m in read_metrics(part) if "d_gan" in m]
    assert len(db) == 5 and np.allclose(da, db, atol=1e-6)


def test_motion_gan_is_refused_where_it_cannot_apply(tiny_speaker, tmp_path):
    r = cli("train", "--recipe", "vae", "--data", tiny_speaker, "-o", tmp_path / "v",
            "--motion-gan", "0.1", "--steps", 1, *TINY)
    assert r.exit_code == 1 and "--motion-gan" in r.output and not (tmp_path / "v").exists()
    r = cli("train", "--recipe", "sdt-bp", "--data", tiny_speaker, "-o", tmp_path / "n",
            "--motion-gan", "-1", *TINY)
    assert r.exit_code == 2
