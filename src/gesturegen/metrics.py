"""Gesture metrics in numpy: paper (L2, E_lip, FTD) and field (BC, L1div, diversity, jitter).

Keypoint arrays may come in any of the project's layouts: frames-major ``(..., F, P, C)``
(points then channels, the runtime form) or channel-first ``(..., F, C, P)`` (the data-pack
and model form), with ``P`` = 137 (OpenPose) or 121 (the model's landmarks) and ``C`` = 2 or
3 (a confidence channel is ignored). Every metric works on the 121 landmarks a model
produces other than the neck: with 137 points the 16 points a model never produces (legs,
ears, feet, mid-hip) and the neck are dropped first, exactly the points the reference
implementation's evaluation sees. Metrics use the coordinates as given; pass neck-relative
keypoints (both sides scaled the same way) to compare a prediction with its ground truth the
way the reference does (``core/pipelines/voice2pose.py``: ``evaluate_step`` runs on the
neck-relative, denormalised poses multiplied by the speaker's scale factor).
"""

from __future__ import annotations

import numpy as np

from gesturegen import skeleton as sk
from gesturegen.frontend import mel_spectrogram

LIP_EPS = 1e-4  # px, keeps E_lip finite for a clip whose mouth never opens (the reference's value)
BC_SIGMA = 0.3  # s, Gaussian width of beat consistency (EMAGE/BEAT: metric.alignment(0.3, ...))
BC_ORDER = 3  # frames each side a speed minimum must undercut: EMAGE's 7 at 30 fps, at 15 fps
BC_SPEED_THRESHOLD = 0.3  # a minimum counts only above 0.3 x the joint's mean speed (EMAGE)
# Upper-body points for BC, in 121 indexing: nose, shoulders, elbows, wrists (BODY_25 0, 2..7).
BC_JOINTS_121 = np.array([0, 1, 2, 3, 4, 5, 6])
FRAME_RATE = 100.0  # onset-envelope frames per second: the mel hop of 160 samples at 16 kHz

# Onset peak picking in seconds, librosa.onset.onset_detect's defaults (which BEAT/EMAGE call).
_PRE_MAX, _POST_MAX = 0.03, 0.0  # s, window for the local maximum
_PRE_AVG, _POST_AVG = 0.10, 0.10  # s, window for the local mean
_WAIT = 0.03  # s, minimum gap between onsets
_DELTA = 0.07  # threshold above the local mean, on the envelope scaled to [0, 1]
_TOP_DB = 80.0  # dB, dynamic range kept in the log mel (librosa's power_to_db default)

__all__ = [
    "landmarks", "l2_distance", "lip_opening", "lip_sync_error", "frechet_distance",
    "frechet_from_samples", "ftd", "onset_strength", "audio_onsets", "motion_beats",
    "beat_consistency", "l1_diversity", "sample_diversity", "jitter", "linear_probe_r2",
]


def landmarks(kp, name: str = "keypoints") -> np.ndarray:
    """Any supported layout -> float64 ``(..., F, 121, 2)`` xy of the produced points."""
    a = np.asarray(kp, dtype=np.float64)
    if a.ndim < 2:
        raise ValueError(f"{name}: expected keypoints (..., F, P, C), got shape {a.shape}")
    if a.shape[-1] in (sk.NUM_KEYPOINTS, sk.NUM_LANDMARKS) and a.shape[-2] in (2, 3):
        a = np.swapaxes(a, -1, -2)  # channel-first -> points then channels
    if a.shape[-1] not in (2, 3) or a.shape[-2] not in (sk.NUM_KEYPOINTS, sk.NUM_LANDMARKS):
        raise ValueError(
            f"{name}: expected 137 or 121 points with 2 or 3 channels, got shape {a.shape}")
    if a.shape[-2] == sk.NUM_KEYPOINTS:
        a = a[..., sk.KEEP_121, :]
    if not np.all(np.isfinite(a[..., :2])):
        raise ValueError(f"{name}: keypoints contain NaN or Inf")
    return a[..., :2]


def _pair(pred, gt):
    p, g = landmarks(pred, "prediction"), landmarks(gt, "ground truth")
    if p.shape != g.shape:
        raise ValueError(f"prediction {p.shape[:-2]} and ground truth {g.shape[:-2]} frames differ")
    return p, g


def l2_distance(pred, gt) -> float:
    """The paper's L2 distance in pixels: mean over frames and keypoints of ||p - g||_2.

    L2 = 1/(N F K) sum_{n,i,k} ||G_n^(i)_k - G^_n^(i)_k||_2 over the K = 121 produced points
    (the neck, the origin of both, excluded). Source: SDT (ICCV 2021) Table 3 and the reference
    implementation's ``evaluate_step`` (``torch.norm(pred - gt, p=2, dim=2).mean()``).
    """
    p, g = _pair(pred, gt)
    return float(np.linalg.norm(p - g, axis=-1).mean())


