"""Loss terms and the LR schedule, checked by hand on small numbers."""

import math

import pytest

torch = pytest.importorskip("torch")

from gesturegen.train.loop import _lr_factor, _Order  # noqa: E402
from gesturegen.train.recipes import template_kl  # noqa: E402
from gesturegen.train.setup import TrainOptions  # noqa: E402


def test_template_kl_of_batch_statistics():
    codes = torch.tensor([[1.0, 0.0], [3.0, 2.0]])  # mean (2, 1), unbiased var (2, 2)
    expect = 0.5 * ((-math.log(2) + 4 + 2 - 1) + (-math.log(2) + 1 + 2 - 1)) / 2
    assert float(template_kl(codes)) == pytest.approx(expect, rel=1e-6)
    assert template_kl(torch.zeros(4, 3)) is None  # zero init: skipped, as the reference
    frames = codes[:, :, None].expand(2, 2, 5)  # frame-wise codes pool their frames
    assert float(template_kl(frames)) == pytest.approx(
        float(template_kl(frames.permute(0, 2, 1).reshape(-1, 2))), rel=1e-6)


def test_multistep_schedule_follows_the_reference():
    epochs = TrainOptions(epochs=100)  # decays after epochs 90 and 98 (MultiStepLR [90, 98])
    f = [_lr_factor(e * 10, 1000, 10, epochs) for e in (0, 89, 90, 97, 98, 99)]
    assert f == pytest.approx([1, 1, 0.1, 0.1, 0.01, 0.01])
    assert _lr_factor(99, 100, 10, TrainOptions(epochs=10)) == pytest.approx(0.1)  # E-2 only
    steps = TrainOptions(steps=100)
    assert [_lr_factor(s, 100, 7, steps) for s in (89, 90, 98)] == pytest.approx([1, .1, .01])
    assert _lr_factor(99, 100, 7, TrainOptions(steps=100, lr_schedule="none")) == 1


def test_data_order_is_a_function_of_seed_and_epoch():
    a, b = _Order(10, 3, seed=1, rank=0, world=1), _Order(10, 3, seed=1, rank=0, world=1)
    assert a.per_epoch == 3  # drop_last
    assert [a.batch_at(s).tolist() for s in range(6)] == [b.batch_at(s).tolist()
                                                         for s in (0, 1, 2, 3, 4, 5)]
    epoch0 = sum((a.batch_at(s).tolist() for s in range(3)), [])
    assert len(set(epoch0)) == 9 and epoch0 != sum((a.batch_at(s).tolist()
                                                   for s in range(3, 6)), [])
    r0, r1 = _Order(10, 2, 1, 0, 2), _Order(10, 2, 1, 1, 2)  # two ranks: disjoint shards
    assert not set(r0.batch_at(0).tolist()) & set(r1.batch_at(0).tolist())


def test_vae_kl_weight_scales_only_the_kl_term():
    from gesturegen.train.models import build_template_vae
    from gesturegen.train.recipes import LAMBDA_VAE_KL, VAENet
    from gesturegen.train.setup import check_options

    torch.manual_seed(0)
    vae = build_template_vae("tiny", norm="BN", code_dim=4)
    poses = torch.randn(2, 64, 2, 121)
    out = VAENet(vae)(None, poses, None)
    default = VAENet(vae).losses(out, poses)[1]
    assert VAENet(vae).kl_weight == LAMBDA_VAE_KL  # the reference's weight unless asked
    light = VAENet(vae, kl_weight=0.01).losses(out, poses)[1]
    assert float(light["kl"]) == pytest.approx(float(default["kl"]))
    assert float(light["loss"]) == pytest.approx(float(light["l1"] + 0.01 * light["kl"]), rel=1e-6)
    for bad in (TrainOptions(recipe="vae", data="d", out="o", lr=1e-4, kl_weight=-1.0),
                TrainOptions(recipe="sdt-bp", data="d", out="o", lr=1e-4, kl_weight=0.01)):
        with pytest.raises(ValueError, match="--kl-weight"):
            check_options(bad)
    for bad in (TrainOptions(recipe="vae", data="d", out="o", lr=1e-4, vae_head="mlp"),
                TrainOptions(recipe="sdt-vae", data="d", out="o", lr=1e-4, vae_head="linear")):
        with pytest.raises(ValueError, match="--vae-head"):
            check_options(bad)


