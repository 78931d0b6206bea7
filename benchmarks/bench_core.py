"""Core speed, side by side: MP4 rendering (ours vs the reference's route) and mel spectrograms.

Run: python benchmarks/bench_core.py [--frames 300] [--repeats 3]. Prints medians over repeats.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import tempfile
import time

import cv2
import numpy as np
from _extra import require  # benchmarks/ is sys.path[0] when run as a script

from gesturegen import audio, render, skeleton

SIZE = (1280, 720)  # px, the canvas keypoints are made for
FPS = 15.0  # frames/s
MEL_SECONDS = 24.0  # s of audio for the mel timing


def moving_skeleton(num_frames: int, width: int = SIZE[0], height: int = SIZE[1]) -> np.ndarray:
    """A plausible talking upper body: swaying torso, swinging arms, spread fingers, moving lips."""
    t = np.arange(num_frames, dtype=np.float32) / FPS
    kp = np.zeros((num_frames, skeleton.NUM_KEYPOINTS, 3), np.float32)
    neck = np.stack([width / 2 + 10 * np.sin(0.7 * t), height * 0.45 + 4 * np.sin(1.3 * t)], -1)
    head = neck + [0, -110]
    kp[:, 1, :2], kp[:, 0, :2] = neck, head
    kp[:, 15, :2], kp[:, 16, :2] = head + [-18, -15], head + [18, -15]
    for side, (sh, el, wr), hand0 in ((-1, (2, 3, 4), skeleton.HAND_RIGHT.start),
                                      (1, (5, 6, 7), skeleton.HAND_LEFT.start)):
        kp[:, sh, :2] = neck + [side * 95, 8]
        kp[:, el, :2] = kp[:, sh, :2] + [side * 30, 120]
        bend = 0.8 * np.sin(3.0 * t + 0.5 * side) - 0.3
        wrist = kp[:, el, :2] + 110 * np.stack([side * 0.6 * np.cos(bend), -np.sin(bend)], -1)
        kp[:, wr, :2] = kp[:, hand0, :2] = wrist
        for finger in range(5):
            angle = -np.pi / 2 + side * (finger - 2) * 0.35 + 0.3 * np.sin(2 * t + finger)
            for j in range(4):
                ray = (18 + 12 * j) * np.stack([np.cos(angle), np.sin(angle)], -1)
                kp[:, hand0 + 1 + 4 * finger + j, :2] = wrist + ray
    # Face: 70 points on an oval around the head, lips opening with a syllable rhythm.
    angle = np.linspace(0, 2 * np.pi, 70, endpoint=False)
    face = np.stack([40 * np.cos(angle), 50 * np.sin(angle)], -1)
    kp[:, skeleton.FACE, :2] = head[:, None] + face
    kp[:, 25 + 48:25 + 68, 1] += (8 * np.abs(np.sin(5 * t)))[:, None]
    kp[:, skeleton.PRODUCED_137, 2] = 1.0
    kp[:, ~skeleton.PRODUCED_137] = 0.0
    return kp


def render_ours(kp, wave, out):
    render.render_video(kp, out, fps=FPS, audio=wave, size=SIZE)


def render_reference_route(kp, wave, out):
    """The reference's route: a fresh canvas per frame, one cv2.line per edge, JPEG files,
    then ffmpeg over the JPEG sequence and a WAV with its default H.264 settings."""
    import soundfile

    edges = skeleton.BODY_EDGES + skeleton.FACE_EDGES + skeleton.HAND_EDGES
    with tempfile.TemporaryDirectory() as tmp:
        for i, pose in enumerate(kp):
            canvas = np.zeros((SIZE[1], SIZE[0], 3), np.uint8) + 255
            for a, b in edges:
                cv2.line(canvas, (int(pose[a, 0]), int(pose[a, 1])),
                         (int(pose[b, 0]), int(pose[b, 1])), (25, 175, 25), 2, cv2.LINE_AA)
            cv2.imwrite(os.path.join(tmp, f"{i:06d}.jpg"), canvas)
        wav = os.path.join(tmp, "audio.wav")
        soundfile.write(wav, wave, audio.SAMPLE_RATE)
        subprocess.run([render.ffmpeg_exe(), "-v", "error", "-y", "-framerate", str(FPS),
                        "-pattern_type", "glob", "-i", os.path.join(tmp, "*.jpg"), "-i", wav,
                        "-filter_complex", "[0:v][1:a]concat=n=1:v=1:a=1", out], check=True)


def timed(fn, *args, repeats: int) -> float:
    """Median seconds of `repeats` calls."""
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def mel_librosa(wave):
    import librosa

    return librosa.feature.melspectrogram(
        y=wave, sr=audio.SAMPLE_RATE, n_fft=512, win_length=400, hop_length=160, fmin=55,
        fmax=7500, n_mels=80, power=2.0, htk=True, norm=None, center=True, pad_mode="reflect")


def mel_torch_factory():
    """A torchaudio-equivalent mel (torch.stft + the same filterbank), or None without torch."""
    try:
        import torch
    except ImportError:
        return None
    torch.set_num_threads(2)
    fb = torch.from_numpy(np.ascontiguousarray(audio.mel_filterbank(), dtype=np.float32))
    window = torch.hann_window(400)

    def mel(wave):
        with torch.no_grad():
            spec = torch.stft(torch.from_numpy(wave), 512, 160, 400, window, center=True,
                              pad_mode="reflect", return_complex=True).abs() ** 2
            return (fb @ spec).numpy()  # (80, 257) @ (257, T)

    return mel


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=300, help="frames rendered per repeat")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--mel-repeats", type=int, default=20)
    args = parser.parse_args()
    require("torch", "librosa")

    kp = moving_skeleton(args.frames)
    wave = (0.05 * np.random.default_rng(0).standard_normal(
        int(args.frames / FPS * audio.SAMPLE_RATE))).astype(np.float32)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        ours = timed(render_ours, kp, wave, os.path.join(tmp, "ours.mp4"), repeats=args.repeats)
        ref = timed(render_reference_route, kp, wave, os.path.join(tmp, "ref.mp4"),
                    repeats=args.repeats)
        frames = render.probe(os.path.join(tmp, "ours.mp4"))["num_video_frames"]
    assert frames == args.frames, f"our MP4 has {frames} frames, expected {args.frames}"
    rows.append(("render 1280x720 + AAC, ours (one canvas, yuv420p pipe)",
                 f"{args.frames / ours:.0f} frames/s", "1.00x"))
    rows.append(("render, reference route (fresh canvas, JPEGs, ffmpeg)",
                 f"{args.frames / ref:.0f} frames/s", f"{ref / ours:.2f}x"))

    speech = (0.05 * np.random.default_rng(1).standard_normal(
        int(MEL_SECONDS * audio.SAMPLE_RATE))).astype(np.float32)
    audio.mel_spectrogram(speech)  # warm caches (filterbank, window)
    mel_ours = timed(audio.mel_spectrogram, speech, repeats=args.mel_repeats)
    rows.append((f"mel {MEL_SECONDS:.0f} s audio, gesturegen.audio (numpy)",
                 f"{mel_ours * 1e3:.1f} ms", "1.00x"))
    start = time.perf_counter()
    mel_librosa(speech)  # the first call compiles numba kernels
    first = time.perf_counter() - start
    mel_lib = timed(mel_librosa, speech, repeats=args.mel_repeats)
    rows.append(("mel, librosa (warm)", f"{mel_lib * 1e3:.1f} ms", f"{mel_lib / mel_ours:.2f}x"))
    rows.append(("mel, librosa (first call, numba compile)", f"{first * 1e3:.0f} ms",
                 f"{first / mel_ours:.0f}x"))
    mel_torch = mel_torch_factory()
    if mel_torch is not None:
        mel_torch(speech)
        mt = timed(mel_torch, speech, repeats=args.mel_repeats)
        rows.append(("mel, torch.stft (torchaudio-equivalent)", f"{mt * 1e3:.1f} ms",
                     f"{mt / mel_ours:.2f}x"))

    width = max(len(r[0]) for r in rows)
    print(f"{'benchmark':<{width}}  {'median':>14}  {'time/ours':>9}")
    for name, value, ratio in rows:
        print(f"{name:<{width}}  {value:>14}  {ratio:>9}")
    print(f"(render: {args.frames} frames x {args.repeats} repeats; mel: {args.mel_repeats} "
          f"repeats; {os.cpu_count()} CPUs; time/ours > 1 means slower than ours)")


if __name__ == "__main__":
    main()
