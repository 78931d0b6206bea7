"""The SDT generator (audio encoder + 1D UNet + decoder) and the pose-sequence template VAE.

Topology and parameter layout follow the reference implementation, so its state dicts load
after a key prefix is stripped (see `reference_key`):

    reference key                                        gesturegen key
    module.netG.audio_encoder.specgram_encoder_2d.B.L.*  audio_encoder.specgram_encoder_2d.B.L.*
    module.netG.unet.{e0..e6,d5..d1}.conv.weight         unet.{...}.conv.weight
    module.netG.decoder.{0..3}.conv.weight, decoder.4.*  decoder.{...}
    module.clips_code (N, D) or (N, D, F)                the run's templates (not a parameter)
    module.ae.encoder.blocks.K.*                         encoder.blocks.K.*   (template VAE)
    module.ae.decoder.{d5..d1,blocks.K}.*                decoder.{...}

Norms: 'BN' batch norm everywhere; 'IN' instance norm over time (InstanceNorm2d in the audio
encoder, InstanceNorm1d in the 1D blocks); 'IN*' (the paper's choice, the reference's 'IN')
InstanceNorm2d in the audio encoder and, in the 1D blocks, a norm over the channels at each
time step. Instance norms carry no parameters, so only BN adds state-dict entries.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from gesturegen.frontend import CLIP_FRAMES  # noqa: F401  (recipes take it from here)
from gesturegen.train.options import NORMS, PRESET_WIDTHS, VAE_HEADS

NUM_LANDMARKS = 121  # points in the model's pose form
POSE_CHANNELS = 2 * NUM_LANDMARKS  # 242 = x row then y row
LEAKY_SLOPE = 0.2  # LeakyReLU negative slope, as the reference
NORM_EPS = 1e-5  # torch's instance-norm epsilon
TEMPLATE_KINDS = ("clip", "frame", None)


@dataclass(frozen=True)
class Preset:
    """A width multiplier over the paper-size channel counts; topology is unchanged."""

    name: str
    width: float

    def ch(self, n: int) -> int:
        """Scaled channel count, at least 4 so every layer keeps some capacity."""
        return max(4, int(round(n * self.width)))


PRESETS = {name: Preset(name, width) for name, width in PRESET_WIDTHS.items()}


def get_preset(preset) -> Preset:
    """A `Preset` from its name (or a Preset passed through)."""
    if isinstance(preset, Preset):
        return preset
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    return PRESETS[preset]


def _check_norm(norm: str) -> str:
    if norm not in NORMS:
        raise ValueError(f"unknown norm {norm!r}; choose one of {', '.join(NORMS)}")
    return norm


class ChannelNorm(nn.Module):
    """IN*: normalise over the channel axis at each time step of (B, C, T), no parameters.

    Equals InstanceNorm1d applied to the (B, T, C) transpose, written with plain reductions
    so the ONNX exporter needs no channel count.
    """

    def forward(self, x):
        mean = x.mean(dim=1, keepdim=True)
        var = (x - mean).pow(2).mean(dim=1, keepdim=True)
        return (x - mean) / torch.sqrt(var + NORM_EPS)


def _norm_layer(norm: str, channels: int, two_d: bool) -> nn.Module:
    if norm == "BN":
        return nn.BatchNorm2d(channels) if two_d else nn.BatchNorm1d(channels)
    if two_d:
        return nn.InstanceNorm2d(channels)  # 'IN' and 'IN*' alike, as the reference
    return nn.InstanceNorm1d(channels) if norm == "IN" else ChannelNorm()


class ConvNormAct(nn.Module):
    """Conv (no bias, Kaiming init) -> norm -> LeakyReLU(0.2); keys `conv.*`, `norm.*`."""

    def __init__(self, in_ch, out_ch, norm, two_d=False, downsample=False,
                 kernel_size=None, stride=None, padding=None):
        super().__init__()
        if kernel_size is None:
            kernel_size, stride, padding = (4, 2, 1) if downsample else (3, 1, 1)
        conv = nn.Conv2d if two_d else nn.Conv1d
        self.conv = conv(in_ch, out_ch, kernel_size, stride, padding, bias=False)
        nn.init.kaiming_normal_(self.conv.weight)
        self.norm = _norm_layer(norm, out_ch, two_d)
        self.act = nn.LeakyReLU(LEAKY_SLOPE)

    def forward(self, x):
        return self.act(self.norm(self.conv(x)))


class AudioEncoder(nn.Module):
    """8 Conv2d blocks on the (80, T) mel, resized to (1, F): (B, 80, T) -> (B, C, F)."""

    def __init__(self, p: Preset, norm: str):
        super().__init__()
        c64, c128, c256 = p.ch(64), p.ch(128), p.ch(256)

        def block(i, o, **kw):
            return ConvNormAct(i, o, norm, two_d=True, **kw)

        self.specgram_encoder_2d = nn.Sequential(
            nn.Sequential(block(1, c64), block(c64, c64, downsample=True)),
            nn.Sequential(block(c64, c128), block(c128, c128, downsample=True)),
            nn.Sequential(block(c128, c256), block(c256, c256, downsample=True)),
            nn.Sequential(block(c256, c256),
                          block(c256, c256, kernel_size=(6, 3), stride=1, padding=0)),
        )
        self.out_channels = c256

    def forward(self, mel, num_frames: int):
        x = self.specgram_encoder_2d(mel.unsqueeze(1))
        x = F.interpolate(x, size=(1, num_frames), mode="bilinear")
        return x.squeeze(2)


class UNet1D(nn.Module):
    """e0, e1 at full rate, e2..e6 each halving time; d5..d1 upsample linearly + skip."""

    def __init__(self, in_ch: int, ch: int, norm: str):
        super().__init__()
        self.e0 = ConvNormAct(in_ch, ch, norm)
        self.e1 = ConvNormAct(ch, ch, norm)
        for i in range(2, 7):
            setattr(self, f"e{i}", ConvNormAct(ch, ch, norm, downsample=True))
        for i in range(5, 0, -1):
            setattr(self, f"d{i}", ConvNormAct(ch, ch, norm))

    def forward(self, x, extra=None):
        """`extra` (B, ch, F), if given, is added to e0's conv output (a further input)."""
        h = self.e0.conv(x)
        e = [self.e0.act(self.e0.norm(h if extra is None else h + extra))]
        for i in range(1, 7):
            e.append(getattr(self, f"e{i}")(e[-1]))
        d = e[6]
        for i in range(5, 0, -1):
            skip = e[i]
            up = F.interpolate(d, size=skip.shape[-1], mode="linear")
            d = getattr(self, f"d{i}")(up + skip)
        return d


