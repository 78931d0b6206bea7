"""The SDT generator and template VAE: paper-size parameter counts, shapes, norms, presets."""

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
