"""Several speaker folders trained on as one: one CSV that lists every source's clips where
they are (no clip is copied), each keeping its split."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from gesturegen.data import sdt
from gesturegen.data.stats import STATS_NAME, write_stats
from gesturegen.files import atomic_path

__all__ = ["merge_speakers"]


def _from_out(path: str, source: Path, out: Path) -> str:
    """A clip path of `source`'s CSV as the merged CSV must spell it (absolute stays)."""
    return path if os.path.isabs(path) else os.path.relpath(source / path, out)


def merge_speakers(out_dir, sources, speaker: str | None = None, stats_from=None,
                   overwrite: bool = False) -> dict:
    """Write `out_dir/processed_137.csv` listing the clips of every speaker folder in
    `sources`, and its stats.json: a copy of `stats_from`'s (a model fine-tuned on the merged
    folder keeps the normalisation it learnt on that source) or, by default, computed over
    the merged training split. Returns a summary (rows per source and split)."""
    out = Path(out_dir)
    sources = [Path(s) for s in sources]
    if len(sources) < 2:
        raise ValueError("give two or more speaker folders to merge")
    if any(s.resolve() == out.resolve() for s in sources):
        raise ValueError(f"{out}: is one of the sources; merge into a new folder")
    tables = [sdt.read_rows(s) for s in sources]  # a folder without a CSV fails here
    if stats_from is not None and not (Path(stats_from) / STATS_NAME).is_file():
        raise ValueError(f"{stats_from}: has no {STATS_NAME} to keep; run `gesturegen "
                         f"dataset stats {stats_from}` first")
    sdt.check_target(out, overwrite)
    out.mkdir(parents=True, exist_ok=True)
    speaker = speaker or out.name
    columns = list(sdt.CSV_COLUMNS)
    merged, counts = [], []
    for source, rows in zip(sources, tables):
        for row in rows:
            columns += [c for c in row if c not in columns]
            merged.append({**row, "speaker": speaker,
                           **{k: _from_out(row[k], source, out)
                              for k in ("pose_fn", "audio_fn") if row.get(k)}})
        counts.append({"source": str(source), **{split: sum(
            r["dataset"].strip() in sdt.SPLIT_ALIASES[split] for r in rows)
            for split in sdt.SPLITS}})
    sdt.write_rows(out, merged, columns)
    if stats_from is not None:
        with atomic_path(out / STATS_NAME) as tmp:
            shutil.copyfile(Path(stats_from) / STATS_NAME, tmp)
    else:
        write_stats(out)
    return {"out": str(out), "speaker": speaker, "sources": counts, "clips": len(merged),
            "stats": str(stats_from) if stats_from is not None else "computed"}