def lip_opening(kp) -> np.ndarray:
    """Mouth opening d per frame, px: ||upper - lower inner lip centre|| -> shape (..., F).

    The points are OpenPose face 62 and 66 (137-index 87 and 91, 121-index 71 and 75), as the
    paper's lip-sync error uses them.
    """
    a = landmarks(kp)
    return np.linalg.norm(a[..., sk.LIP_LOWER, :] - a[..., sk.LIP_UPPER, :], axis=-1)


def lip_sync_error(pred, gt) -> float:
    """The paper's E_lip: per clip (1/F) sum_i |d_i - d^_i| / max_n d^_n, averaged over clips.

    d is the generated clip's lip opening, d^ the ground truth's (``lip_opening``); the
    maximum is over the frames of the same ground-truth clip, plus 1e-4 px as the reference
    does. Inputs (F, ...) are one clip, (N, F, ...) N clips. Source: SDT paper, eq. for
    E_lip; reference ``voice2pose.py`` ``evaluate_step`` (``lip_sync_error_n``).
    """
    d, dh = lip_opening(pred), lip_opening(gt)
    if d.shape != dh.shape:
        raise ValueError(f"prediction {d.shape} and ground truth {dh.shape} frames differ")
    per_clip = np.abs(d - dh).mean(axis=-1) / (dh.max(axis=-1) + LIP_EPS)
    return float(np.mean(per_clip))


