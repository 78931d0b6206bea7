"""Synthesis speed and memory, side by side in one run, on the same weights and audio.

    python benchmarks/bench_synth.py [--work DIR] [--speech DIR] [--repeat N] [--hour-minutes M]

Rows: audio -> keypoints for 24 s of real speech with the paper-size generator (random
weights, seed 0) in torch eager (the reference's route: the network in torch; with glibc's
default heap, and with one that keeps its memory, torch's best case, which the goals use), in
gesturegen's onnxruntime runtime (fp32 and int8), each route in a process of its own
(benchmarks/time_route.py), keypoint difference to fp32 torch at 720p;
cold `gesturegen synth` of 10.8 s to JSON and to MP4, whole process, beside the paper's demo
route (benchmarks/demo_route.py, a faithful reimplementation); render frames/s; peak RSS of
an hour to NPZ, JSON and MP4; then every goal of the speed issue, met or not. int8 is
calibrated on the recordings in --speech (benchmarks/get_real_speech.py writes them), never
on the clips it is measured on. Bundles are exported once into --work and reused.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from _extra import require  # benchmarks/ is sys.path[0] when run as a script

REPO = Path(__file__).resolve().parents[1]
SR = 16000  # Hz
BATCH_FILES, BATCH_SECONDS = 8, 60.0  # the batch case: 8 files of a minute each
SPEECH = REPO / "examples" / "real_speech" / "librivox_austen.flac"  # 24.7 s, measured on
# Goals of the speed issue: (what, limit); "min" goals are speeds, the rest upper bounds.
GOALS = {"fp32_x": 2.0, "fp32_px": 0.01, "int8_x": 3.0, "int8_px": 0.5, "cold_json_paper": 0.4,
         "cold_json_default": 0.25, "render_fps": 450.0, "cold_mp4_paper": 0.8,
         "cold_mp4_default": 0.6, "mp4_hour_mb": 1024.0}


def speechlike(seconds: float, seed: int = 0) -> np.ndarray:
    """Noise with a syllable-rate envelope and pauses: speech's mel statistics, roughly."""
    rng = np.random.default_rng(seed)
    n = int(seconds * SR)
    t = np.arange(n) / SR
    env = np.clip(np.sin(2 * np.pi * 4 * t) + 0.3, 0, None) * (np.sin(2 * np.pi * 0.3 * t) > -0.6)
    return (rng.standard_normal(n) * 0.1 * env).astype(np.float32)


def calibration_files(speech_dir) -> list:
    """Recordings to calibrate int8 on: every audio file in speech_dir but the measured one."""
    if speech_dir is None:
        return []
    return sorted(str(p) for p in Path(speech_dir).iterdir() if p.suffix in (".wav", ".flac")
                  and not p.stem.startswith(SPEECH.stem))


def make_bundles(work: Path, speech_dir) -> dict:
    """Paper-size generator with random weights -> fp32 and int8 bundles (cached in work);
    int8 calibrated on real speech where given, else on speech-like noise."""
    import shutil

    import torch

    from gesturegen.config import ModelConfig, bundle_hashes
    from gesturegen.train import build_generator
    from gesturegen.train.export import write_bundle, write_optimized_generator
    from gesturegen.train.quantize import quantize_generator

    tiny = json.loads((REPO / "tests/fixtures/tiny_bundle/model.json").read_text())
    torch.manual_seed(0)
    gen = build_generator("sdt", template_dim=32).eval()
    fp32, int8, weights = work / "sdt_none", work / "sdt_int8", work / "sdt_weights.pt"
    if not (fp32 / "model.json").is_file():
        cfg = ModelConfig(name="bench-sdt", mean=tiny["stats"]["mean"], std=tiny["stats"]["std"],
                          scale_factor=1.2, anchor=(tiny["anchor"]["x"], tiny["anchor"]["y"]),
                          template_kind="bp", template_dim=32, preset="sdt")
        write_bundle(fp32, gen, cfg, templates=np.random.default_rng(0).standard_normal((16, 32)),
                     force=True)
    if not weights.is_file():
        torch.save(gen.state_dict(), weights)
    calib = calibration_files(speech_dir)
    if not (int8 / "model.json").is_file():
        tmp = work / "sdt_int8.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        shutil.copytree(fp32, tmp, ignore=shutil.ignore_patterns("generator*"))
        cfg = ModelConfig.load(fp32 / "model.json")
        quantize_generator(fp32 / "generator.onnx", tmp / "generator.onnx", "int8", cfg,
                           calibration=calib or None)
        write_optimized_generator(tmp / "generator.onnx")
        cfg.quantize = "int8"
        cfg.files = bundle_hashes(tmp)  # the int8 graph's own, not the fp32 bundle's
        cfg.save(tmp / "model.json")
        os.replace(tmp, int8)
    return {"generator": gen, "none": fp32, "int8": int8, "weights": weights,
            "calibration": [Path(c).name for c in calib] or ["speech-like noise"]}


