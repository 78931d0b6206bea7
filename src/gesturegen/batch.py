"""Folder of audio -> folder of outputs: sorted walk, mirrored paths, resume, jobs, isolation."""

from __future__ import annotations

import contextlib
import hashlib
import os
import sys
from dataclasses import dataclass, field
from pathlib import Path

from gesturegen.audio import AUDIO_SUFFIXES, read_wave
from gesturegen.cluster import require_ray, run_on_cluster
from gesturegen.config import CONFIG_FILE, ModelConfig
from gesturegen.formats import FORMAT_SUFFIX
from gesturegen.pool import Interrupted, Pool, signals_raise
from gesturegen.resume import output_state, remove_stale_temporaries
from gesturegen.runtime import load_model, resolve_model_dir
from gesturegen.writers import write_output

SEED_MODULUS = 2 ** 31  # per-file seeds stay within what every RNG takes
LOCK_FILE = ".gesturegen-batch.lock"  # in OUT_DIR while a batch writes there

__all__ = ["find_audio", "file_seed", "output_path", "plan_outputs", "run_batch", "BatchResult",
           "Interrupted"]


def _hidden(rel: Path) -> bool:
    return any(part.startswith(".") for part in rel.parts)


def _check_pattern(pattern: str) -> None:
    parts = Path(pattern).parts
    if Path(pattern).is_absolute() or ".." in parts:
        raise ValueError(f"--glob {pattern!r}: patterns are relative to IN_DIR and may not "
                         f"leave it (no absolute paths, no '..')")


def find_audio(in_dir, pattern: str | None = None) -> list[Path]:
    """Audio files under in_dir (relative paths, sorted); `pattern` is a glob such as
    '**/*.wav' relative to in_dir, else every file with a known audio suffix. Hidden files and
    folders are skipped, and nothing outside in_dir is ever taken."""
    root = Path(in_dir)
    if not root.is_dir():
        raise ValueError(f"{root}: not a folder; batch takes a folder of audio files")
    if pattern:
        _check_pattern(pattern)
        found = [p for p in root.glob(pattern) if p.is_file()]
    else:
        found = [p for p in root.rglob("*")
                 if p.is_file() and p.suffix.lower() in AUDIO_SUFFIXES]
    real_root = root.resolve()
    rels = [p.relative_to(root) for p in found]
    # A symlink may still point out of in_dir; resolve() follows it.
    rels = [r for r in rels if not _hidden(r) and (root / r).resolve().is_relative_to(real_root)]
    return sorted(rels, key=lambda p: p.as_posix())


def _key(rel) -> bytes:
    # surrogateescape: a file name that is not valid UTF-8 keeps its own bytes
    return Path(rel).as_posix().encode("utf-8", "surrogateescape")


def display(rel) -> str:
    """A relative path as text that can always be printed (undecodable bytes as \\xNN)."""
    return _key(rel).decode("utf-8", "backslashreplace")


def file_seed(base_seed: int, rel) -> int:
    """Seed of one file from the base seed and its relative path, the same in any run order."""
    key = f"{int(base_seed)}:".encode() + _key(rel)
    return int.from_bytes(hashlib.sha256(key).digest()[:8], "big") % SEED_MODULUS


def output_path(out_dir, rel, fmt: str, keep_suffix: bool = False) -> Path:
    """OUT_DIR/<rel without suffix><format suffix> (an OpenPose output is a folder);
    `keep_suffix` keeps the audio suffix (`x_wav.json`), for names that would collide."""
    if fmt not in FORMAT_SUFFIX:
        raise ValueError(f"unknown format {fmt!r}; use one of {', '.join(FORMAT_SUFFIX)}")
    rel = Path(rel)
    stem = rel.stem + (f"_{rel.suffix[1:]}" if keep_suffix and rel.suffix else "")
    return Path(out_dir) / rel.parent / (stem + FORMAT_SUFFIX[fmt])


def plan_outputs(rels, out_dir, fmt: str) -> tuple[dict, list]:
    """Output path of each input -> ({rel: path}, [(rel, message)] for inputs refused).

    Names that would collide (`x.wav` and `x.flac`; `d.wav` as an OpenPose folder `d` and
    `d/b.wav`; case-only differences, which collide on some file systems) keep their audio
    suffix: `x_wav.json`, `x_flac.json`. What still collides is refused with the list."""
    def fold(path):
        return os.fspath(path).casefold()

    plain = {rel: output_path(out_dir, rel, fmt) for rel in rels}
    taken: dict = {}
    for rel, dst in plain.items():
        taken.setdefault(fold(dst), []).append(rel)
    parents = {fold(p) for dst in plain.values() for p in dst.parents}
    clash = {rel for rels_ in taken.values() if len(rels_) > 1 for rel in rels_}
    clash |= {rel for rel, dst in plain.items() if fold(dst) in parents}
    plan = {rel: output_path(out_dir, rel, fmt, keep_suffix=rel in clash) for rel in rels}
    groups: dict = {}
    for rel, dst in plan.items():
        groups.setdefault(fold(dst), []).append(rel)
    refused = []
    for rels_ in groups.values():
        if len(rels_) > 1:
            names = ", ".join(display(r) for r in rels_)
            refused += [(r, f"output name collides with {names} (names differ only in case); "
                            f"rename one of them") for r in rels_]
    bad = {r for r, _ in refused}
    return {r: p for r, p in plan.items() if r not in bad}, refused


