"""Guards on the torch side: which norm a 1-D block uses, a BN checkpoint imports as BN, the
data order, the LR schedule and template LR scale, bf16 rounding, which convs int8 quantizes,
and an export whose graph is off by 1e-3 is refused (last: the export is the slow part)."""

import copy
import re
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from gesturegen.train import build_generator, export  # noqa: E402
from gesturegen.train.import_sdt import generator_from_state, load_state_dict  # noqa: E402
from gesturegen.train.models import ConvNormAct  # noqa: E402
from test_train_fixtures import one_torch_thread, tiny_speaker  # noqa: E402,F401

DIM = 8
TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"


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


def test_lr_steps_down_at_90_and_98_percent_and_templates_keep_their_scale(tiny_speaker,
                                                                            tmp_path):
    from gesturegen.train.loop import train
    from gesturegen.train.runs import load_checkpoint, read_metrics
    from gesturegen.train.setup import TrainOptions

    run = tmp_path / "r"
    train(TrainOptions(data=tiny_speaker, out=str(run), preset="tiny", batch_size=4,
                       quiet=True, recipe="sdt-bp", steps=10, lr=1e-3, template_lr_scale=10.0))
    lrs = [m["lr"] for m in read_metrics(run) if "lr" in m]
    # Step k (1-based) runs at the LR of step index k - 1; marks at round(9.0) and round(9.8).
    assert lrs == pytest.approx([1e-3] * 9 + [1e-4])
    state = load_checkpoint(str(run / "checkpoints" / "last.pt"))
    groups = {k: v["param_groups"][0]["lr"] for k, v in state["optimizers"].items()}
    assert groups == pytest.approx({"model": 1e-4, "templates": 1e-3})  # templates x 10


def _bf16_values(model, name):
    init = next(i for i in model.graph.initializer if i.name == name + "_bf16")
    bits = np.frombuffer(init.raw_data, np.uint16).astype(np.uint32) << 16
    return bits.view(np.float32).reshape(tuple(init.dims))


def test_bf16_weights_are_rounded_to_nearest(tmp_path):
    import onnx
    from onnx import numpy_helper

    from gesturegen.train import quantize

    src = TINY / "generator.onnx"
    quantize._to_bf16(src, tmp_path / "g.onnx")
    before = {i.name: numpy_helper.to_array(i) for i in onnx.load(str(src)).graph.initializer}
    after = onnx.load(str(tmp_path / "g.onnx"))
    stored = [i.name[:-5] for i in after.graph.initializer if i.name.endswith("_bf16")]
    assert stored
    for name in stored:
        w, got = before[name].astype(np.float32), _bf16_values(after, name)
        # bf16 keeps 8 significant bits: a step is 2^(e - 7) for |w| in [2^e, 2^(e+1)).
        # Rounding is off by at most half a step; truncation would be off by up to a whole one.
        e = np.floor(np.log2(np.maximum(np.abs(w), 1e-30)))
        assert np.all(np.abs(got - w) <= 2.0 ** (e - 8)), name


def test_int8_leaves_the_first_conv_in_float(tmp_path):
    import onnx

    from gesturegen.config import ModelConfig
    from gesturegen.train import quantize

    cfg = ModelConfig.load(TINY / "model.json")
    dst = tmp_path / "int8.onnx"
    quantize.quantize_generator(TINY / "generator.onnx", dst, "int8", cfg)
    graph = onnx.load(str(dst)).graph
    made_by = {out: n.op_type for n in graph.node for out in n.output}
    # The policy of quantize.FP32_CONV2D: the leading Conv2d layers (the first sees the raw
    # power mel) and the 1D UNet stay float, the audio encoder's other Conv2d go int8.
    rank = {i.name: len(i.dims) for i in graph.initializer}
    kernel = {out: rank.get(n.input[0]) for n in graph.node if n.op_type == "DequantizeLinear"
              for out in n.output}
    convs = [n for n in graph.node if n.op_type == "Conv"]
    quantized = [made_by.get(n.input[1]) == "DequantizeLinear" for n in convs]
    conv2d = [rank.get(n.input[1], kernel.get(n.input[1])) == 4 for n in convs]
    q2d = [q for q, two_d in zip(quantized, conv2d) if two_d]
    k = min(quantize.FP32_CONV2D, len(q2d) - 1)
    assert not quantized[0] and not any(q2d[:k]) and all(q2d[k:]), quantized
    assert not any(q for q, two_d in zip(quantized, conv2d) if not two_d), quantized


def test_each_epoch_is_a_new_shuffle_of_distinct_clips():
    from gesturegen.train.loop import _Order

    order = _Order(n=12, batch=4, seed=0, rank=0, world=1)
    assert order.per_epoch == 3
    epochs = [torch.cat([order.batch_at(e * 3 + k) for k in range(3)]).tolist() for e in range(4)]
    assert all(sorted(e) == list(range(12)) for e in epochs)  # each clip once an epoch
    assert len({tuple(e) for e in epochs}) == 4  # and a new order every epoch
    again = _Order(n=12, batch=4, seed=0, rank=0, world=1)
    assert again.batch_at(7).tolist() == order.batch_at(7).tolist()  # a function of the step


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
    worst = float(re.search(r"by ([0-9.e+-]+)", str(err.value)).group(1))
    assert 5e-4 < worst < 2e-3  # the shift was measured, and it is what was refused
    assert not out.exists() and not list(tmp_path.glob(".bundle*"))  # nothing left behind
