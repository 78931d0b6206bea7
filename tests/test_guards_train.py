"""Guards on the torch side: which norm a 1-D block uses, a BN checkpoint imports as BN, and
an export whose graph is off by 1e-3 is refused."""

import copy

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from gesturegen.train import build_generator, export  # noqa: E402
from gesturegen.train.import_sdt import generator_from_state, load_state_dict  # noqa: E402
from gesturegen.train.models import ConvNormAct  # noqa: E402

DIM = 8


def _blocks(module):
    return [m for m in module.modules() if isinstance(m, ConvNormAct)]


@pytest.mark.parametrize("norm, axis", [("IN*", 1), ("IN", 2)])
def test_1d_blocks_normalise_over_the_right_axis(norm, axis):
    """IN* normalises the channels at each time step; IN each channel over time."""
    gen = build_generator("tiny", template_dim=DIM, norm=norm).eval()
    one_d = _blocks(gen.unet) + _blocks(gen.decoder)
    assert one_d
    torch.manual_seed(0)
    for blk in one_d:
        ch = blk.conv.out_channels
        x = torch.randn(2, ch, 40) * 3 + torch.linspace(-2, 2, 40)  # offsets along both axes
        y = blk.norm(x)
        assert torch.allclose(y.mean(dim=axis), torch.zeros(()), atol=1e-4), (norm, blk)
        assert torch.allclose(y.var(dim=axis, unbiased=False), torch.ones(()), atol=1e-2)
        other = 3 - axis
        assert y.mean(dim=other).abs().max() > 0.1  # and not over the other axis as well
    for blk in _blocks(gen.audio_encoder):  # the 2-D encoder uses InstanceNorm2d for both
        assert isinstance(blk.norm, torch.nn.InstanceNorm2d)


def test_a_batchnorm_generator_imports_as_batchnorm(tmp_path):
    torch.manual_seed(2)
    gen = build_generator("tiny", template_dim=DIM, norm="BN")
    with torch.no_grad():  # running statistics that differ from the defaults
        for m in gen.modules():
            if isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
                m.running_mean.uniform_(-0.5, 0.5)
                m.running_var.uniform_(0.5, 2.0)
    gen.eval()
    ckpt = tmp_path / "bn.pth"
    sd = {f"module.netG.{k}": v for k, v in gen.state_dict().items()}
    torch.save({"model_state_dict": sd}, ckpt)
    got, templates = generator_from_state(load_state_dict(ckpt), ckpt)
    assert got.norm == "BN" and templates is None
    mel = torch.rand(1, 80, 200)
    tpl = torch.randn(1, DIM)
    with torch.no_grad():
        torch.testing.assert_close(got(mel, 64, tpl), gen(mel, 64, tpl))


def test_export_refuses_a_graph_off_by_1e_3(tmp_path, monkeypatch):
    from gesturegen.config import ModelConfig

    torch.manual_seed(0)
    gen = build_generator("tiny", template_dim=DIM).eval()
    real_export = export.export_generator

    def export_shifted(generator, path):  # the graph written is the model + 1e-3 everywhere
        shifted = copy.deepcopy(generator)
        with torch.no_grad():
            shifted.decoder[-1].bias.add_(1e-3)  # the 1x1 head to the 242 pose channels
        real_export(shifted, path)

    monkeypatch.setattr(export, "export_generator", export_shifted)
    cfg = ModelConfig(name="shifted", mean=[0.0] * 242, std=[1.0] * 242, template_kind="bp",
                      template_dim=DIM, preset="tiny")
    out = tmp_path / "bundle"
    with pytest.raises(RuntimeError, match="parity check failed") as err:
        export.write_bundle(out, gen, cfg, templates=np.zeros((2, DIM)))
    worst = float(str(err.value).split("by ")[1].split(" ")[0])
    assert 5e-4 < worst < 2e-3  # the shift was measured, and it is what was refused
    assert not out.exists() and not list(tmp_path.glob(".bundle*"))  # nothing left behind
