"""What each recipe trains and how it scores a batch: the modules DDP wraps and their losses."""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from gesturegen import skeleton
from gesturegen.train.models import CLIP_FRAMES

LAMBDA_REG = 1.0  # weight of the L1 regression loss (reference LAMBDA_REG)
LAMBDA_TEMPLATE_KL = 0.1  # weight of KL(batch templates || N(0, 1)) (reference LAMBDA_CLIP_KL)
LAMBDA_VAE_KL = 0.1  # weight of the VAE's KL term (reference POSE2POSE.LAMBDA_KL)
CORR_EPS = 1e-4  # added to a product of displacement stds (normalized units, ~0.1 a frame)
# frames over which --coupling-loss compares the hands' displacements (0.27 s, a stroke's
# scale): on frame-to-frame velocities a model decoupled its hands by adding independent
# jitter (r 0.27 frame to frame, 0.54 over 8 frames; accel / speed 1.13 against 0.76)
COUPLING_LAG = 4
# --energy-loss measures trajectories smoothed by this binomial kernel over time (zero at 7.5
# Hz, a quarter at 3.75 Hz, three quarters at 1.9 Hz): a detector's frame-to-frame jitter in
# the ground truth (10 % of its wrist velocity power above 5 Hz) cannot be predicted, and
# asking a model for that much speed made it oscillate (40 % above 5 Hz with the coupling term)
ENERGY_SMOOTHING = (1.0, 4.0, 6.0, 4.0, 1.0)
WRISTS = (skeleton.HAND_ROOT_LEFT, skeleton.HAND_ROOT_RIGHT)  # what coupling and timing compare
SPEED_EPS = 1e-8  # under a speed's square root, so a still wrist has a finite gradient


