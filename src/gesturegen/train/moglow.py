"""MoGlow (Alexanderson et al. 2020) as a recipe: a Glow over each frame's pose, conditioned
on the previous poses and a window of audio, trained by likelihood, sampled autoregressively.

As StyleGestures' hparams: K = 16 flow steps, each ActNorm -> invertible 1x1 (LU) -> affine
coupling whose network is a 2-layer LSTM (hidden 512) with a zero-initialised output layer
and scale = sigmoid(s + 2); 5 frames of pose context with dropout 0.4; Adam at 1.5e-3 with a
Noam warm-up (3000 steps, floor 0.1x); gradients clipped at 5 (value) and 100 (norm). Ours:
15 fps, so the audio window is 5 frames past, the current one and 15 future (1 s, as their 20
at 20 fps); the audio features are the Audio2Body MFCC front end on the power mel; dropout
zeroes whole context frames (zero is the mean pose); the warm-up is at most a tenth of the
run; sampling starts from the mean pose.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from gesturegen.train.audio2body import N_MFCC, BaselineNet, MFCCFrontEnd
from gesturegen.train.models import NUM_LANDMARKS, POSE_CHANNELS, get_preset

K_STEPS = 16  # flow steps (StyleGestures Glow.K)
HIDDEN = 512  # coupling LSTM units at paper size (Glow.hidden_channels)
LSTM_LAYERS = 2  # (Glow.num_layers)
POSE_CONTEXT = 5  # previous frames the flow is conditioned on (Data.seqlen)
AUDIO_PAST, AUDIO_FUTURE = 5, 15  # audio frames before / after the current one
POSE_DROPOUT = 0.4  # probability a context frame is zeroed in training (Data.dropout)
WARMUP_STEPS = 3000  # Noam warm-up (Optim.Schedule.warmup_steps)
LR_FLOOR = 0.1  # the schedule's minimum, 1.5e-4 of 1.5e-3
CLIP_VALUE, CLIP_NORM = 5.0, 100.0  # Train.max_grad_clip, Train.max_grad_norm
SCALE_OFFSET = 2.0  # scale = sigmoid(s + 2): starts near 0.88, never 0
HALF = POSE_CHANNELS // 2  # 121 channels pass through each coupling unchanged
COND_DIM = POSE_CONTEXT * POSE_CHANNELS + (AUDIO_PAST + 1 + AUDIO_FUTURE) * N_MFCC
LOG_2PI = math.log(2 * math.pi)


class ActNorm(nn.Module):
    """y = (x + bias) * exp(logs), per channel; initialised from the first training batch."""

    def __init__(self, ch: int):
        super().__init__()
        self.bias = nn.Parameter(torch.zeros(ch))
        self.logs = nn.Parameter(torch.zeros(ch))
        self.register_buffer("initialized", torch.tensor(0, dtype=torch.uint8))

    def forward(self, x):
        if self.training and not bool(self.initialized):
            with torch.no_grad():  # Glow's data-dependent init: zero mean, unit variance
                flat = x.reshape(-1, x.shape[-1])
                self.bias.copy_(-flat.mean(0))
                self.logs.copy_(-torch.log(flat.std(0) + 1e-6))
                self.initialized.fill_(1)
        return (x + self.bias) * torch.exp(self.logs), self.logs.sum()

    def reverse(self, y):
        return y * torch.exp(-self.logs) - self.bias


class InvConvLU(nn.Module):
    """Invertible 1x1 conv W = P L (U + diag(sign * exp(log_s))), from a random rotation."""

    def __init__(self, ch: int):
        super().__init__()
        w = torch.linalg.qr(torch.randn(ch, ch))[0]
        p, lower, upper = torch.linalg.lu(w)
        s = torch.diagonal(upper)
        self.register_buffer("p", p)
        self.register_buffer("sign_s", torch.sign(s))
        self.register_buffer("l_mask", torch.tril(torch.ones(ch, ch), -1))
        self.lower = nn.Parameter(lower)
        self.upper = nn.Parameter(torch.triu(upper, 1))
        self.log_s = nn.Parameter(torch.log(torch.abs(s)))

    def weight(self):
        lower = self.lower * self.l_mask + torch.eye(self.l_mask.shape[0], device=self.p.device)
        upper = self.upper * self.l_mask.t() + torch.diag(self.sign_s * torch.exp(self.log_s))
        return self.p @ lower @ upper

    def forward(self, x):
        return x @ self.weight().t(), self.log_s.sum()

    def inverse_weight(self):
        return torch.linalg.inv(self.weight().double()).float()


class Coupling(nn.Module):
    """Affine coupling: the second half moves by (shift, scale) the LSTM reads from the first
    half and the condition; its output layer starts at zero (the identity up to the scale)."""

    def __init__(self, cond_dim: int, hidden: int):
        super().__init__()
        self.lstm = nn.LSTM(HALF + cond_dim, hidden, num_layers=LSTM_LAYERS, batch_first=True)
        self.out = nn.Linear(hidden, 2 * (POSE_CHANNELS - HALF))
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def params(self, xa, cond, state=None):
        h, state = self.lstm(torch.cat([xa, cond], dim=-1), state)
        h = self.out(h)
        shift, s = h[..., 0::2], h[..., 1::2]  # Glow's "cross" split
        return shift, torch.sigmoid(s + SCALE_OFFSET), state

    def forward(self, x, cond):
        xa, xb = x[..., :HALF], x[..., HALF:]
        shift, scale, _ = self.params(xa, cond)
        return torch.cat([xa, (xb + shift) * scale], dim=-1), torch.log(scale).sum(-1)

    def reverse(self, y, cond, state):
        ya, yb = y[..., :HALF], y[..., HALF:]
        shift, scale, state = self.params(ya, cond, state)
        return torch.cat([ya, yb / scale - shift], dim=-1), state


class MoGlow(nn.Module):
    """The flow over (B, F, 242) normalised poses given (B, F, COND_DIM) conditions."""

    template_dim = 0

    def __init__(self, preset="sdt"):
        super().__init__()
        p = get_preset(preset)
        self.preset, self.norm, self.hidden = p.name, "none", p.ch(HIDDEN)
        self.frontend = MFCCFrontEnd()
        self.actnorms = nn.ModuleList(ActNorm(POSE_CHANNELS) for _ in range(K_STEPS))
        self.convs = nn.ModuleList(InvConvLU(POSE_CHANNELS) for _ in range(K_STEPS))
        self.couplings = nn.ModuleList(Coupling(COND_DIM, self.hidden) for _ in range(K_STEPS))

    def flow_config(self) -> dict:
        """What the numpy sampler needs to know (model.json `flow`)."""
        return {"steps": K_STEPS, "lstm_layers": LSTM_LAYERS, "hidden": self.hidden,
                "pose_context": POSE_CONTEXT, "audio_past": AUDIO_PAST,
                "audio_future": AUDIO_FUTURE, "audio_features": N_MFCC,
                "pose_channels": POSE_CHANNELS, "temperature": 1.0}

    def conditions(self, feats, poses, dropout: float = 0.0):
        """(B, F, A) audio features, (B, F, 242) poses -> (B, F, COND_DIM), zero outside."""
        b, n, _ = poses.shape
        past = F.pad(poses, (0, 0, POSE_CONTEXT, 0)).unfold(1, POSE_CONTEXT, 1)[:, :n]
        past = past.permute(0, 1, 3, 2)  # (B, F, context, 242), oldest first
        if dropout > 0:
            keep = torch.rand(b, n, POSE_CONTEXT, 1, device=poses.device) >= dropout
            past = past * keep
        win = F.pad(feats, (0, 0, AUDIO_PAST, AUDIO_FUTURE)).unfold(1, AUDIO_PAST + 1 +
                                                                     AUDIO_FUTURE, 1)
        win = win.permute(0, 1, 3, 2)  # (B, F, window, A)
        return torch.cat([past.reshape(b, n, -1), win.reshape(b, n, -1)], dim=-1)

    def encode(self, x, cond):
        """x (B, F, 242) -> (z, log|det| per frame (B, F))."""
        logdet = torch.zeros(x.shape[:2], device=x.device)
        for act, conv, coup in zip(self.actnorms, self.convs, self.couplings):
            x, ld = act(x)
            logdet = logdet + ld
            x, ld = conv(x)
            logdet = logdet + ld
            x, ld = coup(x, cond)
            logdet = logdet + ld
        return x, logdet

    def nll(self, mel, poses, dropout: float = POSE_DROPOUT):
        """Mean negative log-likelihood in nats per pose channel."""
        x = poses.reshape(poses.shape[0], poses.shape[1], POSE_CHANNELS)
        cond = self.conditions(self.frontend(mel, x.shape[1]), x, dropout)
        z, logdet = self.encode(x, cond)
        logp = -0.5 * (z ** 2 + LOG_2PI).sum(-1) + logdet
        return -logp.mean() / POSE_CHANNELS

    def zero_state(self, batch: int = 1, device=None):
        """(h, c), each (K, layers, B, hidden): all couplings' LSTM states at the start."""
        shape = (K_STEPS, LSTM_LAYERS, batch, self.hidden)
        return torch.zeros(shape, device=device), torch.zeros(shape, device=device)

    def reverse_step(self, z, cond, h, c, inverses):
        """One frame: z (B, 242), cond (B, COND_DIM), states -> (x (B, 242), h, c)."""
        x, cond = z[:, None], cond[:, None]
        hs, cs = [None] * K_STEPS, [None] * K_STEPS
        for k in range(K_STEPS - 1, -1, -1):
            x, (hs[k], cs[k]) = self.couplings[k].reverse(x, cond, (h[k], c[k]))
            x = x @ inverses[k].t()
            x = self.actnorms[k].reverse(x)
        return x[:, 0], torch.stack(hs), torch.stack(cs)

    @torch.no_grad()
    def sample(self, mel, num_frames: int, eps):
        """Autoregressive sample (B, F, 2, 121) from latent noise eps (B, F, 242) (already
        scaled by the temperature), starting from the mean pose."""
        b = mel.shape[0]
        feats = F.pad(self.frontend(mel, num_frames), (0, 0, AUDIO_PAST, AUDIO_FUTURE))
        inverses = [conv.inverse_weight() for conv in self.convs]
        h, c = self.zero_state(b, mel.device)
        poses = torch.zeros(b, POSE_CONTEXT + num_frames, POSE_CHANNELS, device=mel.device)
        for t in range(num_frames):
            cond = step_condition(poses[:, t:t + POSE_CONTEXT],
                                  feats[:, t:t + AUDIO_PAST + 1 + AUDIO_FUTURE])
            poses[:, POSE_CONTEXT + t], h, c = self.reverse_step(eps[:, t], cond, h, c, inverses)
        return poses[:, POSE_CONTEXT:].reshape(b, num_frames, 2, NUM_LANDMARKS)


