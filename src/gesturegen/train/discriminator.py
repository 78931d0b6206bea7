"""The Speech2Gesture pose-sequence discriminator on frame differences and its LSGAN step.

As the reference's PoseSequenceDiscriminator (LeakyReLU on). With MOTION on (its S2G
config, our default) the (B, F, 2, 121) poses become (B, F-1, 242) frame differences; with
MOTION off (`--gan-on pose`) it judges the (B, F, 242) poses themselves. Then conv1d 242->256 (k4 s2) -> 512 (k4 s2)
-> 1024 (k3) with BatchNorm and LeakyReLU(0.2), and a k3 conv with bias to one score per
time step. LSGAN: the generator adds `weight * MSE(D(fake), 1)`; the discriminator minimises
`weight * [MSE(D(real), 1) + MSE(D(fake), 0)]` with its own Adam, one step after each
generator step on the same batch (the fake as the generator made it before its step).

With HEARS on (`--gan-audio`, a gesturegen addition) the discriminator is conditional: beside
each frame's poses (or motion) it gets the clip's loudness and onsets at the frame rate
(``audio_cues``), real and fake alike, so it can tell motion whose speed dips miss the onsets
from the speaker's. The unconditional one cannot: an L1-hedged take
with the right speeds but beats in the wrong places is as real to it as the data. Given only
real and fake, it learned to leave the audio unheard (its scores of real clips were the same
with their own audio and another's), so it also sees, as a third kind to score 0, the real
motion against its own audio shifted circularly by 0.5 s or more (a matching-aware
discriminator, as Reed et al. 2016's GAN-CLS; the shift is the beat score's own chance
model): what tells it apart is the timing alone. Shown the whole pose, it found the timing in
the lips (with the arms and hands held still it still told own audio from shifted, 0.94
against 0.04; with the face still, 0.33 against 0.23), which the generator already syncs, and
so taught the gestures nothing: hearing, it sees the arms and hands only (BODY_POINTS).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from gesturegen.skeleton import FACE_121
from gesturegen.train.models import (ENERGY_CHANNELS, ENERGY_SMOOTH, NUM_LANDMARKS,
                                     POSE_CHANNELS, ConvNormAct, frame_energy, get_preset)
from gesturegen.train.options import GAN_INPUTS

AUDIO_CUES = ENERGY_CHANNELS + 1  # the frame energy's two loudness channels and the onsets
ONSET_GAIN = 10.0  # a syllable onset's rise of the relative loudness (0.05-0.2 a step) to ~1
# The landmarks a hearing discriminator sees: nose, shoulders, elbows, wrists, eyes and both
# hands; not the 70 face points, whose lips carry the timing on their own.
BODY_POINTS = [i for i in range(NUM_LANDMARKS) if not FACE_121.start <= i < FACE_121.stop]
MISMATCH_MIN_SHIFT = 50  # mel steps (0.5 s): the shortest shift of a mismatched soundtrack


def audio_cues(mel, num_frames: int):
    """(B, 80, T) power mel -> (B, 3, F): the generator's frame energy (level, relative to
    the loudest frame) and the onsets: the relative loudness's largest rise from one mel step
    to the next within about a frame (the synthetic speakers' beats land on such rises)."""
    loud = frame_energy(mel, mel.shape[-1])[:, 1:]  # relative loudness at the mel rate
    rise = F.pad(F.relu(loud[..., 1:] - loud[..., :-1]), (1, 0))
    rise = F.max_pool1d(rise, ENERGY_SMOOTH, stride=1, padding=ENERGY_SMOOTH // 2)
    onsets = ONSET_GAIN * F.interpolate(rise, size=num_frames, mode="linear")
    return torch.cat([frame_energy(mel, num_frames), onsets], dim=1)


class MotionDiscriminator(nn.Module):
    """(B, F, 2, 121) poses [, (B, 80, T) mel when it hears] -> (B, ~F/4) LSGAN scores of
    their frame-to-frame motion (or, on="pose", of the poses themselves)."""

    def __init__(self, preset="sdt", on: str = "motion", hears: bool = False):
        super().__init__()
        if on not in GAN_INPUTS:
            raise ValueError(f"the discriminator judges one of {', '.join(GAN_INPUTS)}, not {on!r}")
        self.on, self.hears = on, bool(hears)
        p = get_preset(preset)
        c256, c512, c1024 = p.ch(256), p.ch(512), p.ch(1024)
        inputs = 2 * len(BODY_POINTS) + AUDIO_CUES if self.hears else POSE_CHANNELS
        self.seq = nn.Sequential(
            ConvNormAct(inputs, c256, "BN", downsample=True),
            ConvNormAct(c256, c512, "BN", downsample=True),
            ConvNormAct(c512, c1024, "BN"),
            nn.Conv1d(c1024, 1, kernel_size=3, stride=1, padding=1, bias=True),
        )

    def forward(self, poses, mel=None):
        x = poses[:, 1:] - poses[:, :-1] if self.on == "motion" else poses
        if self.hears:
            x = x[..., BODY_POINTS]
        x = x.reshape(x.shape[0], x.shape[1], -1).permute(0, 2, 1)
        if self.hears:
            if mel is None:
                raise ValueError("this discriminator hears the audio: give it the mel")
            cues = audio_cues(mel.float(), poses.shape[1])
            # a frame difference goes with the frame it arrives at
            x = torch.cat([x, cues[..., 1:] if self.on == "motion" else cues], dim=1)
        return self.seq(x).squeeze(1)


def _lsgan(scores, target: float):
    return F.mse_loss(scores, torch.full_like(scores, target))


class MotionGAN:
    """The discriminator, its Adam and the weight: the generator's term and D's own step."""

    def __init__(self, preset, weight: float, lr: float, device, on: str = "motion",
                 hears: bool = False):
        self.weight = float(weight)
        self.lr = float(lr)
        self.net = MotionDiscriminator(preset, on, hears).to(device)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=lr)
        self.steps = 0  # D steps taken: seeds the mismatched soundtracks' shifts (resumable)

    def generator_loss(self, fake, mel=None):
        """`weight * MSE(D(fake), 1)`, to add to the generator's loss (gradients flow to G)."""
        return self.weight * _lsgan(self.net(fake.float(), mel), 1.0)

    def step(self, real, fake, mel=None, lr_factor: float = 1.0) -> dict:
        """One discriminator step on this batch; `fake` is detached here."""
        for group in self.optimizer.param_groups:
            group["lr"] = self.lr * lr_factor
        score_real = self.net(real.float(), mel)
        score_fake = self.net(fake.detach().float(), mel)
        loss = _lsgan(score_real, 1.0) + _lsgan(score_fake, 0.0)
        logs = {}
        if self.net.hears:
            score_shifted = self.net(real.float(), shifted_soundtracks(mel, self.steps))
            loss = loss + _lsgan(score_shifted, 0.0)
            logs["d_shifted"] = score_shifted.detach().mean()
        loss = self.weight * loss
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        _average_gradients(self.net)
        self.optimizer.step()
        self.steps += 1
        return {"d_gan": loss.detach(), "d_real": score_real.detach().mean(),
                "d_fake": score_fake.detach().mean(), **logs}

    def state_dict(self) -> dict:
        return {"model": self.net.state_dict(), "optimizer": self.optimizer.state_dict(),
                "steps": self.steps}

    def load_state_dict(self, state: dict) -> None:
        self.net.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.steps = int(state.get("steps", 0))


def shifted_soundtracks(mel, seed: int):
    """Each clip's mel rolled circularly in time by its own shift of MISMATCH_MIN_SHIFT steps
    or more from either end (the clip's own sound, out of step with its motion)."""
    steps = mel.shape[-1]
    if steps <= 2 * MISMATCH_MIN_SHIFT:
        raise ValueError(f"--gan-audio: clips of {steps} mel steps are too short to shift "
                         f"their audio by {MISMATCH_MIN_SHIFT} steps each way")
    g = torch.Generator().manual_seed(int(seed))
    shifts = torch.randint(MISMATCH_MIN_SHIFT, steps - MISMATCH_MIN_SHIFT + 1, (len(mel),),
                           generator=g)
    return torch.stack([m.roll(int(k), dims=-1) for m, k in zip(mel, shifts)])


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