def best(fn, repeat: int) -> float:
    fn()  # warm up: sessions, allocator, caches
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


# glibc settings that keep freed memory in the heap, so torch's large activations are not
# returned to the system and page-faulted back at every pass: torch eager's best case here.
WARM_HEAP = {"MALLOC_TRIM_THRESHOLD_": str(1 << 30), "MALLOC_TOP_PAD_": str(1 << 29),
             "MALLOC_MMAP_THRESHOLD_": str(1 << 25)}


def engine_rows(bundles: dict, repeat: int, audio_path: Path, seconds: float,
                work: Path) -> list:
    """(label, median s, mean px, max px vs torch) per route, each timed in a process of its
    own (benchmarks/time_route.py says why); the px against torch with the warm heap."""
    script = str(Path(__file__).with_name("time_route.py"))
    routes = [("torch eager fp32, glibc's default heap", "torch", bundles["none"], {}),
              ("torch eager fp32, a heap that keeps its memory (reference route)", "torch",
               bundles["none"], WARM_HEAP),
              ("onnxruntime fp32", "onnx", bundles["none"], {}),
              ("onnxruntime int8 (static QDQ)", "onnx", bundles["int8"], {})]
    timed = []
    for k, (label, route, bundle, env) in enumerate(routes):
        out = work / f"route{k}.npy"
        res = subprocess.run([sys.executable, script, route, str(bundle), str(bundles["weights"]),
                              str(audio_path), str(seconds), str(repeat), str(out)],
                             env={**os.environ, **env}, check=True, capture_output=True,
                             text=True)
        timed.append((label, float(res.stdout.split()[-1]), np.load(out)))
    ref = timed[1][2]
    rows = []
    for label, t, kp in timed:
        d = np.linalg.norm(kp[..., :2] - ref[..., :2], axis=-1)
        rows.append((label, t, float(d.mean()), float(d.max())))
    return rows


# What no change inside gesturegen can cut from a cold start: the interpreter and the
# third-party imports every `synth` needs (numpy, onnxruntime, click, soundfile).
FLOOR_IMPORTS = "import numpy, onnxruntime, click, soundfile"


def compile_package() -> None:
    """Byte-compile gesturegen where it is imported from, as `pip install` does: an editable
    checkout run with PYTHONDONTWRITEBYTECODE would otherwise compile its sources at every
    cold start (about 60 ms on 2 cores), a cost no installed copy pays."""
    import compileall

    import gesturegen

    compileall.compile_dir(Path(gesturegen.__file__).parent, quiet=1)


def cold_all(cmds: dict, repeat: int) -> dict:
    """Median wall time of each command, run interleaved so load drifts hit all alike."""
    times = {k: [] for k in cmds}
    for _ in range(repeat):
        for k, cmd in cmds.items():
            t = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            times[k].append(time.perf_counter() - t)
    return {k: statistics.median(v) for k, v in times.items()}


# The peak is this process's own VmHWM: getrusage's ru_maxrss would also count the forked
# copy of the benchmark's parent (torch loaded, 1.7 GB) that exec replaced, a peak this
# process never had. The MP4 route's encoder (ffmpeg) is a process of its own, not counted.
HOUR_SCRIPT = """
import sys
import gesturegen
from gesturegen.audio import read_wave
from gesturegen.runtime import load_model
wave, _ = read_wave(sys.argv[2])
kp, meta = load_model(sys.argv[1]).synthesize(wave, seed=0)
gesturegen.save(sys.argv[3], kp, meta, audio=wave)
hwm = [l for l in open("/proc/self/status") if l.startswith("VmHWM:")][0]
print(len(kp), int(hwm.split()[1]))
"""


