"""How far each synthetic speech source sits from real recordings, in the mel the model hears.

    python benchmarks/speech_likeness.py REAL_DIR [--clips 64] [--seed 0] [--work DIR]

REAL_DIR holds real recordings (benchmarks/get_real_speech.py makes one); they are cut into
4.27 s clips and split into wideband and telephone-band ones (under 0.1 % of the power above
4 kHz). For each source (babble, espeak, tts, tts + augment; `dataset synth`, English) and
each real group: the mean log-mel spectrum's shape (its mean over the bands removed) and each
band's spread over time, as mean absolute differences in dB. Log-mel has a floor 60 dB below
each clip's peak so that digital silence does not dominate. Smaller is closer to real.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from gesturegen.audio import (AUDIO_SUFFIXES, CLIP_SAMPLES, SAMPLE_RATE, load_audio,
                              mel_spectrogram)
from gesturegen.data.generate import make_synthetic
from gesturegen.data.sdt import SPLITS, load_split

SOURCES = {"babble": ("babble", False), "espeak": ("espeak", False), "tts": ("tts", False),
           "tts + augment": ("tts", True)}
FLOOR_DB = 60.0  # log-mel floor below each clip's peak


def profile(waves) -> tuple[np.ndarray, np.ndarray]:
    """Mean log-mel shape (dB, mean over bands removed) and mean per-band std over time."""
    shapes, spreads = [], []
    for w in waves:
        mel = mel_spectrogram(w)
        log = 10 * np.log10(mel + mel.max() * 10 ** (-FLOOR_DB / 10) + 1e-20)
        shapes.append(log.mean(axis=1))
        spreads.append(log.std(axis=1))
    shape = np.mean(shapes, axis=0)
    return shape - shape.mean(), np.mean(spreads, axis=0)


def real_groups(folder: Path) -> dict[str, list[np.ndarray]]:
    groups = {"real wideband": [], "real phone": []}
    for path in sorted(p for p in folder.iterdir() if p.suffix.lower() in AUDIO_SUFFIXES):
        wave = load_audio(path)
        spec = np.abs(np.fft.rfft(wave)) ** 2
        high = spec[np.fft.rfftfreq(wave.size, 1 / SAMPLE_RATE) > 4000].sum() / spec.sum()
        cut = [wave[i:i + CLIP_SAMPLES] for i in range(0, wave.size - CLIP_SAMPLES + 1,
                                                       CLIP_SAMPLES)] or [wave]
        groups["real phone" if high < 1e-3 else "real wideband"] += cut
    return {k: v for k, v in groups.items() if v}


def synthetic(work: Path, name: str, clips: int, seed: int) -> list[np.ndarray]:
    audio, augment = SOURCES[name]
    speaker = name.replace(" + ", "_")
    make_synthetic(work, clips, seed=seed, speaker=speaker, audio=audio, languages=("en",),
                   augment=augment, overwrite=True)
    return [a for s in SPLITS for a in load_split(work / speaker, s)["audio"]]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("real_dir", type=Path)
    ap.add_argument("--clips", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, default=None, help="keep the synthetic sets here")
    args = ap.parse_args(argv)
    groups = real_groups(args.real_dir)
    refs = {k: profile(v) for k, v in groups.items()}
    counts = {k: len(v) for k, v in groups.items()}
    print(f"real clips: {counts}; {args.clips} synthetic clips per source, seed {args.seed}")
    print(f"{'source':14s}" + "".join(f" | {k + ' shape':>19s} spread" for k in refs))
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        for name in SOURCES:
            shape, spread = profile(synthetic(work, name, args.clips, args.seed))
            gaps = [(np.mean(np.abs(shape - s)), np.mean(np.abs(spread - d)))
                    for s, d in refs.values()]
            row = "".join(f" | {a:16.1f} dB {b:3.1f} dB" for a, b in gaps)
            print(f"{name:14s}{row}")


if __name__ == "__main__":
    main()
