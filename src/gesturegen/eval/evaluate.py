"""The evaluate table: models' gestures on a speaker's test clips against the ground truth.

Comparison space: every clip, generated or real, is taken neck-relative (the 121 landmarks
minus the neck) in output pixels, i.e. stored pixels x the evaluated speaker's scale_factor,
which is the space of the reference implementation's ``evaluate_step`` (denormalised,
hierarchy undone, x scale_factor). A model's output (neck at its anchor, x its own
scale_factor) is brought there by subtracting the neck and rescaling by
``data scale_factor / model scale_factor`` (1 when the model was trained on that speaker).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gesturegen import metrics as M
from gesturegen import realism
from gesturegen import skeleton as sk
from gesturegen.config import (CONFIG_FILE, ENCODER_FILE, FTD_ENCODER_FILE, GENERATOR_FILE,
                               ModelConfig)
from gesturegen.data.sdt import SDTDataset
from gesturegen.data.stats import load_stats
from gesturegen.files import sha256
from gesturegen.frontend import CLIP_FRAMES
from gesturegen.registry import resolve_model_dir
from gesturegen.runtime import load_model
from gesturegen.sessions import get_session
from gesturegen.train.options import RUN_CONFIG

DEFAULT_MAX_CLIPS = 60  # clips evaluated by default: enough for a 32-d FTD, under a minute
DEFAULT_SAMPLES = 2  # generations per clip; 2 is the least that gives sample diversity
TEMPLATE_MODES = ("train", "normal", "gt")
RESULT_FORMAT = "gesturegen-evaluation"


def resolve_bundle(spec) -> Path:
    """A model bundle folder for `spec`: a bundle folder or a model name. A training run is
    exported to a bundle first (`gesturegen evaluate` does that; see cli/evaluate.py)."""
    path = Path(spec)
    if (path / CONFIG_FILE).is_file():
        return path
    if (path / RUN_CONFIG).is_file():
        raise ValueError(f"{spec}: a training run, not a model bundle; export it with "
                         f"`gesturegen export {spec} -o BUNDLE` (`gesturegen evaluate` does so "
                         f"itself) and pass the bundle")
    if path.exists():
        raise ValueError(f"{spec}: neither a model bundle (no model.json) nor a training run "
                         f"(no config.json)")
    return resolve_model_dir(spec)  # bundled and installed names, with the known list


def ftd_encoder_file(bundle: Path) -> Path | None:
    """The bundle's FTD feature extractor: its template encoder, else an FTD-only encoder
    (ftd_encoder.onnx, the FGD encoder an imported SDT-BP checkpoint carries); or None."""
    for name in (ENCODER_FILE, FTD_ENCODER_FILE):
        if (bundle / name).is_file():
            return bundle / name
    return None


@dataclass
class Extractor:
    """A pose-sequence encoder (template_encoder.onnx or ftd_encoder.onnx) used as FTD's
    feature extractor."""

    bundle: Path
    config: object
    session: object
    batch_ok: bool = True
    file: str = ENCODER_FILE

    @classmethod
    def load(cls, bundle: Path) -> "Extractor":
        onnx = ftd_encoder_file(bundle)
        if onnx is None:
            raise ValueError(f"{bundle}: no {ENCODER_FILE} (nor {FTD_ENCODER_FILE}), so no FTD "
                             f"extractor; pass --vae with a template-VAE model")
        return cls(bundle, ModelConfig.load(bundle / CONFIG_FILE), get_session(onnx),
                   file=onnx.name)

    @property
    def info(self) -> dict:
        return {"name": self.config.name, "path": str(self.bundle), "file": self.file,
                "sha256": sha256(self.bundle / self.file)}

    def encode(self, rel_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 64, 121, 2) comparison-space clips -> (mu, logvar) (N, D) each.

        Output pixels / the VAE's scale_factor = the stored pixels its statistics are in."""
        stored = np.swapaxes(rel_px, -1, -2) / self.config.scale_factor  # (N, 64, 2, 121)
        if self.config.hierarchical:
            stored = sk.to_hierarchical(stored)
        x = sk.normalize(stored, self.config.mean, self.config.std)
        mus, logvars = [], []
        step = 32 if self.batch_ok else 1
        for i in range(0, len(x), step):
            try:
                mu, lv = self.session.run(["mu", "logvar"], {"poses": x[i:i + step]})
            except Exception:  # an encoder exported with batch 1: go clip by clip
                if step == 1:
                    raise
                self.batch_ok = False
                return self.encode(rel_px)
            mus.append(mu)
            logvars.append(lv)
        return np.concatenate(mus), np.concatenate(logvars)


