"""Time one audio -> keypoints route in a process of its own (bench_synth.py runs it).

    python benchmarks/time_route.py torch|onnx BUNDLE WEIGHTS.pt AUDIO SECONDS REPEAT OUT.npy

Prints the median seconds of REPEAT passes after one warm-up and saves the keypoints to
OUT.npy. `torch` is the reference's route (the mel in numpy, the paper-size generator in torch
eager; WEIGHTS.pt a state dict of gesturegen.train.build_generator("sdt")), `onnx` the
runtime's (BUNDLE's generator in onnxruntime). Both hear the input mirrored past its ends, as
the runtime does, and use template 0 of BUNDLE's seed 0.

Each route gets a process of its own because, measured in one process, each one's time
depended on what ran there before: torch eager took 205 ms on 24 s right after an export
and 414 ms in a fresh process (glibc returning its ~50 MB activations to the system after
every pass, so each pass page-faults them back), and onnxruntime took 292 ms after torch had
run (torch's OpenMP threads still spinning) against 174 ms alone.
"""

from __future__ import annotations

import statistics
import sys
import time

import numpy as np


def main(argv=None) -> None:
    route, bundle, weights, audio_path, seconds, repeat, out = (argv or sys.argv[1:])
    from gesturegen import audio, runtime
    from gesturegen.audio import read_wave
    from gesturegen.runtime import Model
    from gesturegen.skeleton import model_space_to_keypoints

    sr = audio.SAMPLE_RATE
    wave = read_wave(audio_path)[0][:int(float(seconds) * sr)]
    model = Model(bundle)
    vec = model.resolve_template(seed=0)[0]
    if route == "onnx":
        def run():
            return model.synthesize(wave, template=vec)[0]
    elif route == "torch":
        import torch

        from gesturegen.train import build_generator

        gen = build_generator("sdt", template_dim=len(vec)).eval()
        gen.load_state_dict(torch.load(weights))
        frames, edge = audio.num_frames(len(wave)), runtime.EDGE_FRAMES

        def run():
            heard = np.pad(wave[:frames * sr // 15], edge * sr // 15, mode="reflect")
            mel = torch.from_numpy(audio.mel_spectrogram(heard))[None]
            with torch.no_grad():
                poses = gen(mel, frames + 2 * edge, torch.from_numpy(vec)[None]).numpy()[0]
            return model_space_to_keypoints(poses[edge:edge + frames], model.config)
    else:
        sys.exit(f"unknown route {route!r}: torch or onnx")
    kp = run()  # warm up: sessions, allocator, caches
    times = []
    for _ in range(int(repeat)):
        t = time.perf_counter()
        run()
        times.append(time.perf_counter() - t)
    np.save(out, kp)
    print(statistics.median(times))


if __name__ == "__main__":
    main()
