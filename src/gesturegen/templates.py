"""Template vectors: a seeded draw, a row of templates.npy, a mix of rows, or by example.

A seed draws from where the generator's templates live, as the bundle says (model.json
template.seed_sampling): "fitted", a Gaussian fitted to the bundle's learned templates
(templates.npy: mean and a Ledoit-Wolf-shrunk covariance, so 12 templates in 32 dimensions
still give a full-rank, well-conditioned Gaussian); "learned", one of those templates itself
(their empirical distribution: every seed a style the generator was trained on); "normal",
N(0, I), also for a bundle without templates. The same seed gives the same standard-normal
draw z for "normal" and "fitted": x = m + C^(1/2) z.
"""

from __future__ import annotations

import os
from typing import Callable

import numpy as np

from gesturegen import skeleton
from gesturegen.frontend import CLIP_FRAMES
from gesturegen.writers import read_keypoints

EXAMPLE_STEP = 32  # frames between the 64-frame windows averaged for a longer example clip


class TemplateError(ValueError):
    """A template option that does not fit the model (the CLI reports it as a usage error)."""


def sample(seed: int, dim: int, templates: np.ndarray | None = None) -> np.ndarray:
    """A (dim,) template drawn with `seed` (numpy's default_rng, stable across platforms):
    from ``fit_gaussian(templates)`` when the model has 2 or more learned templates, else
    from N(0, I)."""
    z = _rng(seed).standard_normal(dim)
    fitted = fit_gaussian(templates, dim)
    if fitted is None:
        return z.astype(np.float32)
    mean, root = fitted
    return (mean + root @ z).astype(np.float32)


def _rng(seed) -> np.random.Generator:
    """numpy's default_rng for a seed, refused unless a non-negative integer."""
    if seed is None or int(seed) < 0:
        raise TemplateError(f"seed must be a non-negative integer, got {seed}")
    return np.random.default_rng(int(seed))


def learned_row(seed: int, templates: np.ndarray | None) -> np.ndarray:
    """Row k of the learned templates, k drawn uniformly with `seed` (numpy's default_rng)."""
    rng = _rng(seed)
    if templates is None or len(templates) == 0:
        raise TemplateError("this model has no learned templates to draw a seed from")
    k = int(rng.integers(len(templates)))
    return np.asarray(templates[k], dtype=np.float32)


def draw(seed: int, sampling: str, dim: int, templates: np.ndarray | None) -> np.ndarray:
    """A seed's template by a bundle's seed_sampling ("normal", "fitted" or "learned")."""
    if sampling == "learned":
        return learned_row(seed, templates)
    return sample(seed, dim, templates if sampling == "fitted" else None)


def fit_gaussian(templates: np.ndarray | None, dim: int | None = None):
    """(mean, symmetric square root of the covariance) of the learned templates (N, dim), or
    None where they cannot define one (no table, fewer than 2 rows, no spread).

    The covariance is Ledoit-Wolf shrunk: C = (1 - a) S + a (tr S / d) I, S the maximum-
    likelihood covariance and a in [0, 1] their estimate of the intensity that minimises the
    expected squared error (Ledoit & Wolf 2004, "A well-conditioned estimator for large-
    dimensional covariance matrices"); a grows as N shrinks against d, and tr C = tr S, so
    draws keep the templates' overall scale.
    """
    if templates is None or len(templates) < 2:
        return None
    x = np.asarray(templates, dtype=np.float64)
    if x.ndim != 2 or (dim is not None and x.shape[1] != dim):
        raise TemplateError(f"templates.npy has shape {x.shape}, expected (N, {dim}); "
                            f"re-export the model")
    n, d = x.shape
    mean = x.mean(axis=0)
    xc = x - mean
    s = xc.T @ xc / n
    mu = np.trace(s) / d
    if not mu > 0:
        return None
    target_dist = ((s - mu * np.eye(d)) ** 2).sum()  # ||S - mu I||_F^2
    # (1/N^2) sum_k ||x_k x_k^T - S||_F^2, the noise in S, as sum_k |x_k|^4 - N ||S||_F^2.
    noise = ((xc ** 2).sum(axis=1) ** 2).sum() / n ** 2 - (s ** 2).sum() / n
    a = 1.0 if target_dist <= 0 else min(1.0, noise / target_dist)
    cov = (1.0 - a) * s + a * mu * np.eye(d)
    w, v = np.linalg.eigh(cov)
    return mean, (v * np.sqrt(np.clip(w, 0.0, None))) @ v.T


