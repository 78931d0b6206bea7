"""The paper's demo route, reimplemented faithfully for timing: torch + librosa + OpenCV JPEGs + ffmpeg.

    python benchmarks/demo_route.py WEIGHTS.pt BUNDLE AUDIO OUT(.npz|.mp4)

A reimplementation, not the reference's own script (that needs its configs, a CUDA build
and the dataset's files): the same stages in the same order as its demo. Audio read with
librosa at 16 kHz; the mel in torch (torch.stft + the torchaudio filterbank; torchaudio is
not installed here); the paper-size generator in torch eager; every frame drawn on a fresh
canvas with one cv2.line per edge and written as a JPEG; ffmpeg over the JPEG sequence and
the audio with its default H.264 settings. WEIGHTS.pt is a state dict of
gesturegen.train.build_generator("sdt"); BUNDLE gives the denormalisation stats.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

import cv2
import librosa
import numpy as np
import torch

from gesturegen import audio, skeleton
from gesturegen.config import ModelConfig
from gesturegen.skeleton import model_space_to_keypoints
from gesturegen.train import build_generator

FPS = 15


def mel(wave: np.ndarray) -> torch.Tensor:
    fb = torch.from_numpy(np.ascontiguousarray(audio.mel_filterbank(), dtype=np.float32))
    spec = torch.stft(torch.from_numpy(wave), 512, 160, 400, torch.hann_window(400),
                      center=True, pad_mode="reflect", return_complex=True).abs() ** 2
    return (fb @ spec)[None]


def main(weights, bundle, audio_path, out) -> None:
    cfg = ModelConfig.load(os.path.join(bundle, "model.json"))
    gen = build_generator("sdt", template_dim=cfg.template_dim).eval()
    gen.load_state_dict(torch.load(weights))
    wave, _ = librosa.load(audio_path, sr=audio.SAMPLE_RATE)
    frames = audio.num_frames(len(wave))
    template = torch.from_numpy(np.random.default_rng(0).standard_normal((1, cfg.template_dim))
                                .astype(np.float32))
    with torch.no_grad():
        poses = gen(mel(wave[:frames * audio.SAMPLE_RATE // FPS]), frames, template).numpy()[0]
    kp = model_space_to_keypoints(poses, cfg)
    if out.endswith(".npz"):
        np.savez(out, pose=kp.transpose(0, 2, 1))
        return
    edges = skeleton.BODY_EDGES + skeleton.FACE_EDGES + skeleton.HAND_EDGES
    w, h = cfg.canvas
    with tempfile.TemporaryDirectory() as tmp:
        for i, pose in enumerate(kp):
            canvas = np.zeros((h, w, 3), np.uint8) + 255
            for a, b in edges:
                cv2.line(canvas, (int(pose[a, 0]), int(pose[a, 1])),
                         (int(pose[b, 0]), int(pose[b, 1])), (25, 175, 25), 2, cv2.LINE_AA)
            cv2.imwrite(os.path.join(tmp, f"{i:06d}.jpg"), canvas)
        subprocess.run([audio.ffmpeg_exe(), "-v", "error", "-y", "-framerate", str(FPS), "-i",
                        os.path.join(tmp, "%06d.jpg"), "-i", audio_path, "-pix_fmt", "yuv420p",
                        "-shortest", out], check=True)


if __name__ == "__main__":
    if len(sys.argv) != 5:
        sys.exit(__doc__.splitlines()[2].strip())
    main(*sys.argv[1:])