def test_mouth_loss_sees_only_the_lips_and_adds_its_weight():
    from gesturegen import skeleton
    from gesturegen.train.models import build_generator
    from gesturegen.train.recipes import GeneratorNet, mouth_l1
    from gesturegen.train.setup import check_options

    truth = torch.zeros(1, 4, 2, 121)
    off_lips = truth.clone()
    off_lips[..., :skeleton.MOUTH_121.start] = 5.0  # body, face outline, brows, nose, eyes
    off_lips[..., skeleton.MOUTH_121.stop:] = 5.0  # hands
    assert float(mouth_l1(off_lips, truth)) == 0.0
    open_mouth = truth.clone()
    open_mouth[:, :, 1, skeleton.LIP_LOWER] = 2.0  # one lip point, y, in all 4 frames
    assert float(mouth_l1(open_mouth, truth)) == pytest.approx(2.0 / 40)  # of 20 points x 2

    torch.manual_seed(0)
    gen = build_generator("tiny", template_dim=4)
    mel, poses = torch.randn(2, 64, 64), torch.randn(2, 64, 2, 121)
    plain = GeneratorNet(gen, 2, "bp")
    out = plain(mel, poses, torch.tensor([0, 1]))
    base = plain.losses(out, poses)[1]
    weighted = GeneratorNet(gen, 2, "bp", lambda_mouth=3.0).losses(out, poses)[1]
    assert "mouth" not in base
    assert float(weighted["loss"]) == pytest.approx(
        float(base["loss"]) + 3.0 * float(weighted["mouth"]), rel=1e-6)
    with pytest.raises(ValueError, match="--mouth-loss"):
        check_options(TrainOptions(recipe="sdt-bp", data="d", out="o", lr=1e-4, mouth_loss=-1.0))


def test_energy_loss_is_blind_to_timing_and_asks_for_the_motion():
    from gesturegen.train.recipes import _smooth_time, energy_l1, motion_l1

    # period 20: the 60 frames the smoothing keeps hold three whole periods
    wave = torch.sin(2 * math.pi * torch.arange(69, dtype=torch.float32) / 20)
    truth = wave[None, :64, None, None].expand(1, 64, 2, 121)
    late = wave[None, 5:, None, None].expand(1, 64, 2, 121)  # a quarter period late
    still = torch.zeros_like(truth)
    # the same three periods: equal spread, speeds within an edge frame's difference
    assert float(energy_l1(late, truth)) < 0.01 * float(energy_l1(still, truth))
    assert float(motion_l1(late, truth)) > 0.1  # the velocity L1 punishes the timing
    smooth = _smooth_time(truth)  # the statistics are of smoothed trajectories
    speed = (smooth[:, 1:] - smooth[:, :-1]).abs().mean()
    assert float(energy_l1(still, truth)) == pytest.approx(
        float(smooth.std(dim=1).mean() + speed), rel=1e-5)
    # half the amplitude: half of each statistic is missing
    assert float(energy_l1(truth / 2, truth)) == pytest.approx(
        float(energy_l1(still, truth)) / 2, rel=1e-5)


def _two_wrists(left: torch.Tensor, right: torch.Tensor) -> torch.Tensor:
    """(1, F, 2, 121) poses whose wrists follow `left` and `right` (F,) in x and y."""
    from gesturegen import skeleton

    poses = torch.zeros(1, len(left), 2, 121)
    poses[0, :, :, skeleton.HAND_ROOT_LEFT] = left[:, None]
    poses[0, :, :, skeleton.HAND_ROOT_RIGHT] = right[:, None]
    return poses