def load_clips(data_dir, split: str = "test", max_clips: int | None = DEFAULT_MAX_CLIPS):
    """Ground-truth clips of a speaker folder: (rel_px (N, 64, 121, 2), audio list, info).

    With more clips than `max_clips`, evenly spaced ones are taken (neighbouring SDT clips
    overlap by 59 of 64 frames, so the first N would be a few seconds of one video).
    """
    data_dir = Path(data_dir)
    ds = SDTDataset(data_dir, split)
    n = len(ds)
    if n < 2:
        raise ValueError(f"{data_dir}: split {split!r} has {n} usable clips; need at least 2")
    take = n if not max_clips or max_clips >= n else max_clips
    indices = np.unique(np.linspace(0, n - 1, take).round().astype(int))
    rel, audio, names = [], [], []
    scale = _data_scale(data_dir)
    for i in indices:
        item = ds[int(i)]
        r, _ = sk.to_relative(np.asarray(item["pose"], np.float32))  # (64, 3, 121)
        rel.append(np.swapaxes(r[:, :2], -1, -2) * (scale["scale_factor"] or 1.0))
        audio.append(np.asarray(item["audio"], np.float32))
        names.append(str(item.get("pose_fn", i)))
    info = {"dir": str(data_dir), "speaker": getattr(ds, "speaker", data_dir.name),
            "split": split, "available_clips": n, "num_clips": len(indices),
            "skipped": int(getattr(ds, "skipped", 0)), **scale}
    return np.stack(rel).astype(np.float64), audio, info


def _data_scale(data_dir: Path) -> dict:
    try:
        return {"scale_factor": float(load_stats(data_dir)["scale_factor"]),
                "scale_source": "stats.json"}
    except (ValueError, OSError, KeyError):
        return {"scale_factor": None, "scale_source": "model"}


def _templates_for(bundle: Path, model, mode: str, rng, gt_mu):
    """A function (clip index) -> template vector or None, by the evaluation's template mode."""
    kind, dim = model.config.template_kind, model.config.template_dim
    if kind == "none":
        return lambda i: None
    if mode == "gt":
        if gt_mu is None or gt_mu.shape[1] != dim:
            raise ValueError(f"{bundle}: template mode 'gt' needs this model's own template "
                             f"encoder (a VAE model); use --template-mode train or normal")
        return lambda i: gt_mu[i].astype(np.float32)
    rows = model.templates  # the runtime's (checked) templates.npy, or None
    if mode == "train" and rows is not None:
        return lambda i: rows[rng.integers(len(rows))]
    return lambda i: rng.standard_normal(dim).astype(np.float32)  # N(0, I), as the runtime


def generate(bundle: Path, audio, samples: int, seed: int, mode: str, data_scale: float,
             gt_mu=None, progress: bool = False) -> np.ndarray:
    """(K, N, 64, 121, 2) comparison-space generations for every clip's audio."""
    model = load_model(str(bundle))
    config = model.config
    rng = np.random.default_rng(seed)
    pick = _templates_for(bundle, model, mode, rng, gt_mu)
    rescale = data_scale / config.scale_factor
    out = np.zeros((samples, len(audio), CLIP_FRAMES, sk.NUM_LANDMARKS, 2))
    jobs = [(k, i) for k in range(samples) for i in range(len(audio))]
    for k, i in _progress(jobs, progress, f"generating ({config.name})"):
        template = pick(i)
        kp, _ = model.synthesize(audio[i], template=template) if template is not None else \
            model.synthesize(audio[i], seed=int(rng.integers(2 ** 31)))
        kp = np.asarray(kp, np.float64)
        if kp.shape[0] < CLIP_FRAMES:
            raise RuntimeError(f"{bundle}: the model gave {kp.shape[0]} frames for a "
                               f"{CLIP_FRAMES}-frame clip")
        rel = kp[:CLIP_FRAMES, sk.KEEP_121, :2] - kp[:CLIP_FRAMES, sk.NECK, None, :2]
        out[k, i] = rel * rescale
    return out


def _progress(items, enabled: bool, desc: str):
    if not enabled:
        return items
    from tqdm import tqdm  # lazily: only a shown progress bar needs it

    return tqdm(items, desc=desc, leave=False)


def score(pred: np.ndarray, gt: np.ndarray, audio, gt_codes=None, extractor=None,
          fps: float = 15.0) -> dict:
    """Metrics of K generations pred (K, N, 64, 121, 2) against gt (N, 64, 121, 2)."""
    k = pred.shape[0]
    flat = pred.reshape((-1,) + pred.shape[2:])
    gt_rep = np.concatenate([gt] * k)
    ref_speed = M.joint_mean_speed(gt, fps)
    row = {
        "l2": M.l2_distance(flat, gt_rep),
        "lip_sync_error": M.lip_sync_error(flat, gt_rep),
        "bc": _nanmean([M.beat_consistency(c, audio[i % len(gt)], fps, reference_speed=ref_speed)
                        for i, c in enumerate(flat)]),
        "l1_div": M.l1_diversity(flat),
        "sample_diversity": float(np.mean([M.sample_diversity(pred[:, i]) for i in
                                           range(pred.shape[1])])) if k > 1 else None,
        "jitter": M.jitter(flat),
        "motion": motion_summary(flat, [audio[i % len(gt)] for i in range(len(flat))], fps),
    }
    if extractor is not None and gt_codes is not None:
        mu, lv = extractor.encode(flat)
        # The ground truth is repeated K times, as the reference's TEST.MULTIPLE batch does, so
        # a perfect model scores 0 for any K (np.cov's ddof would otherwise differ).
        row.update(M.ftd(mu, np.concatenate([gt_codes[0]] * k), lv,
                         np.concatenate([gt_codes[1]] * k)))
        row["codes"] = mu  # for the template-space picture; dropped from the JSON
    return row


