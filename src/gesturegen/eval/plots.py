"""Template-space pictures drawn with OpenCV: PCA scatters and decoded template directions."""

from __future__ import annotations

import tempfile
from pathlib import Path

import cv2
import numpy as np

from gesturegen.config import DECODER_FILE
from gesturegen.eval import evaluate as ev
from gesturegen.files import atomic_path
from gesturegen.render import contact_sheet
from gesturegen.runtime import load_model
from gesturegen.skeleton import model_space_to_keypoints

PANEL = (620, 560)  # (width, height) px of one scatter panel
MARGIN = 60  # px around a panel's plot area (room for the axis labels)
POINT_RADIUS = 3  # px
ALPHA = 0.55  # point opacity, so dense regions read darker
GREEN = (60, 160, 40)  # BGR, ground truth (and '+' directions), as the paper's figures
ORANGE = (0, 130, 255)  # BGR, generated (and '-' directions)
BLUE = (180, 110, 30)  # BGR, learned templates
DIRECTION_SIGMAS = 2.0  # a '+' code is the mean + 2 std along the direction
SHEET_EVERY = 8  # frames between contact-sheet tiles (64-frame clips -> 8 tiles a row)
TILE_HEIGHT = 200  # px per contact-sheet row
LABEL_WIDTH = 110  # px of the label column in front of the sheet
FONT = cv2.FONT_HERSHEY_SIMPLEX


def pca(x: np.ndarray, k: int = 2):
    """Principal axes of the rows of x -> (mean (D,), components (k, D), explained variance
    ratio (k,), std along each component (k,)). numpy SVD; components are unit rows."""
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or len(x) < 2:
        raise ValueError(f"PCA needs at least 2 vectors (N, D), got shape {x.shape}")
    mean = x.mean(axis=0)
    _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
    var = s ** 2 / (len(x) - 1)
    k = min(k, vt.shape[0])
    ratio = var[:k] / var.sum() if var.sum() > 0 else np.zeros(k)
    return mean, vt[:k], ratio, np.sqrt(var[:k])


def _panel(groups, title: str, axis_names) -> np.ndarray:
    """One scatter: groups = [(points (N, 2), BGR colour, label)], equal scale on both axes."""
    w, h = PANEL
    img = np.full((h, w, 3), 255, np.uint8)
    pts = np.concatenate([g[0] for g in groups if len(g[0])])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-9) * 1.08
    box = min(w, h) - 2 * MARGIN  # square plot area: equal aspect keeps spreads comparable
    x0, y0 = (w - box) // 2 + 10, (h - box) // 2 + 10

    def to_px(p):
        u = (p - centre) / half  # -> [-1, 1]
        return np.stack([x0 + (u[:, 0] + 1) * box / 2, y0 + (1 - u[:, 1]) * box / 2], 1)

    cv2.rectangle(img, (x0, y0), (x0 + box, y0 + box), (120, 120, 120), 1)
    zero = to_px(np.zeros((1, 2)))[0]
    if x0 < zero[0] < x0 + box:
        cv2.line(img, (int(zero[0]), y0), (int(zero[0]), y0 + box), (220, 220, 220), 1)
    if y0 < zero[1] < y0 + box:
        cv2.line(img, (x0, int(zero[1])), (x0 + box, int(zero[1])), (220, 220, 220), 1)
    for points, color, _ in groups:
        layer = img.copy()
        for x, y in to_px(points):
            cv2.circle(layer, (int(round(x)), int(round(y))), POINT_RADIUS, color, -1, cv2.LINE_AA)
        img = cv2.addWeighted(layer, ALPHA, img, 1 - ALPHA, 0)
    cv2.putText(img, title, (x0, y0 - 48), FONT, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, axis_names[0], (x0 + box // 2 - 40, y0 + box + 22), FONT, 0.45,
                (60, 60, 60), 1, cv2.LINE_AA)
    cv2.putText(img, axis_names[1], (x0 - 10, y0 - 8), FONT, 0.45, (60, 60, 60), 1, cv2.LINE_AA)
    for i, (points, color, label) in enumerate(groups):  # legend above the box, clear of data
        y = y0 - 30 + 16 * i
        cv2.circle(img, (x0 + box - 150, y - 4), 5, color, -1, cv2.LINE_AA)
        cv2.putText(img, f"{label} ({len(points)})", (x0 + box - 140, y), FONT, 0.45,
                    (0, 0, 0), 1, cv2.LINE_AA)
    return img


def _write_png(path, img: np.ndarray) -> Path:
    path = Path(path)
    ok, data = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError(f"OpenCV could not encode {path}")
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data.tobytes())
    return path


def _axis_names(ratio) -> tuple[str, str]:
    return (f"PC1 ({100 * ratio[0]:.0f}% var.)",
            f"PC2 ({100 * ratio[1]:.0f}% var.)" if len(ratio) > 1 else "PC2")