def _pose_head(ch: int, norm: str) -> nn.Sequential:
    """4 conv blocks and a 1x1 conv (with bias) to the 242 pose channels."""
    return nn.Sequential(*[ConvNormAct(ch, ch, norm) for _ in range(4)],
                         nn.Conv1d(ch, POSE_CHANNELS, kernel_size=1, bias=True))


# --frame-energy: the mel's loudness at the frame rate beside the audio encoder's features.
# The encoder's three stride-2 blocks leave 12.5 feature steps per second (80 ms), resized to
# 15 fps, so a one-frame (67 ms) gap between words or the frame of an onset cannot show in
# them. Two channels: the log power against a fixed level (silence is low) and against the
# input's loudest frame (a dip is low whatever the recording's level).
ENERGY_CHANNELS = 2
# Adam LR multiplier of the energy input's conv: a new layer beside trained ones, zero at the
# start, moved 10x faster than the rest (at the base LR its weights reached a fiftieth of their
# neighbours' size in 250 steps of a fine-tune: unused).
ENERGY_LR_SCALE = 10.0
ENERGY_KEYS = {"energy_in.weight"}  # what --frame-energy adds to a generator's state
ENERGY_FLOOR = 1e-10  # least power the log sees: below any recording's noise floor
ENERGY_SMOOTH = 7  # mel steps (10 ms each) averaged: about a frame (6.7 steps)
ENERGY_LEVEL = (-6.0, 6.0)  # log10 power mapped to 0 and 1 by the fixed-level channel
ENERGY_RANGE = 6.0  # log10 units (60 dB) below the loudest frame that the relative one spans