def test_coupling_loss_asks_for_independent_hands_at_any_amount_of_motion():
    from gesturegen.train.recipes import COUPLING_LAG, coupling_l1

    t = torch.arange(65, dtype=torch.float32)
    a, b = torch.sin(2 * math.pi * t / 16), torch.sin(2 * math.pi * t / 11 + 1.0)
    truth = _two_wrists(a, b)
    lag = COUPLING_LAG
    va, vb = a[lag:] - a[:-lag], b[lag:] - b[:-lag]
    r_true = float(torch.corrcoef(torch.stack([va, vb]))[0, 1])
    together = _two_wrists(a, a)  # both hands rise and fall as one: r = 1
    # (within CORR_EPS: r of these displacements reads 0.999 for 1)
    assert float(coupling_l1(together, truth)) == pytest.approx(1 - r_true, abs=3e-3)
    assert float(coupling_l1(truth, truth)) == pytest.approx(0.0, abs=1e-6)
    # blind to scale: a hand three times as busy, or a shifted one, costs the same
    assert float(coupling_l1(_two_wrists(3 * a, a + 5), truth)) == pytest.approx(
        float(coupling_l1(together, truth)), abs=3e-3)
    # a still hand has r 0, and the loss stays finite
    still = _two_wrists(a, torch.zeros_like(a))
    assert float(coupling_l1(still, truth)) == pytest.approx(abs(r_true), abs=1e-3)
    # independent jitter barely decouples the hands over COUPLING_LAG frames
    jitter = 0.2 * torch.randn(len(t), generator=torch.Generator().manual_seed(0))
    assert float(coupling_l1(_two_wrists(a, a + jitter), truth)) > 0.9 * float(
        coupling_l1(together, truth))
    # the gradient of coupled hands points at decoupling them
    pred = together.clone().requires_grad_(True)
    coupling_l1(pred, _two_wrists(a, -a)).backward()  # truth: the hands in opposition
    assert torch.isfinite(pred.grad).all() and float(pred.grad.abs().sum()) > 0


def test_speed_loss_compares_speed_distributions_not_timing():
    from gesturegen import skeleton
    from gesturegen.train.recipes import _smooth_time, energy_l1, speed_l1

    t = torch.arange(64, dtype=torch.float32)
    torch.manual_seed(0)
    truth = torch.cumsum(torch.randn(1, 64, 2, 121), dim=1)  # a random walk: uneven speeds
    backwards = truth.flip(1)  # the same speeds in the other order (the smoothing is symmetric)
    assert float(speed_l1(backwards, truth)) < 1e-5 < float((backwards - truth).abs().mean())
    still = torch.zeros_like(truth)
    keep = torch.ones(121, dtype=torch.bool)
    keep[skeleton.MOUTH_121] = False
    smooth = _smooth_time(truth[..., keep])
    speeds = (smooth[:, 1:] - smooth[:, :-1]).abs()
    assert float(speed_l1(still, truth)) == pytest.approx(float(speeds.mean()), rel=1e-5)
    # steady motion at the truth's mean speed meets energy's speed term but not this one:
    # bursts of strokes and holds against a constant drift of the same mean speed
    bursts = (torch.sin(2 * math.pi * t / 16).clamp(min=0) ** 4)[None, :, None, None]
    strokes = torch.cumsum(bursts, dim=1).expand(1, 64, 2, 121)
    drift = t[None, :, None, None].expand(1, 64, 2, 121) * float(bursts.mean())
    assert float(speed_l1(drift, strokes)) > 0.2 * float(speed_l1(torch.zeros_like(drift), strokes))
    pred = (0.1 * truth).requires_grad_(True)  # too slow: the loss asks for more speed
    speed_l1(pred, truth).backward()
    step = pred.detach() - 0.1 * pred.grad / pred.grad.abs().max()
    assert float(speed_l1(step, truth)) < float(speed_l1(pred.detach(), truth))


def test_timing_loss_asks_when_the_wrists_move_at_any_amount_of_motion():
    from gesturegen.train.recipes import energy_l1, timing_corr

    t = torch.arange(64, dtype=torch.float32)
    # a stroke (a smooth step of 3 units over ~8 frames) early in the clip, and the same late
    stroke = lambda at: 3 * torch.sigmoid((t - at) / 2)  # noqa: E731
    truth, late = _two_wrists(stroke(16), stroke(16)), _two_wrists(stroke(44), stroke(44))
    # (not 0: CORR_EPS in the r's denominator is 0.5 % of this stroke's speed variance)
    assert float(timing_corr(truth, truth)) < 0.01
    # blind to scale: the same stroke a third as large is as well timed ...
    assert float(timing_corr(truth / 3, truth)) < 0.02
    # ... and the same motion at another time is worse than none (its bump is where the
    # truth's wrists are still: r < 0), which energy's speed term barely sees
    still = torch.zeros_like(truth)
    assert float(timing_corr(still, truth)) == pytest.approx(1.0, abs=1e-3)
    assert float(timing_corr(late, truth)) > 1.1
    assert float(energy_l1(late, truth)) < float(energy_l1(still, truth))
    # hand-checked: the right wrist timed as the truth's (r = 1), the left still (r = 0)
    half = _two_wrists(torch.zeros(64), 2 * stroke(16))
    assert float(timing_corr(half, truth)) == pytest.approx(0.5, abs=0.01)
    # only the wrists count: moving every other point changes nothing
    others = truth.clone()
    others[..., :3] += t[None, :, None, None]
    assert float(timing_corr(others, truth)) < 0.01 < float(energy_l1(others, truth))
    # a still wrist has a finite gradient ...
    pred = still.clone().requires_grad_(True)
    timing_corr(pred, truth).backward()
    assert torch.isfinite(pred.grad).all()
    # ... and a late stroke is pulled towards the truth's time: a small step lowers the loss
    pred = late.clone().requires_grad_(True)
    timing_corr(pred, truth).backward()
    step = pred.detach() - 0.05 * pred.grad / pred.grad.abs().max()
    assert float(timing_corr(step, truth)) < float(timing_corr(late, truth))