def step_condition(past, window):
    """(B, context, 242) previous poses, (B, window, A) audio -> (B, COND_DIM), as
    `MoGlow.conditions` lays one frame out."""
    return torch.cat([past.reshape(past.shape[0], -1), window.reshape(window.shape[0], -1)], -1)


class StepGraph(nn.Module):
    """One sampling step for export: (z, cond, h, c) -> (pose, h, c), the 1x1 inverses
    precomputed (in float64, then stored as float32 constants)."""

    def __init__(self, model: MoGlow):
        super().__init__()
        self.model = model.eval()
        self.register_buffer("inverses", torch.stack([c.inverse_weight() for c in model.convs]))

    def forward(self, z, cond, h, c):
        return self.model.reverse_step(z, cond, h, c, self.inverses)


class FeatureGraph(nn.Module):
    """(mel (1, 80, T), num_frames int64 (1,)) -> (1, F, A) standardised MFCCs."""

    def __init__(self, model: MoGlow):
        super().__init__()
        self.frontend = model.frontend

    def forward(self, mel, num_frames):
        return self.frontend(mel, num_frames.reshape(-1)[0])


def build_moglow(preset="sdt") -> MoGlow:
    """An untrained MoGlow (ActNorm uninitialised, MFCC statistics unfitted)."""
    return MoGlow(preset)


