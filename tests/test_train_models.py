"""The SDT generator and template VAE: paper-size parameter counts, shapes, norms, presets."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from gesturegen.train import build_generator, build_template_vae, num_parameters  # noqa: E402
from gesturegen.train.models import ChannelNorm, reference_key  # noqa: E402

MEL_FRAMES = 427  # mel frames of one 68266-sample clip


def test_paper_size_parameter_counts():
    assert num_parameters(build_generator("sdt", template_dim=32, norm="IN*")) == 7_075_122
    assert num_parameters(build_template_vae("sdt", norm="BN")) == 3_164_018


def test_presets_keep_topology_and_shrink():
    names = {k for k, _ in build_generator("sdt").named_parameters()}
    counts = []
    for preset in ("sdt", "small", "tiny"):
        g = build_generator(preset)
        assert {k for k, _ in g.named_parameters()} == names
        counts.append(num_parameters(g))
    assert counts[0] > counts[1] > counts[2]


@pytest.mark.parametrize("norm", ["BN", "IN", "IN*"])
@pytest.mark.parametrize("template", ["clip", "frame", None])
def test_generator_shapes(norm, template):
    g = build_generator("tiny", template_dim=8, norm=norm, template=template).eval()
    mel = torch.rand(2, 80, MEL_FRAMES)
    code = {"clip": torch.randn(2, 8), "frame": torch.randn(2, 8, 64), None: None}[template]
    out = g(mel, 64, code)
    assert out.shape == (2, 64, 2, 121)
    assert torch.isfinite(out).all()
    # any number of frames from any mel length (the runtime's long inputs)
    long_code = None if code is None else code[:1]
    if template == "frame":
        long_code = torch.randn(1, 8, 150)
    assert g(torch.rand(1, 80, 1601), 150, long_code).shape == (1, 150, 2, 121)


def test_generator_without_template_refuses_missing_one():
    g = build_generator("tiny", template_dim=8)
    with pytest.raises(ValueError, match="template"):
        g(torch.rand(1, 80, MEL_FRAMES), 64, None)


def test_channel_norm_is_instance_norm_over_channels():
    x = torch.randn(3, 16, 50)
    ref = torch.nn.InstanceNorm1d(50)(x.permute(0, 2, 1)).permute(0, 2, 1)
    assert torch.allclose(ChannelNorm()(x), ref, atol=1e-5)


def test_vae_shapes_and_encoder_decoder():
    vae = build_template_vae("tiny", code_dim=8).eval()
    poses = torch.randn(4, 64, 2, 121)
    mu, logvar = vae.encoder(poses)
    assert mu.shape == logvar.shape == (4, 8)
    assert vae.decoder(mu).shape == (4, 64, 2, 121)
    recon, mu2, _ = vae(poses, eps=torch.zeros_like(mu))
    assert torch.allclose(recon, vae.decoder(mu)) and torch.allclose(mu, mu2)


def test_bad_options_raise_value_error():
    with pytest.raises(ValueError, match="preset"):
        build_generator("huge")
    with pytest.raises(ValueError, match="norm"):
        build_generator("tiny", norm="GN")
    with pytest.raises(ValueError, match="template"):
        build_generator("tiny", template="video")
    with pytest.raises(ValueError, match="dim"):
        build_template_vae("tiny", code_dim=0)


def test_reference_keys_map_by_prefix():
    g = build_generator("sdt")
    keys = set(g.state_dict())
    ref = ["module.netG.audio_encoder.specgram_encoder_2d.3.1.conv.weight",
           "module.netG.unet.e0.conv.weight", "module.netG.decoder.4.bias"]
    assert all(reference_key(k) in keys for k in ref)
    assert reference_key("module.clips_code") is None
    vae_keys = set(build_template_vae("sdt").state_dict())
    assert reference_key("module.ae.encoder.blocks.6.norm.running_var", "vae") in vae_keys
    assert reference_key("module.ae.decoder.d5.conv.weight", "vae") in vae_keys


def test_frame_energy_follows_loudness_at_the_frame_rate():
    from gesturegen import audio
    from gesturegen.train.models import frame_energy

    t = np.arange(2 * audio.SAMPLE_RATE) / audio.SAMPLE_RATE
    wave = (0.3 * np.sin(2 * np.pi * 220 * t)).astype(np.float32)
    wave[16000:16000 + 1067] = 0  # a 67 ms gap, one frame, 1 s in
    frames = audio.num_frames(len(wave))
    e = frame_energy(torch.from_numpy(audio.mel_spectrogram(wave))[None], frames)[0]
    assert e.shape == (2, frames) and torch.isfinite(e).all()
    gap = int(16533 * 15 / audio.SAMPLE_RATE)  # the frame at the gap's middle
    for channel in e:  # both dip at the gap, against the tone's frames around it
        assert channel[gap] < channel[gap - 4] - 0.2 and channel[gap] < channel[gap + 4] - 0.2
    assert e[1].max() == pytest.approx(1.0)  # the loudest frame is 1 in the relative channel
    quiet = frame_energy(torch.from_numpy(audio.mel_spectrogram(wave * 0.1))[None], frames)[0]
    assert float((quiet[0] - e[0]).mean()) < -0.1  # 20 dB down: the fixed-level one falls...
    torch.testing.assert_close(quiet[1], e[1], atol=2e-3, rtol=0)  # ...the relative one stays


def test_frame_energy_adds_one_zero_conv_and_nothing_else():
    plain, energy = build_generator("tiny"), build_generator("tiny", frame_energy=True)
    a, b = plain.state_dict(), energy.state_dict()
    assert set(b) - set(a) == {"energy_in.weight"}
    assert all(a[k].shape == b[k].shape for k in a)
    assert b["energy_in.weight"].shape == (a["unet.e0.conv.weight"].shape[0], 2, 3)
    assert float(b["energy_in.weight"].abs().max()) == 0  # unheard at first
    energy.load_state_dict({**a, "energy_in.weight": b["energy_in.weight"]})
    mel, code = torch.rand(1, 80, MEL_FRAMES), torch.randn(1, 32)
    with torch.no_grad():  # zero energy conv: the same poses as the model without it
        torch.testing.assert_close(energy.eval()(mel, 64, code), plain.eval()(mel, 64, code))
        energy.energy_in.weight.fill_(0.5)
        assert not torch.allclose(energy(mel, 64, code), plain(mel, 64, code))