def test_energy_loss_leaves_the_lips_to_the_speech():
    from gesturegen import skeleton
    from gesturegen.train.recipes import energy_l1

    truth = torch.zeros(1, 64, 2, 121)
    syllables = (torch.arange(64) % 8 < 4).float()[:, None]  # open 4 frames, shut 4
    truth[0, :, 1, skeleton.MOUTH_121] = syllables
    assert float(energy_l1(torch.zeros_like(truth), truth)) == 0.0
    truth[0, :, 1, skeleton.MOUTH_121.start - 1] = syllables[:, 0]  # a point beside the lips
    assert float(energy_l1(torch.zeros_like(truth), truth)) > 0.0


def test_energy_loss_does_not_ask_for_frame_to_frame_jitter():
    """A detector's jitter in the ground truth is not motion a model should copy: the slow
    motion alone meets the loss nearly as well as the truth itself, far better than no
    motion, and the same jitter added to the prediction does not lower the loss."""
    from gesturegen.train.recipes import energy_l1

    t = torch.arange(64, dtype=torch.float32)
    slow = torch.sin(2 * math.pi * t / 20)[None, :, None, None].expand(1, 64, 2, 121)
    rng = torch.Generator().manual_seed(0)
    truth = slow + 0.15 * torch.randn(1, 64, 2, 121, generator=rng)
    copied_jitter = slow + 0.15 * torch.randn(1, 64, 2, 121, generator=rng)
    assert float(energy_l1(slow, truth)) < 0.1 * float(energy_l1(torch.zeros_like(truth), truth))
    assert float(energy_l1(copied_jitter, truth)) > 0.5 * float(energy_l1(slow, truth))


def test_template_noise_blurs_only_fixed_templates_by_their_spread():
    from gesturegen.train.models import build_generator
    from gesturegen.train.recipes import GeneratorNet
    from gesturegen.train.setup import check_options

    torch.manual_seed(0)
    fixed = torch.randn(6, 4) * torch.tensor([1.0, 2.0, 0.5, 3.0])
    net = GeneratorNet(build_generator("tiny", template_dim=4), 6, "vae", fixed.numpy(),
                       template_noise=0.5)
    mel, poses, idx = torch.randn(2, 80, 427), torch.zeros(2, 64, 2, 121), torch.tensor([1, 4])
    eps = torch.randn(2, 4)
    _, code = net(mel, poses, idx, eps)
    torch.testing.assert_close(code, fixed[idx] + 0.5 * fixed.std(dim=0) * eps)
    _, clean = net(mel, poses, idx)  # no noise drawn (validation, export): the template itself
    torch.testing.assert_close(clean, fixed[idx])
    for bad in (TrainOptions(recipe="sdt-vae", data="d", out="o", lr=1e-4, template_noise=-0.1),
                TrainOptions(recipe="sdt-bp", data="d", out="o", lr=1e-4, template_noise=0.5)):
        with pytest.raises(ValueError, match="--template-noise"):
            check_options(bad)