class MoGlowNet(BaselineNet):
    """The training wrapper: NLL with pose-context dropout, Noam warm-up, gradient clipping."""

    kind = "moglow"

    @classmethod
    def build(cls, preset, train_set) -> "MoGlowNet":
        model = build_moglow(preset)
        model.frontend.fit(train_set.mel, train_set.poses.shape[1])
        return cls(model)

    def forward(self, mel, poses, index, noise=None):
        return (self.model.nll(mel, poses),)

    def losses(self, out, poses):
        return out[0], {"nll": out[0], "loss": out[0]}

    @staticmethod
    def warmup(step: int, total: int) -> float:
        """Noam: linear up to the warm-up, then 1/sqrt decay, never below LR_FLOOR."""
        w = max(1, min(WARMUP_STEPS, total // 10))
        n = step + 1
        return max(LR_FLOOR, min(n / w, math.sqrt(w / n)))

    def clip_gradients(self) -> None:
        params = [p for p in self.model.parameters() if p.grad is not None]
        torch.nn.utils.clip_grad_value_(params, CLIP_VALUE)
        torch.nn.utils.clip_grad_norm_(params, CLIP_NORM)

    @torch.no_grad()
    def predict(self, mel, num_frames, gen: torch.Generator):
        eps = torch.randn((mel.shape[0], num_frames, POSE_CHANNELS), generator=gen)
        return self.model.sample(mel, num_frames, eps.to(mel.device))