def _project(x, mean, comps) -> np.ndarray:
    p = (np.asarray(x, np.float64) - mean) @ comps.T
    return p if p.shape[1] == 2 else np.pad(p, ((0, 0), (0, 2 - p.shape[1])))


def template_plot(model, out_png, data_dir=None, split: str = "test", max_clips=None, vae=None,
                  seed: int = 0) -> dict:
    """PNG of the template space: learned templates in 2D PCA and, with `data_dir`, the VAE
    encodings of ground-truth and generated test clips in one PCA basis fitted to both."""
    bundle = ev.resolve_bundle(model)
    panels, notes = [], []
    learned = load_model(str(bundle)).templates  # the runtime's checked templates.npy
    if learned is not None:
        rows = learned.astype(np.float64)
        mean, comps, ratio, _ = pca(rows)
        panels.append(_panel([(_project(rows, mean, comps), BLUE, "templates")],
                             f"learned templates: {bundle.name}", _axis_names(ratio)))
        notes.append(f"{len(rows)} templates, PC1+PC2 {100 * ratio.sum():.0f}% of variance")
    if data_dir is not None:
        img, note = _encodings_panel(bundle, data_dir, split, max_clips, vae, seed)
        panels.append(img)
        notes.append(note)
    if not panels:
        raise ValueError(f"{bundle}: no templates.npy to plot (template kind none?); give "
                         f"--data to plot encoded clips instead")
    path = _write_png(out_png, np.concatenate(panels, axis=1))
    return {"path": str(path), "summary": "; ".join(notes)}


def _encodings_panel(bundle, data_dir, split, max_clips, vae, seed):
    extractor = ev.pick_extractor([bundle], vae)
    if extractor is None:
        raise ValueError(f"{bundle}: no template encoder to encode clips with; pass --vae")
    gt, audio, info = ev.load_clips(data_dir, split, max_clips)
    if info["scale_factor"] is None:
        gt = gt * ev.first_scale([bundle])
        info["scale_factor"] = ev.first_scale([bundle])
    pred = ev.generate(bundle, audio, 1, seed, "train", info["scale_factor"])[0]
    mu_gt, mu_gen = extractor.encode(gt)[0], extractor.encode(pred)[0]
    mean, comps, ratio, _ = pca(np.concatenate([mu_gt, mu_gen]))
    p_gt, p_gen = _project(mu_gt, mean, comps), _project(mu_gen, mean, comps)
    img = _panel([(p_gt, GREEN, "ground truth"), (p_gen, ORANGE, "generated")],
                 f"VAE encodings ({extractor.config.name}), {info['speaker']}/{split}",
                 _axis_names(ratio))
    spread = lambda p: float(np.sqrt(((p - p.mean(0)) ** 2).sum(1).mean()))  # noqa: E731
    note = (f"{len(p_gt)} clips: spread (rms radius in PC1/PC2) ground truth "
            f"{spread(p_gt):.2f}, generated {spread(p_gen):.2f}")
    return img, note


def direction_codes(rows, directions: int, dim: int):
    """Codes for the top PCA directions of `rows` and their opposites: mean +/- 2 std along
    each -> (2 * directions, dim), order +PC1, -PC1, +PC2, ... (with no rows: N(0, I) axes)."""
    if rows is not None and len(rows) > 2:
        mean, comps, _, std = pca(rows, directions)
    else:
        mean, comps, std = np.zeros(dim), np.eye(dim)[:directions], np.ones(directions)
    codes = []
    for v, s in zip(comps, std):
        codes += [mean + DIRECTION_SIGMAS * s * v, mean - DIRECTION_SIGMAS * s * v]
    return np.asarray(codes, np.float32)