def frame_energy(mel, num_frames: int):
    """(B, 80, T) power mel -> (B, 2, F) loudness at the frame rate (see ENERGY_CHANNELS)."""
    # a floor by clamp, not by adding it: the ONNX export dropped an added 1e-10, so digital
    # silence (the zeros that pad a short input) gave log(0) and NaN poses in onnxruntime
    e = torch.log10(torch.clamp(mel.sum(dim=1, keepdim=True), min=ENERGY_FLOOR))
    e = F.avg_pool1d(e, ENERGY_SMOOTH, stride=1, padding=ENERGY_SMOOTH // 2,
                     count_include_pad=False)
    e = F.interpolate(e, size=num_frames, mode="linear")
    low, high = ENERGY_LEVEL
    level = (e - low) / (high - low)
    relative = 1 + torch.clamp(e - e.amax(dim=2, keepdim=True), min=-ENERGY_RANGE) / ENERGY_RANGE
    return torch.cat([level, relative], dim=1)


class Generator(nn.Module):
    """(mel (B, 80, T), num_frames, template (B, D) | (B, D, F) | None) -> (B, F, 2, 121)."""

    def __init__(self, preset="sdt", template_dim=32, norm="IN*", template="clip",
                 frame_energy: bool = False):
        super().__init__()
        p = get_preset(preset)
        _check_norm(norm)
        if template not in TEMPLATE_KINDS:
            raise ValueError(f"unknown template kind {template!r}; use 'clip', 'frame' or None")
        if template is not None and (not isinstance(template_dim, int) or template_dim < 1):
            raise ValueError(f"template dim must be a positive integer, got {template_dim!r}")
        self.preset, self.norm, self.template = p.name, norm, template
        self.template_dim = template_dim if template is not None else 0
        self.frame_energy = bool(frame_energy)
        self.audio_encoder = AudioEncoder(p, norm)
        ch = self.audio_encoder.out_channels
        self.unet = UNet1D(ch + self.template_dim, ch, norm)
        if self.frame_energy:  # e0's conv over the energy, zero at first: it starts unheard
            self.energy_in = nn.Conv1d(ENERGY_CHANNELS, ch, 3, 1, 1, bias=False)
            nn.init.zeros_(self.energy_in.weight)
        self.decoder = _pose_head(ch, norm)

    def forward(self, mel, num_frames: int, template=None):
        x = self.audio_encoder(mel, num_frames)  # (B, C, F)
        if self.template_dim:
            if template is None:
                raise ValueError("this generator needs a template (B, D) or (B, D, F)")
            if template.dim() == 2:
                template = template.unsqueeze(2).expand(-1, -1, x.shape[-1])
            x = torch.cat([x, template.to(x.dtype)], dim=1)
        extra = (self.energy_in(frame_energy(mel, x.shape[-1]).to(x.dtype))
                 if self.frame_energy else None)
        x = self.decoder(self.unet(x, extra))  # (B, 242, F)
        return x.permute(0, 2, 1).reshape(x.shape[0], x.shape[2], 2, NUM_LANDMARKS)