def from_index(templates: np.ndarray | None, k: int) -> np.ndarray:
    """Row k of the model's learned templates."""
    n = 0 if templates is None else len(templates)
    if n == 0:
        raise TemplateError("this model has no learned templates (templates.npy); "
                            "use --seed or --template-from")
    if not 0 <= int(k) < n:
        raise TemplateError(f"template index {k} is out of range: this model has {n} "
                            f"templates, valid indices are 0..{n - 1}")
    return np.asarray(templates[int(k)], dtype=np.float32).copy()


def parse_mix(spec: str) -> list[tuple[int, float]]:
    """'3:0.7,17:0.3' -> [(3, 0.7), (17, 0.3)]."""
    pairs = []
    for part in str(spec).split(","):
        part = part.strip()
        if not part:  # "3:0.7," or "3:0.7,,1:0.3": an item is missing, not to be guessed
            raise TemplateError(f"bad template mix {spec!r}: an empty item; give "
                                f"INDEX:WEIGHT,INDEX:WEIGHT without a stray comma")
        try:
            k, w = part.split(":")
            pairs.append((int(k), float(w)))
        except ValueError as e:
            raise TemplateError(f"bad template mix {spec!r}: each item is INDEX:WEIGHT, "
                                f"e.g. 3:0.7,17:0.3") from e
    if not pairs:
        raise TemplateError(f"empty template mix {spec!r}: give INDEX:WEIGHT,INDEX:WEIGHT")
    return pairs


def mix(templates: np.ndarray | None, pairs: list[tuple[int, float]] | str) -> np.ndarray:
    """Convex combination of rows. Weights are normalised to sum 1 ('3:1,17:1' is the average),
    so a mix stays inside the region the generator saw; negative weights are refused."""
    if isinstance(pairs, str):
        pairs = parse_mix(pairs)
    weights = np.array([w for _, w in pairs], dtype=np.float64)
    if np.any(weights < 0) or not np.all(np.isfinite(weights)) or weights.sum() <= 0:
        raise TemplateError(f"template mix weights must be >= 0 with a positive sum, "
                            f"got {weights.tolist()}")
    weights /= weights.sum()
    rows = np.stack([from_index(templates, k).astype(np.float64) for k, _ in pairs])
    return (weights @ rows).astype(np.float32)


def example_windows(num_frames: int) -> list[int]:
    """Start frames of the 64-frame windows a clip of `num_frames` is encoded with."""
    if num_frames < CLIP_FRAMES:  # a bad input file, not a bad option: plain ValueError
        raise ValueError(f"a template example needs at least {CLIP_FRAMES} frames "
                            f"({CLIP_FRAMES / 15:.2f} s at 15 fps), got {num_frames}")
    starts = list(range(0, num_frames - CLIP_FRAMES + 1, EXAMPLE_STEP))
    if starts[-1] != num_frames - CLIP_FRAMES:  # cover the tail too
        starts.append(num_frames - CLIP_FRAMES)
    return starts