def _nanmean(values) -> float | None:
    v = np.asarray(values, np.float64)
    return float(np.nanmean(v)) if np.isfinite(v).any() else None


def ground_truth_row(gt, audio, fps: float = 15.0) -> dict:
    """The same field metrics on the real clips: what a perfect model would score."""
    ref = M.joint_mean_speed(gt, fps)
    shift = max(1, len(gt) // 2)  # another clip's audio: BC's chance level on this data
    return {"l2": 0.0, "lip_sync_error": 0.0, "ftd_mu": 0.0, "ftd_mu_logvar": 0.0,
            "bc": _nanmean([M.beat_consistency(c, a, fps, reference_speed=ref)
                            for c, a in zip(gt, audio)]),
            "bc_mismatched_audio": _nanmean([
                M.beat_consistency(c, audio[(i + shift) % len(gt)], fps, reference_speed=ref)
                for i, c in enumerate(gt)]),
            "l1_div": M.l1_diversity(gt), "sample_diversity": None, "jitter": M.jitter(gt),
            "motion": motion_summary(gt, audio, fps)}


def motion_summary(clips: np.ndarray, audio, fps: float = 15.0) -> dict:
    """Realism measures (gesturegen.realism) of each comparison-space clip (N, F, 121, 2), as
    (F, 137, 3) keypoints with the neck at the origin, with its audio; mean over the clips."""
    kp = sk.frames_major(sk.to_absolute(np.swapaxes(clips, -1, -2), np.zeros(2)))
    return realism.summarize(realism.measures(k, a, fps=fps) for k, a in zip(kp, audio))


def first_scale(bundles) -> float:
    """The first bundle's scale_factor: the speaker's scale when the data has no stats.json."""
    return float(ModelConfig.load(bundles[0] / CONFIG_FILE).scale_factor)


def evaluate(models, data_dir, split: str = "test", vae=None, samples: int = DEFAULT_SAMPLES,
             max_clips: int | None = DEFAULT_MAX_CLIPS, seed: int = 0, template_mode: str = "train",
             progress: bool = False, keep_codes: bool = False, specs=None) -> dict:
    """Evaluate one or more models (bundle folders or model names) on one split; `specs`
    are what each row records it was asked for [default: `models`]."""
    if not models:
        raise ValueError("give at least one model to evaluate")
    if template_mode not in TEMPLATE_MODES:
        raise ValueError(f"template mode {template_mode!r} is not one of {TEMPLATE_MODES}")
    bundles = [resolve_bundle(m) for m in models]
    gt, audio, info = load_clips(data_dir, split, max_clips)
    scale = info["scale_factor"]
    if scale is None:  # no stats.json: trust the first model's speaker
        scale = info["scale_factor"] = first_scale(bundles)
        gt = gt * scale  # load_clips left them in stored pixels
    extractor = pick_extractor(bundles, vae)
    gt_codes = extractor.encode(gt) if extractor else None
    rows = []
    for spec, bundle in zip(specs or models, bundles):
        t0 = time.perf_counter()
        config = ModelConfig.load(bundle / CONFIG_FILE)
        own = None
        if template_mode == "gt" and (bundle / ENCODER_FILE).is_file():
            own = Extractor.load(bundle).encode(gt)[0]
        pred = generate(bundle, audio, samples, seed, template_mode, scale, own, progress)
        row = score(pred, gt, audio, gt_codes, extractor, config.fps)
        row.update({"model": config.name, "spec": str(spec), "path": str(bundle),
                    "sha256": sha256(bundle / GENERATOR_FILE),
                    "template_kind": config.template_kind, "preset": config.preset,
                    "seconds": round(time.perf_counter() - t0, 2)})
        if not keep_codes:
            row.pop("codes", None)
        rows.append(row)
    result = {
        "format": RESULT_FORMAT, "version": 1, "data": info,
        "settings": {"samples": samples, "max_clips": max_clips, "seed": seed,
                     "template_mode": template_mode},
        "extractor": extractor.info if extractor else None,
        "ground_truth": ground_truth_row(gt, audio),
        "rows": rows,
    }
    if keep_codes and gt_codes is not None:
        result["gt_codes"] = gt_codes[0]
    return result


def pick_extractor(bundles, vae=None) -> Extractor | None:
    """--vae if given, else the first model that has a template encoder, else none (no FTD).
    One extractor serves every row: FTD values from different VAEs are not comparable."""
    if vae is not None:
        return Extractor.load(resolve_bundle(vae))
    for b in bundles:
        if ftd_encoder_file(b) is not None:
            return Extractor.load(b)
    return None


