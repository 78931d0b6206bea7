"""Audio to Body Dynamics (Shlizerman et al. 2018) as a recipe: MFCCs -> LSTM -> pose PCA.

As the authors' code (facebookarchive/Audio2BodyDynamics): one LSTM layer (hidden 200),
dropout 0.1 on its output, a linear layer to the coefficients of a PCA of the training poses
(15 components, MSE in coefficient space), a target delay so that the pose of frame t is read
out d frames later and the network hears d frames of future audio, Adam at 1e-3. Ours: the
MFCCs are computed inside the model from the power mel every gesturegen generator takes
(dB, an orthonormal DCT-II, linear resampling to the pose frame rate, standardised with the
training set's statistics), so the exported graph takes the same (mel, num_frames) feeds; the
LSTM starts from a zero state (theirs can learn it); the delay is 3 frames at 15 fps (their
6 at 30 fps, 0.2 s).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from gesturegen import audio
from gesturegen.train.models import NUM_LANDMARKS, POSE_CHANNELS, get_preset

N_MFCC = 20  # MFCCs per frame (librosa's default count)
NUM_PCA = 15  # PCA components of the pose (Audio2BodyDynamics --numpca)
HIDDEN = 200  # LSTM units at paper size (--hidden_size)
DROPOUT = 0.1  # on the LSTM output (--dp)
DELAY = 3  # frames the target lags the audio: 0.2 s at 15 fps (--time_delay 6 at 30 fps)
DB_FLOOR = 1e-10  # power floor before the log (-100 dB)


def dct_matrix(n_in: int, n_out: int) -> np.ndarray:
    """(n_in, n_out) orthonormal DCT-II: x @ D gives the first n_out coefficients."""
    n = np.arange(n_in)[:, None]
    k = np.arange(n_out)[None, :]
    d = np.cos(math.pi / n_in * (n + 0.5) * k) * math.sqrt(2.0 / n_in)
    d[:, 0] /= math.sqrt(2.0)
    return d.astype(np.float32)


def resample_linear(x, n):
    """(B, C, T) -> (B, C, n), as F.interpolate(mode="linear", align_corners=False), written
    with gathers so that n may be a traced 0-d int64 tensor (the exported num_frames input)."""
    t = torch._shape_as_tensor(x)[-1].to(x.device)  # a tensor, so tracing keeps it dynamic
    src = ((torch.arange(n, device=x.device).float() + 0.5) * (t.float() / n) - 0.5).clamp(min=0)
    lo = torch.floor(src)
    w = src - lo
    lo = lo.long()
    hi = torch.minimum(lo + 1, t - 1)
    return x.index_select(-1, lo) * (1 - w) + x.index_select(-1, hi) * w


class MFCCFrontEnd(nn.Module):
    """(B, 80, T) power mel, num_frames -> (B, F, N_MFCC) standardised MFCCs at the pose rate."""

    def __init__(self, n_mfcc: int = N_MFCC):
        super().__init__()
        self.register_buffer("dct", torch.from_numpy(dct_matrix(audio.N_MELS, n_mfcc)))
        self.register_buffer("mean", torch.zeros(n_mfcc))
        self.register_buffer("std", torch.ones(n_mfcc))

    def raw(self, mel, num_frames):
        db = 10.0 * torch.log10(torch.clamp(mel, min=DB_FLOOR))
        c = torch.matmul(db.transpose(1, 2), self.dct).transpose(1, 2)  # (B, n_mfcc, T)
        return resample_linear(c, num_frames).transpose(1, 2)

    def forward(self, mel, num_frames: int):
        return (self.raw(mel, num_frames) - self.mean) / self.std

    @torch.no_grad()
    def fit(self, mel: np.ndarray, num_frames: int) -> None:
        """Per-coefficient mean and std over the training clips."""
        c = self.raw(torch.from_numpy(mel), num_frames).reshape(-1, self.dct.shape[1])
        self.mean.copy_(c.mean(0))
        self.std.copy_(c.std(0).clamp(min=1e-3))


class Audio2Body(nn.Module):
    """(mel (B, 80, T), num_frames, template=None) -> (B, F, 2, 121) normalised poses."""

    template_dim = 0  # no template: exported with the (mel, num_frames) generator graph
    exporter = "torchscript"  # the dynamo exporter cannot unroll an LSTM over a dynamic length

    def __init__(self, preset="sdt"):
        super().__init__()
        p = get_preset(preset)
        self.preset, self.norm = p.name, "none"
        self.frontend = MFCCFrontEnd()
        self.lstm = nn.LSTM(N_MFCC, p.ch(HIDDEN), num_layers=1, batch_first=True)
        self.dropout = nn.Dropout(DROPOUT)
        self.fc = nn.Linear(p.ch(HIDDEN), NUM_PCA)
        self.register_buffer("pca_mean", torch.zeros(POSE_CHANNELS))
        self.register_buffer("pca_basis", torch.eye(NUM_PCA, POSE_CHANNELS))  # rows orthonormal

    def coefficients(self, mel, num_frames):
        """(B, F, NUM_PCA): step t + DELAY of the LSTM reads out frame t; the audio features
        are held at their last value past the end."""
        feats = self.frontend(mel, num_frames).transpose(1, 2)  # (B, n_mfcc, F)
        feats = F.pad(feats, (0, DELAY), mode="replicate").transpose(1, 2)
        out, _ = self.lstm(feats)
        return self.fc(self.dropout(out[:, DELAY:]))

    def project(self, poses):
        """(B, F, 2, 121) -> (B, F, NUM_PCA) PCA coefficients."""
        flat = poses.reshape(poses.shape[0], poses.shape[1], POSE_CHANNELS)
        return torch.matmul(flat - self.pca_mean, self.pca_basis.t())

    def forward(self, mel, num_frames, template=None):
        flat = torch.matmul(self.coefficients(mel, num_frames), self.pca_basis) + self.pca_mean
        return flat.reshape(flat.shape[0], flat.shape[1], 2, NUM_LANDMARKS)

    @torch.no_grad()
    def fit_pca(self, poses: np.ndarray) -> float:
        """Fit the pose PCA on training poses (N, F, 2, 121); returns the explained variance."""
        x = poses.reshape(-1, POSE_CHANNELS).astype(np.float64)
        mean = x.mean(0)
        _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
        k = min(NUM_PCA, vt.shape[0])
        basis = np.zeros((NUM_PCA, POSE_CHANNELS))
        basis[:k] = vt[:k]
        self.pca_mean.copy_(torch.from_numpy(mean.astype(np.float32)))
        self.pca_basis.copy_(torch.from_numpy(basis.astype(np.float32)))
        return float((s[:k] ** 2).sum() / max((s ** 2).sum(), 1e-12))


def build_audio2body(preset="sdt") -> Audio2Body:
    """An untrained Audio2Body model (PCA and MFCC statistics unfitted)."""
    return Audio2Body(preset)


class BaselineNet(nn.Module):
    """A baseline's training wrapper around its model (the loop's interface; no templates)."""

    templates = None

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model


class Audio2BodyNet(BaselineNet):
    """The training wrapper: MSE of the PCA coefficients against the target's projection."""

    kind = "audio2body"

    @classmethod
    def build(cls, preset, train_set) -> "Audio2BodyNet":
        """A model with its PCA and MFCC statistics fitted on the training clips."""
        model = build_audio2body(preset)
        model.fit_pca(train_set.poses)
        model.frontend.fit(train_set.mel, train_set.poses.shape[1])
        return cls(model)

    def forward(self, mel, poses, index, noise=None):
        return (self.model.coefficients(mel, poses.shape[1]),)

    def losses(self, out, poses):
        mse = F.mse_loss(out[0].float(), self.model.project(poses))
        return mse, {"mse": mse, "loss": mse}

    @torch.no_grad()
    def predict(self, mel, num_frames, gen: torch.Generator):
        return self.model(mel, num_frames)