def decode_sheet(model, out_png, directions: int = 3, vae=None) -> dict:
    """Contact sheet of the VAE decoder's gestures for the templates' top PCA directions (+,
    green label) and their opposites (-, orange label): the paper's semantic-symmetry figure."""
    with tempfile.TemporaryDirectory(prefix="gg-sheet-") as work:
        bundle = ev.resolve_bundle(vae if vae is not None else model)
        if not (bundle / DECODER_FILE).is_file():
            raise ValueError(f"{bundle}: no {DECODER_FILE} to decode templates with; "
                             f"--decode needs a template-VAE model (pass --vae)")
        m = load_model(str(bundle))
        cfg = m.config
        rows = None if m.templates is None else m.templates.astype(np.float64)
        codes = direction_codes(rows, directions, cfg.template_dim)
        clips = m.decode_template(codes)  # (2k, 64, 2, 121) normalized
        frames = np.concatenate([model_space_to_keypoints(c, cfg)[::SHEET_EVERY] for c in clips])
        per_row = -(-clips.shape[1] // SHEET_EVERY)
        tmp_png = Path(work) / "sheet.png"
        contact_sheet(frames, tmp_png, every=1, columns=per_row, tile_height=TILE_HEIGHT)
        sheet = cv2.imread(str(tmp_png))
        img = _label_rows(sheet, len(codes))
        path = _write_png(out_png, img)
    source = "templates.npy PCA" if rows is not None and len(rows) > 2 else "N(0, I) axes"
    return {"path": str(path), "summary": f"{len(codes)} decoded clips ({directions} directions "
                                          f"of {source}, +/-{DIRECTION_SIGMAS:g} std), "
                                          f"every {SHEET_EVERY}th frame"}


def _label_rows(sheet: np.ndarray, n_rows: int) -> np.ndarray:
    """A label column ('PC1 +' in green, 'PC1 -' in orange) in front of each sheet row."""
    h = sheet.shape[0] // n_rows
    labels = np.full((sheet.shape[0], LABEL_WIDTH, 3), 255, np.uint8)
    for r in range(n_rows):
        sign, color = ("+", GREEN) if r % 2 == 0 else ("-", ORANGE)
        y = r * h
        cv2.rectangle(labels, (4, y + 4), (12, y + h - 4), color, -1)
        cv2.putText(labels, f"PC{r // 2 + 1} {sign}", (20, y + h // 2 + 8), FONT, 0.7, color, 2,
                    cv2.LINE_AA)
        if r:
            cv2.line(sheet, (0, y), (sheet.shape[1], y), (200, 200, 200), 1)
    return np.concatenate([labels, sheet], axis=1)


CURVE_COLORS = [(200, 120, 30), (0, 130, 255), (60, 160, 40), (40, 40, 200), (150, 60, 150),
                (120, 120, 120)]  # BGR, one per series


def line_plot(series: dict, out_png, title: str = "", xlabel: str = "", ylabel: str = "",
              size=(900, 520), log_y: bool = False) -> Path:
    """PNG of named curves {name: (x, y)} on shared axes (OpenCV; e.g. training-loss curves)."""
    w, h = size
    left, right, top, bottom = 80, 20, 50, 50
    img = np.full((h, w, 3), 255, np.uint8)
    data = {k: (np.asarray(x, np.float64), np.asarray(y, np.float64))
            for k, (x, y) in series.items()}
    data = {k: (x, np.log10(np.maximum(y, 1e-12)) if log_y else y) for k, (x, y) in data.items()
            if len(x) > 1}
    if not data:
        raise ValueError(f"{out_png}: no series with at least 2 points to plot")
    xs = np.concatenate([x for x, _ in data.values()])
    ys = np.concatenate([y for _, y in data.values()])
    (x0, x1), (y0, y1) = (xs.min(), xs.max()), (ys.min(), ys.max())
    y0, y1 = y0 - 0.03 * (y1 - y0 + 1e-12), y1 + 0.03 * (y1 - y0 + 1e-12)
    def px(x, y):
        return np.stack([left + (x - x0) / (x1 - x0 + 1e-12) * (w - left - right),
                         top + (y1 - y) / (y1 - y0) * (h - top - bottom)], 1)

    cv2.rectangle(img, (left, top), (w - right, h - bottom), (120, 120, 120), 1)
    for frac in np.linspace(0, 1, 5):  # y ticks
        yv = y0 + frac * (y1 - y0)
        yy = int(px(np.array([x0]), np.array([yv]))[0, 1])
        cv2.line(img, (left, yy), (w - right, yy), (230, 230, 230), 1)
        label = f"{10 ** yv:.3g}" if log_y else f"{yv:.3g}"
        cv2.putText(img, label, (8, yy + 4), FONT, 0.4, (60, 60, 60), 1, cv2.LINE_AA)
    for frac in np.linspace(0, 1, 5):  # x ticks
        xv = x0 + frac * (x1 - x0)
        xx = int(px(np.array([xv]), np.array([y0]))[0, 0])
        cv2.putText(img, f"{xv:.0f}", (xx - 12, h - bottom + 18), FONT, 0.4, (60, 60, 60), 1,
                    cv2.LINE_AA)
    for i, (name, (x, y)) in enumerate(data.items()):
        color = CURVE_COLORS[i % len(CURVE_COLORS)]
        pts = np.round(px(x, y)).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], False, color, 2, cv2.LINE_AA)
        cv2.line(img, (w - right - 250, top + 20 + 22 * i), (w - right - 220, top + 20 + 22 * i),
                 color, 3, cv2.LINE_AA)
        cv2.putText(img, name, (w - right - 212, top + 25 + 22 * i), FONT, 0.5, (0, 0, 0), 1,
                    cv2.LINE_AA)
    cv2.putText(img, title, (left, 30), FONT, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, (w // 2 - 30, h - 12), FONT, 0.45, (60, 60, 60), 1, cv2.LINE_AA)
    cv2.putText(img, ylabel, (left, top - 6), FONT, 0.45, (60, 60, 60), 1, cv2.LINE_AA)
    return _write_png(out_png, img)
