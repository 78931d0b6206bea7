"""Folder of audio -> folder of outputs: sorted walk, mirrored paths, resume, jobs, isolation."""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import multiprocessing
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

AUDIO_SUFFIXES = (".wav", ".flac", ".ogg", ".oga", ".mp3", ".aiff", ".aif", ".opus")
FORMAT_SUFFIX = {"json": ".json", "npz": ".npz", "mp4": ".mp4", "openpose": ""}
SEED_MODULUS = 2 ** 31  # per-file seeds stay within what every RNG takes

__all__ = ["find_audio", "file_seed", "output_path", "write_output", "run_batch", "BatchResult"]


def find_audio(in_dir, pattern: str | None = None) -> list[Path]:
    """Audio files under in_dir (relative paths, sorted); `pattern` is a glob such as
    '**/*.wav' relative to in_dir, else every file with a known audio suffix."""
    root = Path(in_dir)
    if not root.is_dir():
        raise ValueError(f"{root}: not a folder; batch takes a folder of audio files")
    if pattern:
        found = [p for p in root.glob(pattern) if p.is_file()]
    else:
        found = [p for p in root.rglob("*")
                 if p.is_file() and p.suffix.lower() in AUDIO_SUFFIXES]
    rels = [p.relative_to(root) for p in found if not p.name.startswith(".")]
    return sorted(rels, key=lambda p: p.as_posix())


def file_seed(base_seed: int, rel) -> int:
    """Seed of one file from the base seed and its relative path, the same in any run order."""
    key = f"{int(base_seed)}:{Path(rel).as_posix()}".encode()
    return int.from_bytes(hashlib.sha256(key).digest()[:8], "big") % SEED_MODULUS


def output_path(out_dir, rel, fmt: str) -> Path:
    """OUT_DIR/<rel without suffix><format suffix> (an OpenPose output is a folder)."""
    if fmt not in FORMAT_SUFFIX:
        raise ValueError(f"unknown format {fmt!r}; use one of {', '.join(FORMAT_SUFFIX)}")
    rel = Path(rel)
    return Path(out_dir) / rel.parent / (rel.stem + FORMAT_SUFFIX[fmt])


def numbered_path(path, k: int) -> Path:
    """`<stem>_<k><ext>` beside path, for --num-samples."""
    path = Path(path)
    return path.with_name(f"{path.stem}_{k}{path.suffix}")


def write_output(path, keypoints, meta: dict, audio=None) -> None:
    """Write keypoints in the format `path` names (.json, .npz, .mp4, or a folder), atomically.

    `audio` (path or 16 kHz wave) is muxed into an MP4."""
    path = Path(path)
    if path.suffix.lower() == ".mp4":
        from gesturegen.render import render_video

        canvas = (int(meta["canvas"]["width"]), int(meta["canvas"]["height"]))
        render_video(keypoints, path, fps=float(meta.get("fps", 15.0)), audio=audio,
                     size=canvas, canvas=canvas)
    else:
        from gesturegen.writers import write_keypoints

        write_keypoints(path, keypoints, meta)


@dataclass
class BatchResult:
    done: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    failed: list = field(default_factory=list)  # (relative path, message)

    def summary(self) -> str:
        text = (f"{len(self.done)} written, {len(self.skipped)} skipped (already there), "
                f"{len(self.failed)} failed")
        return text + "".join(f"\n  failed: {rel}: {msg}" for rel, msg in self.failed)


def _one(task: tuple) -> tuple:
    """Worker: synthesize one file. Returns (rel, None) or (rel, error message)."""
    model_dir, src, dst, rel, seed, size = task
    from gesturegen.runtime import load_model, read_wave

    try:
        model = load_model(model_dir, threads=1)  # one intra-op thread per job, cached
        wave, name = read_wave(src)
        keypoints, meta = model.synthesize(wave, seed=seed, size=size)
        meta["audio"]["file"] = name
        write_output(dst, keypoints, meta, audio=wave)
        return rel, None
    except (ValueError, RuntimeError, OSError) as e:
        return rel, " ".join(str(e).split()) or type(e).__name__


def _tasks(in_dir, out_dir, model_dir, fmt, overwrite, pattern, seed, size, result):
    tasks = []
    for rel in find_audio(in_dir, pattern):
        dst = output_path(out_dir, rel, fmt)
        if dst.exists() and not overwrite:
            result.skipped.append(rel.as_posix())
            continue
        tasks.append((model_dir, str(Path(in_dir) / rel), str(dst), rel.as_posix(),
                      file_seed(seed, rel), size))
    return tasks


def run_batch(in_dir, out_dir, model="default", fmt: str = "json", jobs: int = 1,
              overwrite: bool = False, pattern: str | None = None, seed: int = 0,
              size=None, progress: bool = True) -> BatchResult:
    """Synthesize every audio file under in_dir into out_dir; a bad file is recorded, not fatal.

    Every job runs onnxruntime on one thread, so results do not depend on `jobs`.
    """
    from gesturegen.config import CONFIG_FILE, ModelConfig
    from gesturegen.runtime import resolve_model_dir

    model_dir = str(resolve_model_dir(model))
    ModelConfig.load(Path(model_dir) / CONFIG_FILE)  # fail early, before any worker starts
    if Path(out_dir).resolve() == Path(in_dir).resolve():
        raise ValueError(f"{out_dir}: the output folder must differ from the input folder")
    result = BatchResult()
    tasks = _tasks(in_dir, out_dir, model_dir, fmt, overwrite, pattern, seed, size, result)
    bar = None
    if progress and tasks:
        from tqdm import tqdm

        bar = tqdm(total=len(tasks), unit="file", file=sys.stderr, leave=False)
    for rel, error in _execute(tasks, jobs):
        (result.done.append(rel) if error is None else result.failed.append((rel, error)))
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    result.done.sort()
    result.failed.sort()
    return result


def _execute(tasks, jobs: int):
    if jobs <= 1 or len(tasks) <= 1:
        for task in tasks:
            yield _one(task)
        return
    # spawn: workers start clean (no onnxruntime thread pools inherited through fork)
    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=min(jobs, len(tasks)), mp_context=ctx,
                                initializer=_worker_init) as pool:
        for fut in cf.as_completed([pool.submit(_one, t) for t in tasks]):
            yield fut.result()


def _worker_init() -> None:
    # Each worker is one job on one core: keep numpy's BLAS from starting its own threads.
    os.environ.setdefault("OMP_NUM_THREADS", "1")
