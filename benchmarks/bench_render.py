"""MP4 rendering, side by side in one run: the sequential route against the pipelined one,
and libx264 settings (speed against file size).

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

from gesturegen import encode, render

PRESETS = [("ultrafast", 23), ("ultrafast", 28), ("superfast", 23), ("veryfast", 23)]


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


def median(fn, repeat, *args) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args(argv)
    kp = moving_skeleton(a.frames)
    import soundfile

    with tempfile.TemporaryDirectory() as tmp:
        wav = os.path.join(tmp, "a.wav")
        soundfile.write(wav, np.zeros(int(a.frames / FPS * 16000), np.float32), 16000)
        out = os.path.join(tmp, "o.mp4")
        print(f"{a.frames} frames 1280x720 + AAC, median of {a.repeat}, {os.cpu_count()} CPUs")
        print("| route | frames/s | vs sequential |\n|---|---|---|")
        t_seq = median(sequential, a.repeat, kp, out, wav)
        t_pipe = median(pipelined, a.repeat, kp, out, wav)
        t_draw = median(draw_only, a.repeat, kp, out, wav)
        for name, t in (("sequential (whole frames, one thread)", t_seq),
                        ("pipelined (box-wise yuv420p, writer thread)", t_pipe),
                        ("drawing thread alone, no encoder", t_draw)):
            print(f"| {name} | {a.frames / t:.0f} | {t_seq / t:.2f}x |")
        print("\n| libx264 preset / crf | frames/s | size kB | vs current |\n|---|---|---|---|")
        base = list(render.X264_ARGS)
        rows = []
        try:
            for preset, crf in PRESETS:
                render.X264_ARGS = ["-c:v", "libx264", "-preset", preset, "-crf", str(crf),
                                    "-pix_fmt", "yuv420p"]
                t = median(pipelined, a.repeat, kp, out, wav)
                rows.append((f"{preset} / {crf}", t, os.path.getsize(out) / 1024))
        finally:
            render.X264_ARGS = base
        for name, t, kb in rows:
            print(f"| {name} | {a.frames / t:.0f} | {kb:.0f} | {rows[0][1] / t:.2f}x |")


if __name__ == "__main__":
    main()
