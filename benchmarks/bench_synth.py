"""Synthesis speed and memory, side by side in one run, on the same weights and audio.

    python benchmarks/bench_synth.py [--work DIR] [--repeat N] [--hour-minutes M]

Rows: audio -> keypoints for 24 s with the paper-size generator (random weights, seed 0) in
torch eager (the reference's route: the network in torch), in gesturegen's onnxruntime
runtime (fp32 and int8), keypoint difference to fp32 torch at 720p; cold `gesturegen synth`
to JSON (10 s audio) and to MP4 (24 s), whole process; peak RSS of synthesizing one hour.
Bundles are exported once into --work and reused by later runs.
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
GOALS = {"speedup": 3.0, "px": 0.5, "cold_json": 0.5, "mp4_24s": 1.5, "rss_mb": 1024}


def speechlike(seconds: float, seed: int = 0) -> np.ndarray:
    """Noise with a syllable-rate envelope and pauses: speech's mel statistics, roughly."""
    rng = np.random.default_rng(seed)
    n = int(seconds * SR)
    t = np.arange(n) / SR
    env = np.clip(np.sin(2 * np.pi * 4 * t) + 0.3, 0, None) * (np.sin(2 * np.pi * 0.3 * t) > -0.6)
    return (rng.standard_normal(n) * 0.1 * env).astype(np.float32)


def make_bundles(work: Path) -> dict:
    """Paper-size generator with random weights -> fp32 and int8 bundles (cached in work)."""
    import torch

    from gesturegen.config import ModelConfig
    from gesturegen.train import build_generator
    from gesturegen.train.export import write_bundle

    tiny = json.loads((REPO / "tests/fixtures/tiny_bundle/model.json").read_text())
    torch.manual_seed(0)
    gen = build_generator("sdt", template_dim=32).eval()
    out = {}
    for kind in ("none", "int8"):
        folder = work / f"sdt_{kind}"
        if not (folder / "model.json").is_file():
            cfg = ModelConfig(name=f"bench-sdt-{kind}", mean=tiny["stats"]["mean"],
                              std=tiny["stats"]["std"], scale_factor=1.2,
                              anchor=(tiny["anchor"]["x"], tiny["anchor"]["y"]),
                              template_kind="bp", template_dim=32, preset="sdt")
            templates = np.random.default_rng(0).standard_normal((16, 32))
            write_bundle(folder, gen, cfg, templates=templates, quantize=kind, force=True)
        out[kind] = folder
    return {"generator": gen, **out}