def hour_rss(bundle: Path, work: Path, minutes: float, out_ext: str) -> tuple:
    import soundfile as sf

    wav = work / f"long_{minutes:g}min.wav"
    if not wav.is_file():
        with sf.SoundFile(wav, "w", SR, 1, subtype="PCM_16") as f:
            for k in range(int(minutes * 2)):  # 30 s blocks, so writing stays small
                f.write(speechlike(30.0, seed=k))
    t = time.perf_counter()
    res = subprocess.run([sys.executable, "-c", HOUR_SCRIPT, str(bundle), str(wav),
                          str(work / f"long_out{out_ext}")], check=True, capture_output=True,
                         text=True)
    frames, rss_kb = map(int, res.stdout.split())
    return frames, rss_kb / 1024, time.perf_counter() - t


def render_fps(repeat: int, frames: int = 300) -> float:
    """Frames/s of the MP4 route alone (drawn, encoded, AAC muxed) at 1280x720."""
    import tempfile

    from bench_core import moving_skeleton

    from gesturegen import render

    kp = moving_skeleton(frames)
    wave = np.zeros(int(frames / 15 * SR), np.float32)
    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "r.mp4")
        return frames / best(lambda: render.render_video(kp, out, audio=wave), repeat)


def goal_line(name: str, value: float, limit: float, unit: str, at_least: bool = False) -> str:
    met = value >= limit if at_least else value <= limit
    sign = ">=" if at_least else "<="
    return f"| {name} | {value:.3g} {unit} | {sign} {limit:g} {unit} | {'met' if met else 'NOT met'} |"


