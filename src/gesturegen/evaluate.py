"""The evaluate table: models' gestures on a speaker's test clips against the ground truth.

Comparison space: every clip, generated or real, is taken neck-relative (the 121 landmarks
minus the neck) in output pixels, i.e. stored pixels x the evaluated speaker's scale_factor,
which is the space of the reference implementation's ``evaluate_step`` (denormalised,
hierarchy undone, x scale_factor). A model's output (neck at its anchor, x its own
scale_factor) is brought there by subtracting the neck and rescaling by
``data scale_factor / model scale_factor`` (1 when the model was trained on that speaker).
"""

from __future__ import annotations

import csv
import io
import json
import math
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gesturegen import metrics as M
from gesturegen import realism
from gesturegen import skeleton as sk
from gesturegen.config import ENCODER_FILE, FTD_ENCODER_FILE, file_sha256
from gesturegen.files import atomic_path
from gesturegen.frontend import CLIP_FRAMES

DEFAULT_MAX_CLIPS = 60  # clips evaluated by default: enough for a 32-d FTD, under a minute
DEFAULT_SAMPLES = 2  # generations per clip; 2 is the least that gives sample diversity
TEMPLATE_MODES = ("train", "normal", "gt")
RESULT_FORMAT = "gesturegen-evaluation"
COLUMNS = [  # (key, table header, format) in the order the table prints them
    ("l2", "L2 dist.", "{:.1f}"), ("lip_sync_error", "E_lip", "{:.3f}"),
    ("ftd_mu", "FTD", "{:.3f}"), ("ftd_mu_logvar", "FTD(mu,lv)", "{:.3f}"),
    ("bc", "BC", "{:.3f}"), ("l1_div", "L1div", "{:.1f}"),
    ("sample_diversity", "SampleDiv", "{:.1f}"), ("jitter", "Jitter", "{:.2f}"),
]


def resolve_bundle(spec, workdir=None) -> Path:
    """A model bundle folder for `spec`: a bundle folder, a training run folder (exported to
    a bundle under `workdir` first) or the name of a bundled model."""
    path = Path(spec)
    if (path / "model.json").is_file():
        return path
    if (path / "config.json").is_file():
        return _export_run(path, workdir)
    if path.exists():
        raise ValueError(f"{spec}: neither a model bundle (no model.json) nor a training run "
                         f"(no config.json)")
    from gesturegen.runtime import resolve_model_dir  # bundled names, with the known list

    return resolve_model_dir(spec)


def _export_run(run_dir: Path, workdir) -> Path:
    """Export a training run to a temporary bundle (needs the train extra: torch)."""
    try:
        from gesturegen.train import export as export_mod  # lazily: torch only for runs
    except ImportError as e:
        raise RuntimeError(f"{run_dir}: evaluating a training run needs gesturegen[train] "
                           f"(torch); export it with `gesturegen export` and pass the "
                           f"bundle") from e
    out = Path(workdir or tempfile.mkdtemp(prefix="gg-eval-")) / run_dir.name
    fn = getattr(export_mod, "export_run", None) or getattr(export_mod, "export")
    fn(run_dir, out)
    return out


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
        from gesturegen.config import ModelConfig

        onnx = ftd_encoder_file(bundle)
        if onnx is None:
            raise ValueError(f"{bundle}: no {ENCODER_FILE} (nor {FTD_ENCODER_FILE}), so no FTD "
                             f"extractor; pass --vae with a template-VAE model")
        return cls(bundle, ModelConfig.load(bundle / "model.json"), _session(onnx),
                   file=onnx.name)

    @property
    def info(self) -> dict:
        return {"name": self.config.name, "path": str(self.bundle), "file": self.file,
                "sha256": file_sha256(self.bundle / self.file)}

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


def _session(path: Path):
    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.log_severity_level = 3
    try:
        return ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as e:  # onnxruntime raises its own exception types
        raise RuntimeError(f"{path}: onnxruntime could not load it ({e})") from e