def best(fn, repeat: int) -> float:
    fn()  # warm up: sessions, allocator, caches
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def engine_rows(bundles: dict, repeat: int) -> list:
    import torch

    from gesturegen import audio
    from gesturegen.runtime import Model, model_space_to_keypoints

    wave = speechlike(24.0)
    frames = audio.num_frames(len(wave))
    fp32, int8 = Model(bundles["none"]), Model(bundles["int8"])
    vec = fp32.resolve_template(seed=0)[0]
    gen = bundles["generator"]

    def torch_route():
        mel = torch.from_numpy(audio.mel_spectrogram(wave[:frames * SR // 15]))[None]
        with torch.no_grad():
            poses = gen(mel, frames, torch.from_numpy(vec)[None]).numpy()[0]
        return model_space_to_keypoints(poses, fp32.config)

    ref = torch_route()
    rows = [("torch eager fp32 (reference route)", best(torch_route, repeat), 0.0, 0.0)]
    for label, m in (("onnxruntime fp32", fp32), ("onnxruntime int8 (static QDQ)", int8)):
        kp, _ = m.synthesize(wave, template=vec)
        d = np.linalg.norm(kp[..., :2] - ref[..., :2], axis=-1)
        rows.append((label, best(lambda: m.synthesize(wave, template=vec), repeat),
                     float(d.mean()), float(d.max())))
    return rows


def cold(cmd: list, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


HOUR_SCRIPT = """
import resource, sys
from gesturegen.runtime import load_model
kp, meta = load_model(sys.argv[1]).synthesize(sys.argv[2], seed=0)
from gesturegen.writers import write_keypoints
write_keypoints(sys.argv[3], kp, meta)
print(len(kp), resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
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


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/gesturegen-bench"))
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--hour-minutes", type=float, default=60.0)
    ap.add_argument("--skip-hour", action="store_true")
    a = ap.parse_args(argv)
    require("torch", "onnx", "onnxscript")
    a.work.mkdir(parents=True, exist_ok=True)
    import soundfile as sf
    import torch

    bundles = make_bundles(a.work)
    rows = engine_rows(bundles, a.repeat)
    for sec in (10, 24):
        sf.write(a.work / f"speech{sec}.wav", speechlike(float(sec), seed=sec), SR)
    exe = [sys.executable, "-m", "gesturegen", "synth"]
    model = ["--model", str(bundles["int8"])]
    cold_json = cold(exe + [str(a.work / "speech10.wav"), "-o", str(a.work / "o.json")] + model,
                     a.repeat)
    cold_json32 = cold(exe + [str(a.work / "speech10.wav"), "-o", str(a.work / "o.json"),
                              "--model", str(bundles["none"])], a.repeat)
    mp4 = cold(exe + [str(a.work / "speech24.wav"), "-o", str(a.work / "o.mp4")] + model,
               a.repeat)
    print(f"\nbenchmarks/bench_synth.py on {os.cpu_count()} cores, torch {torch.__version__}, "
          f"{torch.get_num_threads()} torch threads; paper-size generator (7,075,122 params), "
          f"random weights; median of {a.repeat}\n")
    t_torch = rows[0][1]
    print("| audio -> keypoints, 24 s | time | speed-up vs torch | vs torch fp32 px mean / max |")
    print("|---|---|---|---|")
    for label, t, mean_px, max_px in rows:
        print(f"| {label} | {t * 1000:.0f} ms | {t_torch / t:.2f}x | {mean_px:.3f} / "
              f"{max_px:.3f} |")
    print("\n| whole process | wall time | goal |\n|---|---|---|")
    print(f"| cold `gesturegen synth` 10 s -> JSON (int8 bundle) | {cold_json:.2f} s | "
          f"< {GOALS['cold_json']} s |")
    print(f"| cold `gesturegen synth` 10 s -> JSON (fp32 bundle) | {cold_json32:.2f} s | "
          f"< {GOALS['cold_json']} s |")
    print(f"| `gesturegen synth` 24 s -> MP4 1280x720 (int8 bundle) | {mp4:.2f} s | "
          f"< {GOALS['mp4_24s']} s |")
    batch_dir = a.work / "batch_in"
    batch_dir.mkdir(exist_ok=True)
    # Minutes of audio per file: with seconds, the jobs' start-up (spawn, imports, sessions)
    # is most of the wall time and hides the parallel speed-up.
    for k in range(BATCH_FILES):
        sf.write(batch_dir / f"clip{k}.wav", speechlike(BATCH_SECONDS, seed=100 + k), SR)
    walls = {}
    for jobs in (1, 2):
        out = a.work / f"batch_out{jobs}"
        walls[jobs] = cold([sys.executable, "-m", "gesturegen", "batch", str(batch_dir), "-o",
                            str(out), "--jobs", str(jobs), "--overwrite", "--model",
                            str(bundles["int8"])], 3)
    print(f"| `gesturegen batch` {BATCH_FILES} x {BATCH_SECONDS:g} s -> JSON, --jobs 1 / --jobs 2 | "
          f"{walls[1]:.2f} s / "
          f"{walls[2]:.2f} s ({walls[1] / walls[2]:.2f}x) | >= 1.7x |")
    if not a.skip_hour:
        for ext, kind in ((".npz", "int8"), (".npz", "none"), (".json", "int8")):
            frames, rss, wall = hour_rss(bundles[kind], a.work, a.hour_minutes, ext)
            print(f"| {a.hour_minutes:g} min audio -> {ext} ({'fp32' if kind == 'none' else kind}"
                  f"): peak RSS | {rss:.0f} MB ({frames} frames, {wall:.0f} s) | "
                  f"< {GOALS['rss_mb']} MB |")


if __name__ == "__main__":
    main()