class PoseSeqEncoder(nn.Module):
    """(B, 64, 2, 121) poses -> (mu, logvar), each (B, D); 5 stride-2 conv blocks."""

    def __init__(self, p: Preset, norm: str, code_dim: int, head: str = "reference"):
        super().__init__()
        ch = p.ch(256)
        layers = [ConvNormAct(POSE_CHANNELS, ch, norm), ConvNormAct(ch, ch, norm)]
        layers += [ConvNormAct(ch, ch, norm, downsample=True) for _ in range(4)]
        if head == "reference":
            layers.append(ConvNormAct(ch, 2 * code_dim, norm, downsample=True))
        else:  # "linear": mu and logvar free of the norm (see VAE_HEADS)
            layers.append(nn.Conv1d(ch, 2 * code_dim, 4, 2, 1))
        self.blocks = nn.Sequential(*layers)

    def forward(self, poses):
        x = poses.reshape(poses.shape[0], poses.shape[1], POSE_CHANNELS).permute(0, 2, 1)
        x = self.blocks(x)[..., 0]  # the reference's nearest resize to length 1 = first step
        return x[:, 0::2], x[:, 1::2]  # mu and logvar interleave, as the reference


class PoseSeqDecoder(nn.Module):
    """(B, D) code -> (B, 64, 2, 121): length 2, five x2 linear upsamplings, the pose head."""

    def __init__(self, p: Preset, norm: str, code_dim: int):
        super().__init__()
        ch = p.ch(256)
        self.d5 = ConvNormAct(code_dim, ch, norm)
        for i in range(4, 0, -1):
            setattr(self, f"d{i}", ConvNormAct(ch, ch, norm))
        self.blocks = _pose_head(ch, norm)

    def forward(self, code):
        x = code.unsqueeze(-1).expand(-1, -1, 2)  # nearest resize of length 1 to 2
        for i in range(5, 0, -1):
            x = F.interpolate(x, scale_factor=2.0, mode="linear")
            x = getattr(self, f"d{i}")(x)
        x = self.blocks(x)  # (B, 242, 64)
        return x.permute(0, 2, 1).reshape(x.shape[0], x.shape[2], 2, NUM_LANDMARKS)


class TemplateVAE(nn.Module):
    """Pose-sequence VAE whose mu is a clip's template; forward returns (recon, mu, logvar)."""

    def __init__(self, preset="sdt", norm="BN", code_dim=32, head="reference"):
        super().__init__()
        p = get_preset(preset)
        _check_norm(norm)
        if not isinstance(code_dim, int) or code_dim < 1:
            raise ValueError(f"code dim must be a positive integer, got {code_dim!r}")
        if head not in VAE_HEADS:
            raise ValueError(f"unknown VAE head {head!r}; choose one of {', '.join(VAE_HEADS)}")
        self.preset, self.norm, self.code_dim, self.head = p.name, norm, code_dim, head
        self.encoder = PoseSeqEncoder(p, norm, code_dim, head)
        self.decoder = PoseSeqDecoder(p, norm, code_dim)

    def forward(self, poses, eps=None):
        mu, logvar = self.encoder(poses)
        if eps is None:
            eps = torch.randn_like(mu)
        code = mu + torch.exp(0.5 * logvar) * eps
        return self.decoder(code), mu, logvar


def build_generator(preset="sdt", template_dim=32, norm="IN*", template="clip",
                    frame_energy: bool = False) -> Generator:
    """The SDT generator; `template=None` is plain regression (no template input)."""
    return Generator(preset, template_dim, norm, template, frame_energy)


def build_template_vae(preset="sdt", norm="BN", code_dim=32, head="reference") -> TemplateVAE:
    """The template VAE (pose-sequence autoencoder) with a `code_dim` template."""
    return TemplateVAE(preset, norm, code_dim, head)


def num_parameters(model: nn.Module) -> int:
    """Number of parameters (what the paper counts: weights, biases, BN affine)."""
    return sum(p.numel() for p in model.parameters())


REFERENCE_PREFIXES = {
    "generator": ("module.netG.", "netG."),
    "vae": ("module.ae.", "ae."),
}


def reference_key(key: str, part: str = "generator") -> str | None:
    """The gesturegen key of a reference state-dict key, or None if it is not in `part`.

    The layouts are identical after the prefix; the learned templates (`module.clips_code`,
    `module.clip_code_mu`) are not module parameters and map to None.
    """
    for prefix in REFERENCE_PREFIXES[part]:
        if key.startswith(prefix):
            return key[len(prefix):]
    return None