@dataclass
class BatchResult:
    done: list = field(default_factory=list)
    skipped: list = field(default_factory=list)
    failed: list = field(default_factory=list)  # (relative path, message)
    interrupted: int = 0  # exit status when a signal stopped the batch, else 0

    def summary(self) -> str:
        text = (f"{len(self.done)} written, {len(self.skipped)} skipped (already there), "
                f"{len(self.failed)} failed")
        if self.interrupted:
            text = f"interrupted: {text}, the rest not started"
        return text + "".join(f"\n  failed: {rel}: {msg}" for rel, msg in self.failed)


def _message(e: BaseException) -> str:
    if isinstance(e, MemoryError):
        return "out of memory (MemoryError); the file is too long for this machine"
    text = " ".join(str(e).split())
    # A user error says what it is; anything else also says what kind of failure it was.
    if isinstance(e, (ValueError, RuntimeError, OSError)):
        return text or type(e).__name__
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _one(task: tuple) -> str | None:
    """Worker: synthesize one file. Returns None, or the error message."""
    model_dir, src, dst, _, seed, size = task
    try:
        if _key(src) != src.encode("utf-8", "replace"):
            raise ValueError("the file name is not valid UTF-8, which the audio reader "
                             "needs; rename the file")
        model = load_model(model_dir, threads=1)  # one intra-op thread per job, cached
        wave, name = read_wave(src)
        keypoints, meta = model.synthesize(wave, seed=seed, size=size)
        meta["audio"]["file"] = name
        write_output(dst, keypoints, meta, audio=wave)
        return None
    except Exception as e:  # noqa: BLE001 - whatever fails, it is this file's failure line
        return _message(e)


def _tasks(in_dir, out_dir, model_dir, fmt, overwrite, pattern, seed, size, result):
    plan, refused = plan_outputs(find_audio(in_dir, pattern), out_dir, fmt)
    result.failed += [(display(rel), msg) for rel, msg in refused]
    tasks = []
    for rel, dst in sorted(plan.items(), key=lambda item: _key(item[0])):
        state = output_state(dst, fmt)
        if state == "complete" and not overwrite:
            result.skipped.append(display(rel))
            continue
        if state == "wrong-kind":
            kind = "folder" if fmt == "openpose" else "file"
            result.failed.append((display(rel), f"{dst}: exists and is not an output of this "
                                                f"format (expected a {kind}); move it away"))
            continue
        tasks.append((model_dir, str(Path(in_dir) / rel), str(dst), display(rel),
                      file_seed(seed, rel), size))
    return tasks


@contextlib.contextmanager
def output_lock(out_dir):
    """Hold OUT_DIR's lock file for the whole run; a second batch there is refused."""
    import fcntl  # POSIX; the lock dies with its process, so a killed run leaves none held

    path = Path(out_dir) / LOCK_FILE
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            # The holder before us may have removed the file after we opened it.
            if os.stat(path).st_ino != os.fstat(fd).st_ino:
                raise BlockingIOError
        except (BlockingIOError, FileNotFoundError):
            raise ValueError(f"{out_dir}: another gesturegen batch is writing here (it holds "
                             f"{LOCK_FILE}); wait for it or choose another output folder") from None
        yield
        os.unlink(path)  # while still held, so no one else ever locks a stale file
    finally:
        os.close(fd)


def _check_folders(in_dir, out_dir) -> None:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a folder; -o takes an output folder")
    if out.resolve() == Path(in_dir).resolve():
        raise ValueError(f"{out_dir}: the output folder must differ from the input folder")


def run_batch(in_dir, out_dir, model="default", fmt: str = "json", jobs: int = 1,
              overwrite: bool = False, pattern: str | None = None, seed: int = 0,
              size=None, progress: bool = True, cluster: str | None = None) -> BatchResult:
    """Synthesize every audio file under in_dir into out_dir; a bad file is recorded, not fatal.

    Every job runs onnxruntime on one thread, so results do not depend on `jobs`. SIGINT and
    SIGTERM stop the run (workers too, their temporaries removed) and set `interrupted`.
    `cluster` ('local' or a Ray address) runs the files on a Ray cluster (gesturegen.cluster).
    """
    model_dir = str(resolve_model_dir(model))
    ModelConfig.load(Path(model_dir) / CONFIG_FILE)  # fail early, before any worker starts
    if cluster:
        require_ray()  # the optional extra: say so before any work
    _check_folders(in_dir, out_dir)
    Path(out_dir).mkdir(parents=True, exist_ok=True)
    result = BatchResult()
    with output_lock(out_dir), signals_raise():
        try:
            remove_stale_temporaries(out_dir)  # left by a killed run; ours alone while locked
            tasks = _tasks(in_dir, out_dir, model_dir, fmt, overwrite, pattern, seed, size,
                           result)
            _collect(tasks, jobs, progress, result, cluster, out_dir)
        except Interrupted as e:
            result.interrupted = e.code
    result.done.sort()
    result.failed.sort()
    return result


def _collect(tasks, jobs, progress, result, cluster=None, out_dir=None) -> None:
    outcomes = _execute(tasks, jobs, cluster, out_dir)  # a cluster connects here, before the bar
    bar = None
    if progress and tasks:
        from tqdm import tqdm  # lazily: only a shown progress bar needs it

        bar = tqdm(total=len(tasks), unit="file", file=sys.stderr, leave=False)
    try:
        for rel, error in outcomes:
            (result.done.append(rel) if error is None else result.failed.append((rel, error)))
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()


def _execute(tasks, jobs: int, cluster=None, out_dir=None):
    """An iterator of (key, error or None) over the tasks, as they finish."""
    if cluster and tasks:
        return run_on_cluster(tasks, cluster, jobs, out_dir, _one)
    if jobs <= 1 or len(tasks) <= 1:
        return ((task[3], _one(task)) for task in tasks)
    return Pool(min(jobs, len(tasks))).run(_one, [(t[3], t) for t in tasks])