def motion_l1(pred: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """L1 of the first and second frame differences (velocity and acceleration), summed.

    Not in the paper: plain L1 on one-to-many data regresses to a slow mean motion; matching
    the differences asks for the ground truth's speed and stroke shape as well (gesturegen's
    `--motion-loss`, off by default)."""
    vel_p, vel_g = pred[:, 1:] - pred[:, :-1], poses[:, 1:] - poses[:, :-1]
    acc_p, acc_g = vel_p[:, 1:] - vel_p[:, :-1], vel_g[:, 1:] - vel_g[:, :-1]
    return F.l1_loss(vel_p, vel_g) + F.l1_loss(acc_p, acc_g)


def energy_l1(pred: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """L1 between each clip's motion statistics and the ground truth's, per coordinate of
    every point but the lips: the spread over time (std) and the mean speed (|frame
    difference|), summed, of trajectories smoothed over time (ENERGY_SMOOTHING).

    Not in the paper: these are blind to timing, so unlike the velocity L1 (`motion_l1`,
    which a model that cannot time a stroke meets best by not moving) they only ask the clip
    to move as much and over as wide a space as its ground truth does, the part of the
    motion that an L1 on poses averages away on one-to-many data (gesturegen's
    `--energy-loss`, off by default). The lips are left out: the speech times them, so the
    L1 (and `--mouth-loss`) can, and a timing-blind term only asks them to move in pauses."""
    pred, poses = _smoothed_without_lips(pred, poses)
    spread = F.l1_loss(pred.std(dim=1), poses.std(dim=1))
    speed = F.l1_loss((pred[:, 1:] - pred[:, :-1]).abs().mean(dim=1),
                      (poses[:, 1:] - poses[:, :-1]).abs().mean(dim=1))
    return spread + speed


def speed_l1(pred: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """L1 between each clip's sorted speeds and the ground truth's, per coordinate of every
    point but the lips, on trajectories smoothed as energy_l1's: the 1-Wasserstein distance
    between the two distributions of |frame difference| over the clip.

    Not in the paper: blind to timing like energy_l1, whose speed term is this distribution's
    mean; this one also asks for the fast frames (a stroke's peak), which a model that meets
    the mean speed with steady slow motion misses (gesturegen's `--speed-loss`, off by
    default)."""
    pred, poses = _smoothed_without_lips(pred, poses)
    fast_p = (pred[:, 1:] - pred[:, :-1]).abs().sort(dim=1).values
    fast_g = (poses[:, 1:] - poses[:, :-1]).abs().sort(dim=1).values
    return F.l1_loss(fast_p, fast_g)


def timing_corr(pred: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """1 - Pearson r, over time, of each wrist's speed curve (|frame difference| over x and
    y) and the ground truth's, per clip and wrist, on trajectories smoothed as energy_l1's
    (poses (B, F, 2, 121)); a still wrist's r is 0 (CORR_EPS).

    Not in the paper: the timing-blind terms keep the wrists moving as fast as the truth's
    but not when, and with them at the default's weights a model's wrist speed correlated
    with its clips' at r 0.10 (docs/results.md (u)). This asks for the speed curve's shape,
    when the hands move, and is blind to its scale, so unlike an L1 on the speed (which
    slowed the motion where a stroke is uncertain, (t)) it cannot be met by moving less;
    the energy term keeps the amount (gesturegen's `--timing-loss`, off by default)."""
    p, g = _smooth_time(pred[..., list(WRISTS)]), _smooth_time(poses[..., list(WRISTS)])
    speed = lambda x: ((x[:, 1:] - x[:, :-1]) ** 2).sum(dim=2).add(SPEED_EPS).sqrt()  # noqa: E731
    return (1.0 - _corr_over_time(speed(p), speed(g))).mean()


def _smoothed_without_lips(pred: torch.Tensor, poses: torch.Tensor) -> tuple:
    """The trajectories the timing-blind losses compare: every point but the lips, smoothed
    over time (_smooth_time)."""
    keep = torch.ones(pred.shape[-1], dtype=torch.bool, device=pred.device)
    keep[skeleton.MOUTH_121] = False
    return _smooth_time(pred[..., keep]), _smooth_time(poses[..., keep])


def _smooth_time(x: torch.Tensor) -> torch.Tensor:
    """(B, F, C, P) -> (B, F - 4, C, P): each trajectory filtered by ENERGY_SMOOTHING (valid
    part only, so no edge is padded)."""
    b, f, c, p = x.shape
    k = torch.tensor(ENERGY_SMOOTHING, dtype=x.dtype, device=x.device)
    flat = x.permute(0, 2, 3, 1).reshape(b * c * p, 1, f)
    out = F.conv1d(flat, (k / k.sum()).view(1, 1, -1))
    return out.reshape(b, c, p, -1).permute(0, 3, 1, 2)


def _corr_over_time(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Pearson r over dim 1 (time) of x and y (B, T, ...), per clip and trailing index; a
    constant's r is 0 (CORR_EPS keeps the ratio finite)."""
    x, y = x - x.mean(dim=1, keepdim=True), y - y.mean(dim=1, keepdim=True)
    return (x * y).mean(dim=1) / (x.std(dim=1, unbiased=False) * y.std(dim=1, unbiased=False)
                                  + CORR_EPS)


def _motion_corr(v: torch.Tensor, a: int, b: int) -> torch.Tensor:
    """Pearson r over time of points a and b's displacements (B, T, 2, P), per clip and axis
    (B, 2)."""
    return _corr_over_time(v[..., a], v[..., b])


def coupling_l1(pred: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """L1 between each clip's correlation of the left and right wrists' displacements over
    COUPLING_LAG frames (x and y) and the ground truth's (poses (B, F, 2, 121)).

    Not in the paper: which hand a phrase's gesture uses cannot be heard, so an L1 model
    moves both a little with every stroke, and --energy-loss (which asks each hand for its
    share of motion) makes that visible: the hands rise and fall together (r 0.7 on real
    speech, the data's 0.3). A correlation is blind to timing and to scale, so this asks
    the hands to move as independently as the truth's without asking for less motion, as a
    covariance term did (gesturegen's `--coupling-loss`, off by default)."""
    lag = COUPLING_LAG
    d_pred, d_true = pred[:, lag:] - pred[:, :-lag], poses[:, lag:] - poses[:, :-lag]
    return F.l1_loss(_motion_corr(d_pred, *WRISTS), _motion_corr(d_true, *WRISTS))


def mouth_l1(pred: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """L1 of the 20 lip points alone (poses (B, F, 2, 121)).

    Not in the paper: in the plain L1 the lips are 20 of 121 points and the generator spends
    its capacity on the arms; its mouth then stays half open through pauses (7.5 px median
    inner-lip gap in silent test frames, the data's 1.1). Weighting the lips asks for the
    closure that lip sync needs (gesturegen's `--mouth-loss`, off by default)."""
    return F.l1_loss(pred[..., skeleton.MOUTH_121], poses[..., skeleton.MOUTH_121])


def lip_gap_l1(pred: torch.Tensor, poses: torch.Tensor) -> torch.Tensor:
    """L1 of the inner lips' opening, each upper inner-lip point less the lower one facing
    it, against the truth's (poses (B, F, 2, 121)).

    Not in the paper: --mouth-loss weighs where the lips are, so a mouth left a little open
    costs little where the truth shuts it for the 1-3 frames between two words (the studio
    prompts' short gaps stay open in 70 % of their frames; docs/results.md (n)); the opening
    is what a closure changes (gesturegen's `--lip-gap-loss`, off by default)."""
    up, low = skeleton.INNER_UPPER_121, skeleton.INNER_LOWER_121
    return F.l1_loss(pred[..., up] - pred[..., low], poses[..., up] - poses[..., low])


def template_kl(codes: torch.Tensor) -> torch.Tensor | None:
    """KL(N(batch mean, batch var) || N(0, 1)) per dimension, averaged; None while degenerate.

    Frame-wise codes (B, D, F) pool their frames. The reference skips the term while any
    dimension has zero variance (as at the zero initialisation), and so do we.
    """
    if codes.dim() == 3:
        codes = codes.permute(0, 2, 1).reshape(-1, codes.shape[1])
    mu, var = codes.mean(dim=0), codes.var(dim=0)
    if codes.shape[0] < 2 or not bool((var != 0).all()):
        return None
    return 0.5 * (-torch.log(var) + mu ** 2 + var - 1).mean()


class GeneratorNet(nn.Module):
    """Generator plus its per-clip templates: learned (bp), fixed (vae) or none (regression)."""

    def __init__(self, generator, num_clips: int, kind: str, fixed=None,
                 lambda_motion: float = 0.0, lambda_mouth: float = 0.0,
                 lambda_energy: float = 0.0, lambda_coupling: float = 0.0,
                 template_noise: float = 0.0, lambda_speed: float = 0.0,
                 lambda_lip_gap: float = 0.0, lambda_timing: float = 0.0,
                 weights: torch.Tensor | None = None):
        super().__init__()
        self.model = generator
        self.register_buffer("weights", None if weights is None else weights.float(),
                             persistent=False)
        self.template_noise = float(template_noise)
        # the optional terms beside the paper's L1: (loss name, weight, function), in order
        self.extra_losses = [(name, weight, fn) for name, weight, fn in (
            ("motion", lambda_motion, motion_l1), ("energy", lambda_energy, energy_l1),
            ("mouth", lambda_mouth, mouth_l1), ("coupling", lambda_coupling, coupling_l1),
            ("speed", lambda_speed, speed_l1), ("lip_gap", lambda_lip_gap, lip_gap_l1),
            ("timing", lambda_timing, timing_corr))
            if weight]
        self.kind = kind  # 'none' | 'bp' | 'frame-bp' | 'vae'
        dim = generator.template_dim
        if kind in ("bp", "frame-bp"):
            shape = (num_clips, dim, CLIP_FRAMES) if kind == "frame-bp" else (num_clips, dim)
            self.templates = nn.Parameter(torch.zeros(shape))  # zero init, as the paper
        elif kind == "vae":
            self.register_buffer("templates", torch.as_tensor(fixed, dtype=torch.float32))
            self.register_buffer("template_std", self.templates.std(dim=0))
        else:
            self.templates = None

    def forward(self, mel, poses, index, noise=None):
        code = None if self.templates is None else self.templates[index]
        if noise is not None and self.kind == "vae":  # --template-noise: a blurred template
            code = code + self.template_noise * self.template_std * noise.to(code)
        pred = self.model(mel, poses.shape[1], code)
        return pred, code

    def losses(self, out, poses):
        pred, code = out
        pred = pred.float()
        l1 = weighted_l1(pred, poses, self.weights)
        losses = {"l1": l1}
        loss = LAMBDA_REG * l1
        for name, weight, fn in self.extra_losses:
            losses[name] = fn(pred, poses)
            loss = loss + weight * losses[name]
        if self.kind in ("bp", "frame-bp"):
            kl = template_kl(code.float())
            if kl is not None:
                losses["kl"] = kl
                loss = loss + LAMBDA_TEMPLATE_KL * kl
        losses["loss"] = loss
        return loss, losses

    @torch.no_grad()
    def predict(self, mel, num_frames, gen: torch.Generator):
        """Validation output; conditional runs draw a random training template per clip, as
        the reference validates."""
        code = None
        if self.templates is not None:
            rows = torch.randint(self.templates.shape[0], (mel.shape[0],), generator=gen)
            code = self.templates[rows.to(self.templates.device)]
        return self.model(mel, num_frames, code)


def weighted_l1(pred: torch.Tensor, poses: torch.Tensor, weights=None) -> torch.Tensor:
    """Mean abs error of (B, F, 2, 121) poses, each number's weighed by `weights` (2, 121)
    when given (pixel_weights: mean 1, so the loss keeps the plain L1's scale)."""
    err = (pred - poses.float()).abs()
    return err.mean() if weights is None else (err * weights).mean()


def pixel_weights(std, hierarchical: bool) -> torch.Tensor:
    """(2, 121) weights of the model's pose numbers by the pixels each one moves, mean 1
    (`std` (2, 121): the pose form's statistics, as data.form_stats gives them).

    A normalised number's error of e moves its point by e * std pixels, and in the
    hierarchical form a root carries its children: a wrist its 21 hand points, the nose tip
    the 69 other face points. So w = std * (1 + children), to first order the L1 of the
    neck-relative pixels a viewer sees."""
    sk = skeleton
    carried = np.ones(sk.NUM_LANDMARKS)
    if hierarchical:
        carried[sk.HAND_ROOT_LEFT] += sk.HAND_LEFT_121.stop - sk.HAND_LEFT_121.start
        carried[sk.HAND_ROOT_RIGHT] += sk.HAND_RIGHT_121.stop - sk.HAND_RIGHT_121.start
        carried[sk.HEAD_ROOT] += sk.FACE_121.stop - sk.FACE_121.start - 1  # less the root
    w = np.asarray(std, dtype=np.float64) * carried
    return torch.as_tensor(w / w.mean(), dtype=torch.float32)


class VAENet(nn.Module):
    """The template VAE trained to reconstruct pose clips (L1 + kl_weight KL, 0.1 as the
    reference; a smaller weight lets the code carry more of a clip's motion); `weights`
    as weighted_l1's."""

    kind = "vae-train"
    templates = None

    def __init__(self, vae, kl_weight: float | None = None, weights: torch.Tensor | None = None):
        super().__init__()
        self.model = vae
        self.kl_weight = LAMBDA_VAE_KL if kl_weight is None else float(kl_weight)
        self.register_buffer("weights", None if weights is None else weights.float(),
                             persistent=False)

    def forward(self, mel, poses, index, noise=None):
        mu, logvar = self.model.encoder(poses)
        eps = torch.zeros_like(mu) if noise is None else noise.to(mu)
        recon = self.model.decoder(mu + torch.exp(0.5 * logvar) * eps)
        return recon, mu, logvar

    def losses(self, out, poses):
        recon, mu, logvar = (t.float() for t in out)
        l1 = weighted_l1(recon, poses, self.weights)
        kl = 0.5 * (-logvar + mu ** 2 + torch.exp(logvar) - 1).mean()
        loss = LAMBDA_REG * l1 + self.kl_weight * kl
        return loss, {"l1": l1, "kl": kl, "loss": loss}

    @torch.no_grad()
    def predict_poses(self, poses):
        mu, _ = self.model.encoder(poses)
        return self.model.decoder(mu)

    @torch.no_grad()
    def encode_all(self, poses, batch_size: int, device) -> torch.Tensor:
        """mu (N, D) of every clip, in eval mode: each training clip's template."""
        was = self.model.training
        self.model.eval()
        rows = [self.model.encoder(poses[i:i + batch_size].to(device))[0].float().cpu()
                for i in range(0, poses.shape[0], batch_size)]
        self.model.train(was)
        return torch.cat(rows)