def from_example(poses: np.ndarray, encode: Callable[[np.ndarray], np.ndarray]) -> np.ndarray:
    """Encoder mean of a normalized model-space clip (F, 2, 121), F >= 64.

    A longer clip is cut into 64-frame windows every 32 frames (plus one ending at the last
    frame) and the windows' mu are averaged: one template for the clip's overall style.
    `encode` maps (B, 64, 2, 121) float32 to mu (B, dim).
    """
    poses = np.asarray(poses, dtype=np.float32)
    if poses.ndim != 3 or poses.shape[1:] != (2, 121):
        raise TemplateError(f"example poses must be (F, 2, 121), got {poses.shape}")
    starts = example_windows(len(poses))
    batch = np.stack([poses[s:s + CLIP_FRAMES] for s in starts])
    mu = np.asarray(encode(batch), dtype=np.float64)
    return mu.mean(axis=0).astype(np.float32)


def resolve(cfg, model_name: str, learned, encode, seed=None, template=None,
            template_index=None, template_mix=None, template_from=None) -> tuple:
    """The one place template options are resolved -> (vector (dim,) or None, meta).

    `cfg` is the bundle's ModelConfig, `learned` its templates.npy rows (or None), `encode`
    its template encoder ((N, 64, 2, 121) -> (N, dim)) for `template_from`."""
    given = [x is not None for x in (template, template_index, template_mix, template_from)]
    if sum(given) > 1 or (any(given) and seed is not None):
        raise TemplateError("give at most one of seed, template, template_index, "
                            "template_mix, template_from")
    if cfg.template_kind == "none":
        if any(given):
            raise TemplateError(f"model {model_name!r} takes no template")
        return None, {"mode": "none"}
    if template is not None:
        vec = np.asarray(template, dtype=np.float32).reshape(-1)
        if vec.shape != (cfg.template_dim,):
            raise TemplateError(f"template must have {cfg.template_dim} values, "
                                f"got {vec.size}")
        meta = {"mode": "vector"}
    elif template_index is not None:
        vec, meta = from_index(learned, template_index), {
            "mode": "index", "index": int(template_index)}
    elif template_mix is not None:
        pairs = (parse_mix(template_mix) if isinstance(template_mix, str)
                 else list(template_mix))
        vec = mix(learned, pairs)
        meta = {"mode": "mix", "mix": [[int(k), float(w)] for k, w in pairs]}
    elif template_from is not None:
        vec, meta = _from_source(template_from, cfg, model_name, encode)
    else:
        seed = 0 if seed is None else int(seed)
        vec = draw(seed, cfg.seed_sampling, cfg.template_dim, learned)
        meta = {"mode": "sample", "seed": seed, "sampling": cfg.seed_sampling}
    meta["vector"] = [round(float(v), 6) for v in vec]
    return vec, meta


def _from_source(source, cfg, model_name: str, encode) -> tuple:
    """(vector, meta) encoded from an example clip (a keypoint file or an (F, 137, 3) array)."""
    if cfg.template_kind != "vae":  # an encoder of a bp bundle maps elsewhere
        raise TemplateError(
            f"model {model_name!r} has {cfg.template_kind} templates, which no "
            f"encoder maps examples into; --template-from needs a VAE model")
    if isinstance(source, (str, os.PathLike)):
        keypoints, _ = read_keypoints(source)
        name = os.path.basename(os.fspath(source))
    else:
        keypoints, name = np.asarray(source, dtype=np.float32), None
    if keypoints.ndim != 3 or keypoints.shape[1:] != (137, 3):
        raise ValueError(f"{name or 'example'}: keypoints must be (F, 137, 3), "
                         f"got {keypoints.shape}")
    if len(keypoints) < CLIP_FRAMES:
        raise ValueError(
            f"{name or 'example'}: a template example needs at least "
            f"{CLIP_FRAMES} frames, this clip has {len(keypoints)}")
    if not np.any(keypoints[:, skeleton.NECK, 2] > 0):
        raise ValueError(f"{name or 'example'}: no frame of this clip has a detected "
                         f"person (neck confidence 0 throughout); give a clip with one")
    poses = skeleton.keypoints_to_model_space(keypoints, cfg)
    vec = from_example(poses, encode)
    meta = {"mode": "example", "example": name, "example_frames": len(keypoints)}
    return vec, meta