def test_lip_gap_loss_weighs_the_opening_not_where_the_mouth_is():
    from gesturegen.skeleton import INNER_LOWER_121, INNER_UPPER_121
    from gesturegen.train.recipes import lip_gap_l1, mouth_l1

    torch.manual_seed(0)
    truth = torch.randn(2, 16, 2, 121)
    moved = truth.clone()
    moved[..., 9 + 48:9 + 68] += 0.7  # the whole mouth shifted, its opening unchanged
    assert float(lip_gap_l1(moved, truth)) < 1e-6 < float(mouth_l1(moved, truth))
    opened = truth.clone()
    opened[:, :, 1, INNER_LOWER_121] += 0.4  # the lower inner lip 0.4 lower in every frame
    # only y changes, by 0.4, in 3 of the 2 x 3 (x, y) x pairs: mean 0.4 / 2
    assert float(lip_gap_l1(opened, truth)) == pytest.approx(0.2, rel=1e-5)
    assert sorted(INNER_UPPER_121 + INNER_LOWER_121) == list(range(9 + 61, 9 + 64)) + list(
        range(9 + 65, 9 + 68))  # OpenPose face 61-63 and 65-67, the corners 60 and 64 left out
    pred = opened.clone().requires_grad_(True)
    lip_gap_l1(pred, truth).backward()  # the gradient closes the opening it added
    assert float(pred.grad[:, :, 1, INNER_LOWER_121].sum()) > 0
    assert float(pred.grad[:, :, 1, INNER_UPPER_121].sum()) < 0


def test_pixel_weights_count_the_pixels_each_number_moves():
    from gesturegen import skeleton
    from gesturegen.train.recipes import pixel_weights

    std = torch.full((2, 121), 2.0).numpy()
    std[:, 0] = 6.0  # a point that moves three times as far per normalised unit
    w = pixel_weights(std, hierarchical=True).numpy()
    # carried points: 121 + 21 + 21 (each wrist's hand) + 69 (the face's other points)
    raw_sum = 2 * (2.0 * (121 + 21 + 21 + 69) + 4.0)  # x and y; point 0 adds 6 - 2
    scale = w.size / raw_sum
    assert w.mean() == pytest.approx(1.0)
    assert w[0, skeleton.HAND_ROOT_LEFT] == pytest.approx(2.0 * 22 * scale)
    assert w[1, skeleton.HAND_ROOT_RIGHT] == pytest.approx(2.0 * 22 * scale)
    assert w[0, skeleton.HEAD_ROOT] == pytest.approx(2.0 * 70 * scale)
    assert w[0, 0] == pytest.approx(6.0 * scale)
    assert w[0, skeleton.HAND_LEFT_121.start] == pytest.approx(2.0 * scale)  # a finger point
    flat = pixel_weights(std, hierarchical=False).numpy()  # the global form carries nothing
    assert flat[0, 0] / flat[0, 1] == pytest.approx(3.0) and flat[0, 3] == flat[0, 1]


def test_pixel_pose_loss_weighs_each_numbers_error():
    from gesturegen.train.models import build_generator, build_template_vae
    from gesturegen.train.recipes import GeneratorNet, VAENet
    from gesturegen.train.setup import check_options

    torch.manual_seed(0)
    vae = build_template_vae("tiny", norm="BN", code_dim=4)
    poses = torch.randn(2, 64, 2, 121)
    weights = torch.rand(2, 121)
    out = VAENet(vae)(None, poses, None)
    plain = VAENet(vae).losses(out, poses)[1]
    weighted = VAENet(vae, weights=weights).losses(out, poses)[1]
    err = (out[0] - poses).abs()
    assert float(plain["l1"]) == pytest.approx(float(err.mean()), rel=1e-6)
    assert float(weighted["l1"]) == pytest.approx(float((err * weights).mean()), rel=1e-6)
    assert float(weighted["kl"]) == pytest.approx(float(plain["kl"]))
    gen = GeneratorNet(build_generator("tiny", template_dim=4), 2, "bp", weights=weights)
    pred = gen(torch.randn(2, 80, 427), poses, torch.tensor([0, 1]))
    err = (pred[0].float() - poses).abs()
    assert float(gen.losses(pred, poses)[1]["l1"]) == pytest.approx(
        float((err * weights).mean()), rel=1e-6)
    for bad in (TrainOptions(recipe="vae", data="d", out="o", lr=1e-4, pose_loss="l2"),
                TrainOptions(recipe="s2g", data="d", out="o", lr=1e-4, pose_loss="pixel")):
        with pytest.raises(ValueError, match="--pose-loss"):
            check_options(bad)