def _sqrt_psd(s: np.ndarray) -> np.ndarray:
    """Symmetric square root of a symmetric PSD matrix (negative round-off eigenvalues -> 0)."""
    w, v = np.linalg.eigh((s + s.T) / 2)
    return (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def frechet_distance(mu1, sigma1, mu2, sigma2) -> float:
    """Frechet distance of two Gaussians: ||mu1 - mu2||^2 + tr(S1 + S2 - 2 (S1 S2)^(1/2)).

    tr((S1 S2)^(1/2)) is computed as tr((R S2 R)^(1/2)) with R = S1^(1/2): the same
    eigenvalues, but R S2 R is symmetric PSD, so two eigen-decompositions give it without the
    complex round-off of a general matrix square root (scipy.linalg.sqrtm in the reference's
    ``core/utils/fgd.py``). Source: Heusel et al. 2017 (FID); SDT's FTD uses it on VAE codes.
    """
    mu1, mu2 = (np.atleast_1d(np.asarray(m, np.float64)) for m in (mu1, mu2))
    s1, s2 = (np.atleast_2d(np.asarray(s, np.float64)) for s in (sigma1, sigma2))
    d = mu1.shape[0]
    if mu1.shape != (d,) or mu2.shape != (d,) or s1.shape != (d, d) or s2.shape != (d, d):
        raise ValueError(
            f"frechet_distance: means {mu1.shape}, {mu2.shape} and covariances {s1.shape}, "
            f"{s2.shape} must be (D,) and (D, D) of one D")
    r = _sqrt_psd(s1)
    m = r @ s2 @ r
    tr_covmean = np.sqrt(np.clip(np.linalg.eigvalsh((m + m.T) / 2), 0.0, None)).sum()
    diff = mu1 - mu2
    return float(max(diff @ diff + np.trace(s1) + np.trace(s2) - 2.0 * tr_covmean, 0.0))


def frechet_from_samples(x, y) -> float:
    """Frechet distance between Gaussians fitted to samples x (N, D) and y (M, D).

    Mean and unbiased covariance (np.cov, ddof 1) of each set, as the reference's
    ``compute_fgd``; each set needs at least 2 samples.
    """
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if x.ndim != 2 or y.ndim != 2 or x.shape[1] != y.shape[1]:
        raise ValueError(f"frechet_from_samples: expected (N, D) and (M, D), got {x.shape}, "
                         f"{y.shape}")
    if len(x) < 2 or len(y) < 2:
        raise ValueError(
            f"frechet_from_samples: need at least 2 samples per set for a covariance, got "
            f"{len(x)} and {len(y)}; evaluate more clips")
    cov = lambda a: np.atleast_2d(np.cov(a, rowvar=False))  # noqa: E731
    return frechet_distance(x.mean(0), cov(x), y.mean(0), cov(y))


def ftd(mu_pred, mu_gt, logvar_pred=None, logvar_gt=None) -> dict:
    """Frechet Template Distance on template-VAE encodings of generated and real clips.

    ``ftd_mu``: Frechet distance between the VAE means mu of generated and ground-truth test
    clips (the paper's FTD). ``ftd_mu_logvar``: the same on [mu, logvar] concatenated, which
    the reference implementation also reports (``FGD_mu_logvar`` in ``evaluate_epoch``).
    """
    out = {"ftd_mu": frechet_from_samples(mu_pred, mu_gt)}
    if logvar_pred is not None and logvar_gt is not None:
        out["ftd_mu_logvar"] = frechet_from_samples(
            np.concatenate([mu_pred, logvar_pred], axis=1),
            np.concatenate([mu_gt, logvar_gt], axis=1))
    return out


def onset_strength(wave) -> np.ndarray:
    """Spectral-flux onset envelope at 100 frames/s: mean over mel bands of the positive
    frame-to-frame increase of the log (dB) power mel, the frame's value is its rise from the
    previous frame (first frame 0). librosa.onset.onset_strength's method, on our own mel.
    """
    db = 10.0 * np.log10(np.maximum(mel_spectrogram(wave).astype(np.float64), 1e-10))
    db = np.maximum(db, db.max() - _TOP_DB)
    flux = np.maximum(0.0, np.diff(db, axis=1)).mean(axis=0)
    return np.concatenate([[0.0], flux])


def _frames(seconds: float) -> int:
    return int(round(seconds * FRAME_RATE))


def audio_onsets(wave) -> np.ndarray:
    """Onset times in seconds: peaks of ``onset_strength`` scaled to [0, 1], picked as
    librosa's peak_pick with onset_detect's defaults: a frame is an onset when it is the
    maximum of the 30 ms before it, at least 0.07 above the mean of the 100 ms around it,
    and more than 30 ms after the previous onset.
    """
    env = onset_strength(wave)
    env = env - env.min()
    if env.max() <= 0:
        return np.zeros(0)
    env = env / env.max()
    pre_max, post_max = _frames(_PRE_MAX), _frames(_POST_MAX) + 1
    pre_avg, post_avg = _frames(_PRE_AVG), _frames(_POST_AVG) + 1
    onsets, last = [], -np.inf
    for n in range(env.size):
        if env[n] < env[max(0, n - pre_max):n + post_max].max():
            continue
        if env[n] < env[max(0, n - pre_avg):n + post_avg].mean() + _DELTA:
            continue
        if n - last > _frames(_WAIT):
            onsets.append(n)
            last = n
    return np.asarray(onsets, dtype=np.float64) / FRAME_RATE


def _local_minima(v: np.ndarray, order: int) -> np.ndarray:
    """Indices i with v[i] < v[j] for every j within `order` (clipped at the ends), as
    scipy.signal.argrelextrema(v, np.less, order) (the first and last frame never qualify)."""
    idx = np.arange(v.size)
    ok = np.ones(v.size, dtype=bool)
    for s in range(1, order + 1):
        ok &= v < v[np.clip(idx - s, 0, v.size - 1)]
        ok &= v < v[np.clip(idx + s, 0, v.size - 1)]
    return idx[ok]


def _joint_speed(kp, fps: float) -> np.ndarray:
    """(F, J) speed in px/s of the BC joints (np.gradient: central differences inside)."""
    a = landmarks(kp)[..., BC_JOINTS_121, :]
    if a.ndim != 3 or a.shape[0] < 3:
        raise ValueError(f"beat consistency needs one clip of at least 3 frames, got "
                         f"{a.shape[:-2]}")
    return np.linalg.norm(np.gradient(a, axis=0), axis=-1) * fps


def motion_beats(kp, fps: float = 15.0, reference_speed=None, order: int = BC_ORDER) -> list:
    """Motion beats per upper-body joint (seconds): local minima of the joint's speed that are
    faster than 0.3 x a reference speed (EMAGE: the joint's mean speed on the training set;
    default here: its mean speed in this clip)."""
    speed = _joint_speed(kp, fps)
    ref = speed.mean(axis=0) if reference_speed is None else np.broadcast_to(
        np.asarray(reference_speed, np.float64), speed.shape[1:])
    beats = []
    for j in range(speed.shape[1]):
        m = _local_minima(speed[:, j], order)
        beats.append(m[speed[m, j] > BC_SPEED_THRESHOLD * ref[j]] / fps)
    return beats


def joint_mean_speed(clips, fps: float = 15.0) -> np.ndarray:
    """Mean speed (px/s) of each BC joint over clips (N, F, ...): the reference speed of BC."""
    return np.mean([_joint_speed(c, fps).mean(axis=0) for c in clips], axis=0)


def beat_consistency(kp, audio, fps: float = 15.0, sigma: float = BC_SIGMA,
                     reference_speed=None) -> float:
    """Beat consistency (BC) of one clip, adapted from BEAT/EMAGE to 2D keypoints.

    BC = mean over joints j of (1/|B_a|) sum_{t in B_a} exp(-min_{m in B_j} (t - m)^2 / (2 s^2))
    with B_a the audio onsets (``audio_onsets``), B_j joint j's motion beats
    (``motion_beats``: speed minima of nose, shoulders, elbows and wrists) and s = 0.3 s.
    Source: PantoMatrix ``emage_evaltools/mertic.py`` ``alignment.calculate_align`` / ``GAHR``
    (the sum runs over the audio beats, for each its nearest motion beat; a joint without
    beats scores 0) and EMAGE's ``metric.alignment(0.3, 7, avg_vel, ...)`` at 30 fps.
    Returns NaN when the audio has no onset (undefined there; averages skip it).
    """
    onsets = audio_onsets(np.asarray(audio, dtype=np.float32))
    if onsets.size == 0:
        return float("nan")
    scores = []
    for beats in motion_beats(kp, fps, reference_speed):
        if beats.size == 0:
            scores.append(0.0)
            continue
        nearest = np.abs(onsets[:, None] - beats[None, :]).min(axis=1)
        scores.append(float(np.exp(-nearest ** 2 / (2 * sigma ** 2)).mean()))
    return float(np.mean(scores))


def l1_diversity(kp) -> float:
    """L1 diversity in px per keypoint: mean over frames of sum_k |x_k - mean_k|_1 / K.

    All frames of all clips given form one set; the mean pose is taken over that set. BEAT's
    ``metric.L1div`` (used by BEAT and EMAGE) sums over every coordinate; dividing by the
    K = 121 keypoints makes the number read as pixels per keypoint.
    """
    a = landmarks(kp)
    frames = a.reshape(-1, a.shape[-2], 2)
    return float(np.abs(frames - frames.mean(axis=0)).sum(axis=(1, 2)).mean() / a.shape[-2])


def sample_diversity(samples) -> float:
    """Mean pairwise L2 distance (px) between K samples (K, F, ...) for the same audio:
    mean over pairs i < j of the per-frame, per-keypoint Euclidean distance."""
    a = landmarks(samples, "samples")
    if a.ndim != 4 or a.shape[0] < 2:
        raise ValueError(f"sample_diversity: expected (K >= 2, F, points, channels), got {a.shape}")
    i, j = np.triu_indices(a.shape[0], k=1)
    return float(np.linalg.norm(a[i] - a[j], axis=-1).mean())


def jitter(kp) -> float:
    """Mean acceleration magnitude, px/frame^2: mean over t, k of ||x_{t+1} - 2 x_t + x_{t-1}||."""
    a = landmarks(kp)
    if a.shape[-3] < 3:
        raise ValueError(f"jitter needs at least 3 frames, got {a.shape[-3]}")
    acc = a[..., 2:, :, :] - 2 * a[..., 1:-1, :, :] + a[..., :-2, :, :]
    return float(np.linalg.norm(acc, axis=-1).mean())


def linear_probe_r2(x, y, folds: int = 5, ridge: float = 1e-3, seed: int = 0) -> np.ndarray:
    """Cross-validated R^2 of a linear (ridge) probe predicting each column of y (N, S) from
    x (N, D): how much of each known factor a set of vectors (e.g. learned templates) holds.

    Columns of x and y are standardised on each training fold; R^2 = 1 - SS_res / SS_tot over
    the pooled held-out predictions of `folds` random folds (can be < 0 for a useless probe).
    The ridge term is `ridge` x N_train on the standardised features.
    """
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    y = y[:, None] if y.ndim == 1 else y
    if x.ndim != 2 or len(x) != len(y) or len(x) < 2 * folds:
        raise ValueError(f"linear_probe_r2: need x (N, D) and y (N, S) with N >= {2 * folds}, "
                         f"got {x.shape} and {y.shape}")
    order = np.random.default_rng(seed).permutation(len(x))
    pred = np.zeros_like(y)
    for test in np.array_split(order, folds):
        train = np.setdiff1d(order, test)
        mx, sx = x[train].mean(0), x[train].std(0) + 1e-12
        my = y[train].mean(0)
        a = (x[train] - mx) / sx
        gram = a.T @ a + ridge * len(train) * np.eye(x.shape[1])
        w = np.linalg.solve(gram, a.T @ (y[train] - my))
        pred[test] = ((x[test] - mx) / sx) @ w + my
    ss_res = ((y - pred) ** 2).sum(0)
    ss_tot = ((y - y.mean(0)) ** 2).sum(0)
    return np.where(ss_tot > 0, 1.0 - ss_res / np.where(ss_tot > 0, ss_tot, 1.0), 0.0)
