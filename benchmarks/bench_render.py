"""MP4 rendering, side by side in one run: the sequential route against the pipelined one,
libx264 settings (speed against file size and Y PSNR against the drawn frames), and ffmpeg's
AAC coders (speed against the decoded soundtrack's SNR). The soundtrack is recorded speech.

    python benchmarks/bench_render.py [--frames 300] [--repeat 5]

"sequential" is the route before the pipeline: a whole canvas copied, drawn and converted
per frame, written to ffmpeg on the drawing thread. Each row is the median of --repeat.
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
from bench_core import FPS, SIZE, moving_skeleton
from bench_synth import SPEECH

from gesturegen import audio, encode, render

AAC_CODERS = ("twoloop", "fast")  # ffmpeg's default coder, then the route's

# (preset, rate control); the first row is the comparison, the route's own setting is marked
SETTINGS = [("ultrafast", "-crf 23"), ("ultrafast", "-qp 23"), ("ultrafast", "-qp 26"),
            ("ultrafast", "-qp 28"), ("ultrafast", "-crf 28"), ("superfast", "-crf 23"),
            ("veryfast", "-crf 23")]


def sequential(kp, out, wav):
    """The route before the pipeline: every frame whole, written on the drawing thread."""
    w, h = SIZE
    painter = render._Painter(h)
    back = np.zeros((h, w, 3), np.uint8)
    frame = np.empty_like(back)
    yuv = np.empty((h * 3 // 2, w), np.uint8)
    proc = subprocess.Popen(render._encoder_cmd(out, SIZE, FPS, wav), stdin=subprocess.PIPE)
    encode.grow_pipe(proc.stdin)
    for pose in kp:
        np.copyto(frame, back)
        painter.draw(frame, pose)
        cv2.cvtColor(frame, cv2.COLOR_BGR2YUV_I420, dst=yuv)
        proc.stdin.write(yuv.data)
    proc.stdin.close()
    assert proc.wait() == 0


def pipelined(kp, out, wav):
    back = render._Background(None, SIZE, FPS)
    render._encode(kp, out, SIZE, FPS, wav, back, False)


def draw_only(kp, out, wav):
    """The drawing thread's share alone (no ffmpeg): the box-wise route."""
    back = render._Background(None, SIZE, FPS)
    drawer = encode.Drawer(render._Painter(SIZE[1]), back, SIZE)
    frames = [drawer.new_frame() for _ in range(encode.IN_FLIGHT)]
    for i, pose in enumerate(kp):
        drawer.draw(frames[i % len(frames)], pose)


def audio_snr(mp4: str, wave: np.ndarray) -> float:
    """SNR (dB) of the MP4's decoded soundtrack against the wave it was made from."""
    got = audio.load_audio(mp4)
    n = min(len(got), len(wave))
    return float(10 * np.log10(np.sum(wave[:n] ** 2) / np.sum((got[:n] - wave[:n]) ** 2)))


def median(fn, repeat, *args) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def drawn_luma(kp) -> np.ndarray:
    """(F, h, w) Y planes of the frames the route draws, to compare the encoded ones with."""
    back = render._Background(None, SIZE, FPS)
    drawer = encode.Drawer(render._Painter(SIZE[1]), back, SIZE)
    frame, out = drawer.new_frame(), []
    for pose in kp:
        drawer.draw(frame, pose)
        out.append(encode.planes(frame[0], *SIZE)[0].copy())
    return np.stack(out)


def luma_psnr(mp4: str, reference: np.ndarray) -> float:
    """Median over frames of the decoded video's Y PSNR (dB) against the drawn frames."""
    w, h = SIZE
    raw = subprocess.run([render.ffmpeg_exe(), "-v", "error", "-i", mp4, "-f", "rawvideo",
                          "-pix_fmt", "yuv420p", "-"], check=True, capture_output=True).stdout
    frames = np.frombuffer(raw, np.uint8).reshape(-1, w * h * 3 // 2)[:, :w * h]
    n = min(len(frames), len(reference))
    err = (frames[:n].astype(np.float64) - reference[:n].reshape(n, -1)) ** 2
    return float(np.median(10 * np.log10(255 ** 2 / np.maximum(err.mean(axis=1), 1e-10))))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    kp = moving_skeleton(a.frames)
    import soundfile

    with tempfile.TemporaryDirectory() as tmp:
        wav = os.path.join(tmp, "a.wav")
        wave = audio.load_audio(SPEECH)[:int(a.frames / FPS * 16000)]
        soundfile.write(wav, wave, 16000, subtype="FLOAT")
        out = os.path.join(tmp, "o.mp4")
        print(f"{a.frames} frames 1280x720 + AAC of speech, median of {a.repeat}, "
              f"{os.cpu_count()} CPUs")
        print("| route | frames/s | vs sequential |\n|---|---|---|")
        t_seq = median(sequential, a.repeat, kp, out, wav)
        t_pipe = median(pipelined, a.repeat, kp, out, wav)
        t_draw = median(draw_only, a.repeat, kp, out, wav)
        for name, t in (("sequential (whole frames, one thread)", t_seq),
                        ("pipelined (box-wise yuv420p, writer thread)", t_pipe),
                        ("drawing thread alone, no encoder", t_draw)):
            print(f"| {name} | {a.frames / t:.0f} | {t_seq / t:.2f}x |")
        print("\n| libx264 preset / rate | frames/s | size kB | Y PSNR dB | vs first |\n"
              "|---|---|---|---|---|")
        base = list(render.STILL_RATE)
        reference = drawn_luma(kp)
        rows = []
        try:
            for preset, rate in SETTINGS:
                render.X264_ARGS[render.X264_ARGS.index("-preset") + 1] = preset
                render.STILL_RATE = rate.split()
                t = median(pipelined, a.repeat, kp, out, wav)
                rows.append((f"{preset} / {rate}", t, os.path.getsize(out) / 1024,
                             luma_psnr(out, reference), (preset, rate.split()) == (
                                 "ultrafast", base)))
        finally:
            render.X264_ARGS[render.X264_ARGS.index("-preset") + 1] = "ultrafast"
            render.STILL_RATE = base
        for name, t, kb, psnr, ours in rows:
            print(f"| {name}{' (the route)' if ours else ''} | {a.frames / t:.0f} | {kb:.0f} | "
                  f"{psnr:.1f} | {rows[0][1] / t:.2f}x |")
        print("\n| AAC coder (128 kb/s) | frames/s | soundtrack SNR dB | vs first |\n"
              "|---|---|---|---|")
        base, rows = list(render.AAC_ARGS), []
        at = base.index("-aac_coder") + 1
        try:
            for coder in AAC_CODERS:
                render.AAC_ARGS[at] = coder
                t = median(pipelined, a.repeat, kp, out, wav)
                rows.append((coder, t, audio_snr(out, wave), coder == base[at]))
        finally:
            render.AAC_ARGS[:] = base
        for name, t, snr, ours in rows:
            print(f"| {name}{' (the route)' if ours else ''} | {a.frames / t:.0f} | {snr:.1f} | "
                  f"{rows[0][1] / t:.2f}x |")


if __name__ == "__main__":
    main()