def load_clips(data_dir, split: str = "test", max_clips: int | None = DEFAULT_MAX_CLIPS):
    """Ground-truth clips of a speaker folder: (rel_px (N, 64, 121, 2), audio list, info).

    With more clips than `max_clips`, evenly spaced ones are taken (neighbouring SDT clips
    overlap by 59 of 64 frames, so the first N would be a few seconds of one video).
    """
    from gesturegen.data.sdt import SDTDataset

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
        from gesturegen.data.stats import load_stats

        return {"scale_factor": float(load_stats(data_dir)["scale_factor"]),
                "scale_source": "stats.json"}
    except (ValueError, OSError, KeyError, ImportError):
        return {"scale_factor": None, "scale_source": "model"}


def _templates_for(bundle: Path, config, mode: str, rng, gt_mu):
    """A function (clip index) -> template vector or None, by the evaluation's template mode."""
    kind, dim = config.template_kind, config.template_dim
    if kind == "none":
        return lambda i: None
    if mode == "gt":
        if gt_mu is None or gt_mu.shape[1] != dim:
            raise ValueError(f"{bundle}: template mode 'gt' needs this model's own template "
                             f"encoder (a VAE model); use --template-mode train or normal")
        return lambda i: gt_mu[i].astype(np.float32)
    table = bundle / "templates.npy"
    if mode == "train" and table.is_file():
        rows = np.load(table, allow_pickle=False).astype(np.float32)
        return lambda i: rows[rng.integers(len(rows))]
    return lambda i: rng.standard_normal(dim).astype(np.float32)  # N(0, I), as the runtime


def generate(bundle: Path, audio, samples: int, seed: int, mode: str, data_scale: float,
             gt_mu=None, progress: bool = False) -> np.ndarray:
    """(K, N, 64, 121, 2) comparison-space generations for every clip's audio."""
    import gesturegen
    from gesturegen.config import ModelConfig

    config = ModelConfig.load(bundle / "model.json")
    model = gesturegen.load_model(str(bundle))
    rng = np.random.default_rng(seed)
    pick = _templates_for(bundle, config, mode, rng, gt_mu)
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
    from tqdm import tqdm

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


def _first_scale(models) -> float:
    from gesturegen.config import ModelConfig

    return float(ModelConfig.load(models[0] / "model.json").scale_factor)


