"""The Speech2Gesture pose-sequence discriminator on frame differences and its LSGAN step.

As the reference's PoseSequenceDiscriminator (LeakyReLU on). With MOTION on (its S2G
config, our default) the (B, F, 2, 121) poses become (B, F-1, 242) frame differences; with
MOTION off (`--gan-on pose`) it judges the (B, F, 242) poses themselves. Then conv1d 242->256 (k4 s2) -> 512 (k4 s2)
-> 1024 (k3) with BatchNorm and LeakyReLU(0.2), and a k3 conv with bias to one score per
time step. LSGAN: the generator adds `weight * MSE(D(fake), 1)`; the discriminator minimises
`weight * [MSE(D(real), 1) + MSE(D(fake), 0)]` with its own Adam, one step after each
generator step on the same batch (the fake as the generator made it before its step).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from gesturegen.train.models import POSE_CHANNELS, ConvNormAct, get_preset
from gesturegen.train.options import GAN_INPUTS


class MotionDiscriminator(nn.Module):
    """(B, F, 2, 121) poses -> (B, ~F/4) LSGAN scores of their frame-to-frame motion (or,
    on="pose", of the poses themselves)."""

    def __init__(self, preset="sdt", on: str = "motion"):
        super().__init__()
        if on not in GAN_INPUTS:
            raise ValueError(f"the discriminator judges one of {', '.join(GAN_INPUTS)}, not {on!r}")
        self.on = on
        p = get_preset(preset)
        c256, c512, c1024 = p.ch(256), p.ch(512), p.ch(1024)
        self.seq = nn.Sequential(
            ConvNormAct(POSE_CHANNELS, c256, "BN", downsample=True),
            ConvNormAct(c256, c512, "BN", downsample=True),
            ConvNormAct(c512, c1024, "BN"),
            nn.Conv1d(c1024, 1, kernel_size=3, stride=1, padding=1, bias=True),
        )

    def forward(self, poses):
        x = poses[:, 1:] - poses[:, :-1] if self.on == "motion" else poses
        x = x.reshape(x.shape[0], x.shape[1], POSE_CHANNELS).permute(0, 2, 1)
        return self.seq(x).squeeze(1)


def _lsgan(scores, target: float):
    return F.mse_loss(scores, torch.full_like(scores, target))


class MotionGAN:
    """The discriminator, its Adam and the weight: the generator's term and D's own step."""

    def __init__(self, preset, weight: float, lr: float, device, on: str = "motion"):
        self.weight = float(weight)
        self.lr = float(lr)
        self.net = MotionDiscriminator(preset, on).to(device)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=lr)

    def generator_loss(self, fake):
        """`weight * MSE(D(fake), 1)`, to add to the generator's loss (gradients flow to G)."""
        return self.weight * _lsgan(self.net(fake.float()), 1.0)

    def step(self, real, fake, lr_factor: float = 1.0) -> dict:
        """One discriminator step on this batch; `fake` is detached here."""
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr * lr_factor
        score_real = self.net(real.float())
        score_fake = self.net(fake.detach().float())
        loss = self.weight * (_lsgan(score_real, 1.0) + _lsgan(score_fake, 0.0))
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        _average_gradients(self.net)
        self.optimizer.step()
        return {"d_gan": loss.detach(), "d_real": score_real.detach().mean(),
                "d_fake": score_fake.detach().mean()}

    def state_dict(self) -> dict:
        return {"model": self.net.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])


def _average_gradients(net: nn.Module) -> None:
    """Under torchrun the discriminator is not DDP-wrapped: average its gradients by hand so
    every rank takes the same step."""
    if not (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return
    world = torch.distributed.get_world_size()
    for p in net.parameters():
        if p.grad is not None:
            torch.distributed.all_reduce(p.grad)
            p.grad /= world
