"""onnxruntime sessions: the runtime's options, one cached session per graph, and a graph's
pre-optimised form (written beside it, keyed to the CPU, used where it fits)."""

# onnxruntime optimises a graph at every session start (about a third of a paper-size cold
# start). The graph optimised at level ALL is saved once (`generator.opt.onnx`) and loaded with
# optimisation off. Level ALL bakes in CPU-specific layouts (NCHWc blocks of 8 or 16 floats
# by AVX2 / AVX-512), so the file carries a key (`generator.opt.json`: onnxruntime version,
# machine, SIMD flags, the source graph's sha256) and is used only where the key matches;
# anywhere else the plain graph is optimised as before.

from __future__ import annotations

import json
import os
import platform
from functools import lru_cache
from pathlib import Path

from gesturegen.files import cached_sha256

OPT_SUFFIX = ".opt.onnx"  # generator.onnx -> generator.opt.onnx
KEY_SUFFIX = ".opt.json"  # generator.onnx -> generator.opt.json
# CPU features that change which kernels and layouts level-ALL optimisation picks.
SIMD_FLAGS = ("avx2", "fma", "avx512f", "avx512bw", "avx512_vnni", "avx_vnni", "amx_int8",
              "asimd", "asimddp", "sve")


def optimized_paths(onnx_path) -> tuple[Path, Path]:
    p = Path(onnx_path)
    stem = p.name[:-len(".onnx")] if p.name.endswith(".onnx") else p.name
    return p.with_name(stem + OPT_SUFFIX), p.with_name(stem + KEY_SUFFIX)


def _simd_flags() -> list[str]:
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith(("flags", "Features")):
                    have = set(line.split(":", 1)[1].split())
                    return [flag for flag in SIMD_FLAGS if flag in have]
    except OSError:
        pass
    return [platform.processor() or "unknown"]  # not Linux: the processor's name


def hardware_key(source_sha256: str) -> dict:
    """What an ALL-optimised graph depends on besides the graph itself."""
    import onnxruntime as ort  # lazily, as session_options

    return {"onnxruntime": ort.__version__, "machine": platform.machine(),
            "simd": _simd_flags(), "source_sha256": source_sha256}


def write_optimized(onnx_path, options, source_sha256: str) -> Path:
    """Optimise `onnx_path` at level ALL with `options` and save the result and its key
    beside it (atomically); returns the optimised file's path."""
    import onnxruntime as ort  # lazily, as session_options

    opt, key = optimized_paths(onnx_path)
    tmp = opt.with_name(f".{opt.name}.tmp-{os.getpid()}")
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    options.optimized_model_filepath = str(tmp)
    try:
        open_session(onnx_path, options)
        os.replace(tmp, opt)
    finally:
        if tmp.exists():
            tmp.unlink()
    key_tmp = key.with_name(f".{key.name}.tmp-{os.getpid()}")
    key_tmp.write_text(json.dumps(hardware_key(source_sha256), indent=1) + "\n")
    os.replace(key_tmp, key)
    return opt


def usable_optimized(onnx_path, source_sha256) -> Path | None:
    """The pre-optimised graph of `onnx_path` if it exists and was made for this onnxruntime,
    this CPU and this very source graph (`source_sha256` is called only when needed)."""
    opt, key = optimized_paths(onnx_path)
    if not (opt.is_file() and key.is_file()):
        return None
    try:
        made_for = json.loads(key.read_text())
    except (OSError, ValueError):
        return None
    here = hardware_key("")
    if any(made_for.get(k) != here[k] for k in ("onnxruntime", "machine", "simd")):
        return None
    return opt if made_for.get("source_sha256") == source_sha256() else None


def session_options(threads: int | None):
    """The runtime's onnxruntime options: level-ALL graphs, one thread pool, errors only."""
    import onnxruntime as ort  # lazily: `gesturegen --help` and the writers do without it

    opts = ort.SessionOptions()
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.intra_op_num_threads = int(threads) if threads else (os.cpu_count() or 1)
    opts.inter_op_num_threads = 1
    opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    # Memory patterns are planned per input shape; windows of changing length then pile up
    # blocks (~120 MB more at 30 s paper size) for no measurable speed-up.
    opts.enable_mem_pattern = False
    opts.log_severity_level = 3  # errors only: the graph warnings mean nothing to a user
    return opts


def open_session(path, options):
    """The one place an onnxruntime session is made: `path` on the CPU with `options`."""
    import onnxruntime as ort  # lazily, as session_options

    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


@lru_cache(maxsize=16)
def _session(path: str, mtime_ns: int, threads: int | None):
    import onnxruntime as ort  # lazily, as above

    opts = session_options(threads)
    opt = usable_optimized(path, lambda: cached_sha256(path, mtime_ns))
    if opt is not None:  # optimised at export for this CPU: skip re-optimising every start
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
        try:
            return open_session(opt, opts)
        except Exception:  # a damaged optimised file: the plain graph below still works
            opts = session_options(threads)
    try:
        return open_session(path, opts)
    except Exception as e:  # onnxruntime raises its own exception types
        raise RuntimeError(f"{path}: onnxruntime cannot load this model ({e}); the bundle may "
                           f"be damaged or need a newer onnxruntime") from e


def get_session(path: Path, threads: int | None = None):
    """One cached onnxruntime session per (file, version on disk, thread count)."""
    return _session(str(path), path.stat().st_mtime_ns, threads)