def evaluate(models, data_dir, split: str = "test", vae=None, samples: int = DEFAULT_SAMPLES,
             max_clips: int | None = DEFAULT_MAX_CLIPS, seed: int = 0, template_mode: str = "train",
             progress: bool = False, keep_codes: bool = False) -> dict:
    """Evaluate one or more models (bundle folders, run folders or bundled names) on one split."""
    from gesturegen.config import ModelConfig

    if not models:
        raise ValueError("give at least one model to evaluate")
    if template_mode not in TEMPLATE_MODES:
        raise ValueError(f"template mode {template_mode!r} is not one of {TEMPLATE_MODES}")
    with tempfile.TemporaryDirectory(prefix="gg-eval-") as work:
        bundles = [resolve_bundle(m, work) for m in models]
        gt, audio, info = load_clips(data_dir, split, max_clips)
        scale = info["scale_factor"]
        if scale is None:  # no stats.json: trust the first model's speaker
            scale = info["scale_factor"] = _first_scale(bundles)
            gt = gt * scale  # load_clips left them in stored pixels
        extractor = _pick_extractor(bundles, vae, work)
        gt_codes = extractor.encode(gt) if extractor else None
        rows = []
        for spec, bundle in zip(models, bundles):
            t0 = time.perf_counter()
            config = ModelConfig.load(bundle / "model.json")
            own = None
            if template_mode == "gt" and (bundle / "template_encoder.onnx").is_file():
                own = Extractor.load(bundle).encode(gt)[0]
            pred = generate(bundle, audio, samples, seed, template_mode, scale, own, progress)
            row = score(pred, gt, audio, gt_codes, extractor, config.fps)
            row.update({"model": config.name, "spec": str(spec), "path": str(bundle),
                        "sha256": file_sha256(bundle / "generator.onnx"),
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


def _pick_extractor(bundles, vae, work) -> Extractor | None:
    """--vae if given, else the first model that has a template encoder, else none (no FTD).
    One extractor serves every row: FTD values from different VAEs are not comparable."""
    if vae is not None:
        return Extractor.load(resolve_bundle(vae, work))
    for b in bundles:
        if ftd_encoder_file(b) is not None:
            return Extractor.load(b)
    return None


def _fmt(value, spec: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return spec.format(value)


def format_table(result: dict) -> str:
    """The paper-style table: one row per model plus the ground truth."""
    header = ["model"] + [h for _, h, _ in COLUMNS]
    lines = [[r["model"]] + [_fmt(r.get(k), f) for k, _, f in COLUMNS] for r in result["rows"]]
    truth = result["ground_truth"]
    lines.append(["(ground truth)"] + [_fmt(truth.get(k), f) for k, _, f in COLUMNS])
    widths = [max(len(x[c]) for x in [header] + lines) for c in range(len(header))]
    fmt_line = lambda cells: "  ".join(  # noqa: E731
        c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(cells, widths)))
    d, ex = result["data"], result["extractor"]
    out = [f"{d['speaker']} / {d['split']}: {d['num_clips']} of {d['available_clips']} clips, "
           f"{result['settings']['samples']} sample(s) each, templates: "
           f"{result['settings']['template_mode']}",
           fmt_line(header), fmt_line(["-" * w for w in widths])]
    out += [fmt_line(x) for x in lines]
    chance = result["ground_truth"].get("bc_mismatched_audio")
    if chance is not None:
        out.append(f"BC chance level (ground truth against another clip's audio): {chance:.3f}")
    out.append(f"FTD extractor: {ex['name']} ({ex.get('file', ENCODER_FILE)} sha256 "
               f"{ex['sha256'][:12]})" if ex else "FTD extractor: none (no template encoder; pass --vae)")
    if "motion" in truth:
        out += ["", "motion (gesturegen.realism, mean over the clips; Oliver: the paper's "
                    "released model)", motion_table(result)]
    return "\n".join(out)


def motion_table(result: dict) -> str:
    """The realism measures: one column per model, the ground truth's and Oliver's beside."""
    columns = {}
    for i, r in enumerate(result["rows"]):
        name = r["model"] if r["model"] not in columns else f"{r['model']} ({i + 1})"
        columns[name] = r.get("motion") or {}
    columns["(ground truth)"] = result["ground_truth"].get("motion") or {}
    columns["Oliver"] = realism.OLIVER
    return realism.format_table(columns)


def _plain(obj):
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items() if not isinstance(v, np.ndarray)}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_results(result: dict, json_path) -> tuple[Path, Path]:
    """results.json (everything) and results.csv beside it (one line per row)."""
    json_path = Path(json_path)
    csv_path = json_path.with_suffix(".csv")
    with atomic_path(json_path) as tmp:
        Path(tmp).write_text(json.dumps(_plain(result), indent=1) + "\n")
    buf = io.StringIO()
    keys = ["model"] + [k for k, _, _ in COLUMNS] + ["seconds", "template_kind", "preset", "sha256"]
    writer = csv.DictWriter(buf, fieldnames=keys + ["extractor_sha256"], extrasaction="ignore")
    writer.writeheader()
    ex = result["extractor"]["sha256"] if result["extractor"] else ""
    for row in result["rows"] + [dict(result["ground_truth"], model="(ground truth)")]:
        writer.writerow({**{k: _plain(row.get(k)) for k in keys}, "extractor_sha256": ex})
    with atomic_path(csv_path) as tmp:
        Path(tmp).write_text(buf.getvalue())
    return json_path, csv_path
