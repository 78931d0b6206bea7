"""Where a bundle's generator spends its time, per operator type (onnxruntime's profiler).

    python benchmarks/profile_generator.py BUNDLE [--seconds 24] [--runs 5] [--graph plain|opt]

Runs the generator the way the runtime does (its session options; the pre-optimised graph
where the bundle has one for this CPU, or `--graph plain` to optimise the source graph at
session start) on --seconds of speech-like noise with template 0, --runs times after one
warm-up, and prints each operator type's kernel time (median run), its share and the number
of nodes of that type; --nodes lists the slowest nodes with their shapes. bench_synth.py
writes the paper-size bundles (--work, default /tmp/gesturegen-bench: sdt_none, sdt_int8).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_synth import speechlike  # noqa: E402  (benchmarks/ is not a package)


def profile(bundle: Path, seconds: float, runs: int, graph: str) -> dict:
    import onnxruntime as ort

    from gesturegen import audio, sessions
    from gesturegen.config import ModelConfig

    cfg = ModelConfig.load(bundle / "model.json")
    src = bundle / "generator.onnx"
    opt, _ = sessions.optimized_paths(src)
    options = sessions.session_options(None)
    path = src
    if graph == "opt" and opt.is_file():
        path = opt
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    out_dir = tempfile.mkdtemp(prefix="gesturegen-profile-")
    options.enable_profiling = True
    options.profile_file_prefix = os.path.join(out_dir, "gen")
    session = sessions.open_session(path, options)
    frames = int(seconds * cfg.fps)
    wave = speechlike(seconds)
    feeds = {"mel": audio.mel_spectrogram(wave)[None],
             "num_frames": np.array([frames], dtype=np.int64)}
    if "template" in {i.name for i in session.get_inputs()}:
        feeds["template"] = np.zeros((1, cfg.template_dim), np.float32)
    for _ in range(runs + 1):
        session.run(["poses"], feeds)
    events = json.loads(Path(session.end_profiling()).read_text())
    # Node events carry the run they belong to only by order: split them at each model_run.
    runs_nodes: list[list] = [[]]
    for ev in events:
        if ev.get("cat") == "Session" and ev.get("name") == "model_run":
            runs_nodes.append([])
        elif ev.get("cat") == "Node" and ev["name"].endswith("_kernel_time"):
            runs_nodes[-1].append(ev)
    runs_nodes = [r for r in runs_nodes if r][1:]  # less the warm-up run
    per_run = []
    for run in runs_nodes:
        ms: dict = defaultdict(float)
        for ev in run:
            ms[ev["args"].get("op_name", "?")] += ev["dur"] / 1000.0  # us -> ms
        per_run.append(ms)
    ops = sorted({op for run in per_run for op in run})
    last = runs_nodes[-1]
    return {"path": str(path), "frames": frames,
            "ms": {op: statistics.median(run.get(op, 0.0) for run in per_run) for op in ops},
            "nodes": {op: sum(ev["args"].get("op_name") == op for ev in last) for op in ops},
            "slowest": sorted(last, key=lambda ev: -ev["dur"])}


def _shapes(ev: dict, key: str) -> str:
    return " ".join("x".join(map(str, next(iter(d.values()))))
                    for d in ev["args"].get(key, [])[:2])


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("bundle", type=Path)
    ap.add_argument("--seconds", type=float, default=24.0)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--graph", choices=("opt", "plain"), default="opt")
    ap.add_argument("--nodes", type=int, default=0, help="also list the N slowest nodes")
    a = ap.parse_args(argv)
    res = profile(a.bundle, a.seconds, a.runs, a.graph)
    total = sum(res["ms"].values())
    print(f"{res['path']}: {res['frames']} frames, kernel time {total:.1f} ms "
          f"(median of {a.runs} runs, {os.cpu_count()} cores)\n")
    print("| operator | nodes | ms | share |")
    print("|---|---|---|---|")
    for op, ms in sorted(res["ms"].items(), key=lambda kv: -kv[1]):
        print(f"| {op} | {res['nodes'][op]} | {ms:.1f} | {100 * ms / total:.1f} % |")
    if a.nodes:
        print("\n| node (last run) | op | ms | inputs | output |")
        print("|---|---|---|---|---|")
        for ev in res["slowest"][:a.nodes]:
            print(f"| {ev['name'][:-len('_kernel_time')]} | {ev['args'].get('op_name')} | "
                  f"{ev['dur'] / 1000:.1f} | {_shapes(ev, 'input_type_shape')} | "
                  f"{_shapes(ev, 'output_type_shape')} |")


if __name__ == "__main__":
    main()