def batch_row(bundle: Path, work: Path) -> None:
    import soundfile as sf

    batch_dir = work / "batch_in"
    batch_dir.mkdir(exist_ok=True)
    # Minutes of audio per file: with seconds, the jobs' start-up (spawn, imports, sessions)
    # is most of the wall time and hides the parallel speed-up.
    for k in range(BATCH_FILES):
        sf.write(batch_dir / f"clip{k}.wav", speechlike(BATCH_SECONDS, seed=100 + k), SR)
    cmds = {jobs: [sys.executable, "-m", "gesturegen", "batch", str(batch_dir), "-o",
                   str(work / f"batch_out{jobs}"), "--jobs", str(jobs), "--overwrite",
                   "--model", str(bundle)] for jobs in (1, 2)}
    walls = cold_all(cmds, 3)
    print(f"| `gesturegen batch` {BATCH_FILES} x {BATCH_SECONDS:g} s -> JSON, --jobs 1 / 2 | "
          f"{walls[1]:.2f} s / {walls[2]:.2f} s ({walls[1] / walls[2]:.2f}x) |")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/gesturegen-bench"))
    ap.add_argument("--speech", type=Path, default=None,
                    help="folder of recordings to calibrate int8 on (get_real_speech.py)")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--hour-minutes", type=float, default=60.0)
    ap.add_argument("--skip-hour", action="store_true")
    ap.add_argument("--skip-batch", action="store_true")
    ap.add_argument("--skip-demo", action="store_true", help="leave out the paper's demo route")
    a = ap.parse_args(argv)
    require("torch", "onnx", "onnxscript", "librosa")
    a.work.mkdir(parents=True, exist_ok=True)
    import soundfile as sf
    import torch

    from gesturegen.audio import read_wave

    bundles = make_bundles(a.work, a.speech)
    speech, _ = read_wave(SPEECH)
    rows = engine_rows(bundles, a.repeat, SPEECH, 24.0, a.work)
    short = a.work / "speech10_8.wav"
    sf.write(short, speech[:int(10.8 * SR)], SR)
    synth = [sys.executable, "-m", "gesturegen", "-q", "synth", str(short), "-o"]
    demo = [sys.executable, str(Path(__file__).with_name("demo_route.py")),
            str(bundles["weights"]), str(bundles["none"]), str(short)]
    w = a.work
    cmds = {"json_int8": synth + [str(w / "o8.json"), "--model", str(bundles["int8"])],
            "json_fp32": synth + [str(w / "o32.json"), "--model", str(bundles["none"])],
            "json_default": synth + [str(w / "od.json")],
            "mp4_int8": synth + [str(w / "o8.mp4"), "--model", str(bundles["int8"])],
            "mp4_default": synth + [str(w / "od.mp4")],
            "floor": [sys.executable, "-c", FLOOR_IMPORTS]}
    if not a.skip_demo:
        cmds.update(demo_kp=demo + [str(w / "demo.npz")], demo_mp4=demo + [str(w / "demo.mp4")])
    compile_package()  # once, before every cold run (the batch row's too)
    cold = {"demo_kp": float("nan"), "demo_mp4": float("nan"), **cold_all(cmds, a.repeat)}
    fps = render_fps(a.repeat)
    print(f"\nbenchmarks/bench_synth.py on {os.cpu_count()} cores, torch {torch.__version__}, "
          f"{torch.get_num_threads()} torch threads; paper-size generator (7,075,122 params), "
          f"random weights; {SPEECH.name}; int8 calibrated on "
          f"{', '.join(bundles['calibration'])}; median of {a.repeat}\n")
    t_torch = rows[1][1]  # the goals are judged against torch's best case
    print("| audio -> keypoints, 24 s real speech, each in its own process | time | "
          "speed-up vs torch (warm heap) | vs torch fp32 px mean / max (720p) |\n"
          "|---|---|---|---|")
    for label, t, mean_px, max_px in rows:
        print(f"| {label} | {t * 1000:.0f} ms | {t_torch / t:.2f}x | {mean_px:.3f} / "
              f"{max_px:.3f} |")
    print("\n| cold, whole process, 10.8 s of real speech | gesturegen | paper's demo route "
          "(reimplemented) |\n|---|---|---|")
    print(f"| -> keypoints (paper size; ours int8 / fp32, JSON; demo torch, NPZ) | "
          f"{cold['json_int8']:.2f} s / {cold['json_fp32']:.2f} s | {cold['demo_kp']:.2f} s |")
    print(f"| -> MP4 1280x720 + audio (paper size; ours int8) | {cold['mp4_int8']:.2f} s | "
          f"{cold['demo_mp4']:.2f} s |")
    print(f"| -> JSON / MP4, bundled default model | {cold['json_default']:.2f} s / "
          f"{cold['mp4_default']:.2f} s | |")
    print(f"| floor: python + `{FLOOR_IMPORTS}` | {cold['floor']:.2f} s | |")
    print(f"| render 1280x720 + AAC, 300 frames | {fps:.0f} frames/s | |")
    if not a.skip_batch:
        batch_row(bundles["int8"], a.work)
    hour = {}
    if not a.skip_hour:
        for ext, kind in ((".npz", "int8"), (".json", "int8"), (".mp4", "int8")):
            frames, rss, wall = hour_rss(bundles[kind], a.work, a.hour_minutes, ext)
            hour[ext] = rss
            print(f"| {a.hour_minutes:g} min audio -> {ext} ({kind}): peak RSS | {rss:.0f} MB "
                  f"({frames} frames, {wall:.0f} s) | |")
    g = GOALS
    print("\n| goal | measured | limit | |\n|---|---|---|---|")
    for kind, row in (("fp32", rows[2]), ("int8", rows[3])):
        print(goal_line(f"{kind} speed-up vs torch eager, warm heap (default heap: "
                        f"{rows[0][1] / row[1]:.2f}x)", t_torch / row[1], g[f"{kind}_x"], "x",
                        True))
    print(goal_line("fp32 mean px vs torch (\"0 px\")", rows[2][2], g["fp32_px"], "px"))
    print(goal_line("int8 mean px vs torch at 720p", rows[3][2], g["int8_px"], "px"))
    print(goal_line("cold 10.8 s -> JSON, paper size int8", cold["json_int8"],
                    g["cold_json_paper"], "s"))
    print(goal_line("cold 10.8 s -> JSON, default", cold["json_default"],
                    g["cold_json_default"], "s"))
    print(goal_line("render 1280x720 with audio", fps, g["render_fps"], "frames/s", True))
    print(goal_line("cold 10.8 s -> MP4, paper size int8", cold["mp4_int8"], g["cold_mp4_paper"],
                    "s"))
    print(goal_line("cold 10.8 s -> MP4, default", cold["mp4_default"], g["cold_mp4_default"],
                    "s"))
    if ".mp4" in hour:
        print(goal_line(f"{a.hour_minutes:g} min -> MP4 peak RSS (goal is for 60 min)",
                        hour[".mp4"], g["mp4_hour_mb"], "MB"))


if __name__ == "__main__":
    main()
