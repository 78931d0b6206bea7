"""The evaluate table, its motion table, and results.json / results.csv."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np

from gesturegen import realism
from gesturegen.config import ENCODER_FILE
from gesturegen.files import atomic_path

COLUMNS = [  # (key, table header, format) in the order the table prints them
    ("l2", "L2 dist.", "{:.1f}"), ("lip_sync_error", "E_lip", "{:.3f}"),
    ("ftd_mu", "FTD", "{:.3f}"), ("ftd_mu_logvar", "FTD(mu,lv)", "{:.3f}"),
    ("bc", "BC", "{:.3f}"), ("l1_div", "L1div", "{:.1f}"),
    ("sample_diversity", "SampleDiv", "{:.1f}"), ("jitter", "Jitter", "{:.2f}"),
]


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


def _json_ready(obj):
    if isinstance(obj, dict):
        return {k: _json_ready(v) for k, v in obj.items() if not isinstance(v, np.ndarray)}
    if isinstance(obj, (list, tuple)):
        return [_json_ready(v) for v in obj]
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
        Path(tmp).write_text(json.dumps(_json_ready(result), indent=1) + "\n")
    buf = io.StringIO()
    keys = ["model"] + [k for k, _, _ in COLUMNS] + ["seconds", "template_kind", "preset", "sha256"]
    writer = csv.DictWriter(buf, fieldnames=keys + ["extractor_sha256"], extrasaction="ignore")
    writer.writeheader()
    ex = result["extractor"]["sha256"] if result["extractor"] else ""
    for row in result["rows"] + [dict(result["ground_truth"], model="(ground truth)")]:
        writer.writerow({**{k: _json_ready(row.get(k)) for k in keys}, "extractor_sha256": ex})
    with atomic_path(csv_path) as tmp:
        Path(tmp).write_text(buf.getvalue())
    return json_path, csv_path
