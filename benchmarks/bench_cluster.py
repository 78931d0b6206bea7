"""`batch --jobs 2` against `batch --cluster local` with 2 Ray workers, side by side in one run.

    python benchmarks/bench_cluster.py [--work DIR] [--files 32] [--minutes 1] [--model NAME]
                                       [--repeats 3]

Inputs: --files files of --minutes each, made by looping examples/speech.wav (each file
starts at another offset, so no two are the same). Rows: the local pool with 2 jobs; the
Ray run with the cluster's start counted and without it (the cluster is started first,
timed alone, and stays idle while the pool runs; the batch then joins it); the per-file
overhead of Ray against the pool, in %. Each run is repeated, pool and Ray in turn, and the
medians are reported (this machine is noisy).
Both runs must write the same bytes; the benchmark says so or fails.
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import soundfile as sf

from gesturegen.audio import load_audio
from gesturegen.batch import run_batch

REPO = Path(__file__).resolve().parents[1]
SPEECH = REPO / "examples" / "speech.wav"
SR = 16000  # Hz, what load_audio returns
WORKERS = 2


def make_inputs(folder: Path, files: int, minutes: float) -> None:
    """`files` WAVs of `minutes` each, looped from the example speech at shifted offsets."""
    speech = load_audio(SPEECH)
    n = int(minutes * 60 * SR)
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(files):
        path = folder / f"talk{i:03d}.wav"
        if not path.exists():
            start = (i * 7919 * 160) % len(speech)  # a prime number of hops apart
            loop = np.tile(speech, n // len(speech) + 2)[start:start + n]
            sf.write(path, loop, SR, subtype="FLOAT")


def _timed(**kwargs) -> float:
    t0 = time.perf_counter()
    res = run_batch(progress=False, overwrite=True, **kwargs)
    if res.failed or res.interrupted:
        raise SystemExit(f"batch failed: {res.summary()}")
    return time.perf_counter() - t0


def _same(a: Path, b: Path) -> bool:
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    return bool(files) and all((a / f).read_bytes() == (b / f).read_bytes() for f in files)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "bench-cluster")
    ap.add_argument("--files", type=int, default=32)
    ap.add_argument("--minutes", type=float, default=1.0)
    ap.add_argument("--model", default="default")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    import ray  # the cluster extra: pip install 'gesturegen[cluster]'

    src = args.work / "in"
    make_inputs(src, args.files, args.minutes)
    common = {"in_dir": src, "model": args.model, "jobs": WORKERS}
    # The cluster first: its start is timed alone, and a failed start costs no pool run.
    t0 = time.perf_counter()
    ray.init(num_cpus=WORKERS, include_dashboard=False, object_store_memory=100 * 1024 ** 2,
             log_to_driver=False, logging_level=logging.WARNING)
    start = time.perf_counter() - t0
    pools, rays = [], []
    try:
        for _ in range(args.repeats):  # interleaved, so a slow spell hits both alike
            pools.append(_timed(out_dir=args.work / "pool", **common))
            rays.append(_timed(out_dir=args.work / "ray", cluster="local", **common))
            print(f"batch --jobs 2: {pools[-1]:.1f} s, --cluster: {rays[-1]:.1f} s", flush=True)
    finally:
        ray.shutdown()
    pool, on_ray = float(np.median(pools)), float(np.median(rays))
    if not _same(args.work / "pool", args.work / "ray"):
        raise SystemExit("the Ray run wrote other bytes than the local pool")
    n = args.files
    print(f"{n} files x {args.minutes:g} min, model {args.model}, {WORKERS} workers, medians "
          f"of {args.repeats}; outputs byte-identical")
    print(f"| run | wall s | s per file |\n|---|---|---|")
    print(f"| batch --jobs 2 | {pool:.1f} | {pool / n:.3f} |")
    print(f"| batch --cluster local (start included) | {start + on_ray:.1f} | "
          f"{(start + on_ray) / n:.3f} |")
    print(f"| batch --cluster local (cluster already up) | {on_ray:.1f} | {on_ray / n:.3f} |")
    print(f"| local Ray cluster start alone | {start:.1f} | |")
    print(f"per-file overhead of Ray against the pool: {100 * (on_ray / pool - 1):+.1f} % "
          f"(cluster up), {100 * ((start + on_ray) / pool - 1):+.1f} % (start included)")


if __name__ == "__main__":
    sys.exit(main())
