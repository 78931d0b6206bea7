"""Speech from the installed TTS engines (espeak-ng, flite, festival), one voice a stream."""

from __future__ import annotations

import functools
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from gesturegen.audio import SAMPLE_RATE
from gesturegen.data import espeak

ENGINES = ("espeak", "flite", "festival")
STRETCH = (0.8, 1.35)  # duration stretch of flite and festival: 1 = the voice's own, 1.35 slower
# flite's built-in voices and the range of their target mean f0 in Hz (--setf
# int_f0_target_mean); awb_time is left out: it only speaks times of day.
FLITE_VOICES = {"kal": (85, 130), "kal16": (85, 130), "awb": (85, 130), "rms": (85, 130),
                "slt": (150, 220)}
# festival voices whose intonation is the f2b linear-regression model (int_lr_params): the
# range of target mean f0 in Hz; other installed voices keep their own pitch.
FESTIVAL_LR_F0 = {"kal_diphone": (85, 140)}
FESTIVAL_LR_MODEL = "(model_f0_mean 170) (model_f0_std 34)"  # as kal_diphone.scm sets it
TIMEOUT_S = 120  # one engine call


def _probe(cmd: list[str]) -> str:
    try:
        done = subprocess.run(cmd, capture_output=True, text=True, timeout=30)
    except (subprocess.SubprocessError, OSError):
        return ""
    return done.stdout + done.stderr


@functools.lru_cache(maxsize=None)
def installed() -> dict[str, tuple[str, ...]]:
    """Engine -> its usable installed voices (espeak: its English voice list), sorted."""
    found = {}
    if espeak.available():
        found["espeak"] = tuple(espeak.VOICES["en"])
    if shutil.which("flite"):
        listed = _probe(["flite", "-lv"]).replace("Voices available:", "").split()
        voices = tuple(sorted(v for v in listed if v in FLITE_VOICES))
        if voices:
            found["flite"] = voices
    if shutil.which("text2wave") and shutil.which("festival"):
        listed = _probe(["festival", "-b", "(print (voice.list))"]).strip().strip("()").split()
        if listed:
            found["festival"] = tuple(sorted(listed))
    return found


def choices(languages=("en", "cmn"), engines=None) -> list[tuple[str, str]]:
    """The (language, engine) pairs installed here that can speak (Mandarin only through
    espeak-ng); ValueError for an unknown name or when none can."""
    languages = tuple(languages)
    have = installed()
    wanted = ENGINES if engines is None else tuple(engines)
    bad = [e for e in wanted if e not in ENGINES]
    bad_lang = [lang for lang in languages if lang not in espeak.LANGUAGES]
    if bad or bad_lang or not wanted or not languages:
        raise ValueError(f"unknown TTS engine(s) {bad} or language(s) {bad_lang}: engines are "
                         f"{', '.join(ENGINES)}; languages {', '.join(espeak.LANGUAGES)}")
    pairs = [(lang, e) for lang in languages for e in wanted
             if e in have and (lang == "en" or e == "espeak")]
    if not pairs:
        raise ValueError(f"no TTS engine for languages {', '.join(languages)} among "
                         f"{', '.join(wanted)} is installed (installed: "
                         f"{', '.join(have) or 'none'}); apt install espeak-ng flite festival, "
                         f"or use --audio babble")
    return pairs


def _run_wave(cmd: list[str], wav: Path, name: str) -> np.ndarray:
    """Run an engine that writes `wav`; its audio as float32 mono at 16 kHz."""
    import soundfile as sf  # lazily: `import gesturegen` and --help stay light
    import soxr

    try:
        subprocess.run(cmd, capture_output=True, check=True, timeout=TIMEOUT_S)
        wave, sr = sf.read(wav, dtype="float32", always_2d=True)
    except (subprocess.SubprocessError, OSError, RuntimeError) as e:
        raise RuntimeError(f"{name} failed: {e}") from e
    wave = wave.mean(axis=1)
    if sr != SAMPLE_RATE:  # flite's kal is an 8 kHz voice
        wave = soxr.resample(wave, sr, SAMPLE_RATE, quality="HQ")
    return np.asarray(wave, dtype=np.float32)


def _flite(text: str, voice: str, stretch: float, f0: int, tmp: Path) -> np.ndarray:
    (tmp / "text.txt").write_text(text, encoding="utf-8")
    cmd = ["flite", "-voice", voice, "-f", str(tmp / "text.txt"), "-o", str(tmp / "out.wav"),
           "--setf", f"duration_stretch={stretch:.3f}", "--setf", f"int_f0_target_mean={f0}"]
    return _run_wave(cmd, tmp / "out.wav", f"flite voice {voice}")


def _festival(text: str, voice: str, stretch: float, f0: int | None, tmp: Path) -> np.ndarray:
    (tmp / "text.txt").write_text(text, encoding="utf-8")
    # The voice is loaded first: loading it resets the stretch and the intonation targets.
    setup = f"(begin (voice_{voice}) (Parameter.set 'Duration_Stretch {stretch:.3f})"
    if f0 is not None:
        setup += (f" (set! int_lr_params '((target_f0_mean {f0}) (target_f0_std {f0 // 7})"
                  f" {FESTIVAL_LR_MODEL}))")
    cmd = ["text2wave", "-o", str(tmp / "out.wav"), "-eval", setup + ")", str(tmp / "text.txt")]
    return _run_wave(cmd, tmp / "out.wav", f"festival voice {voice}")


def speech_stream(n_samples: int, rng: np.random.Generator, languages=("en", "cmn"),
                  engines=None) -> tuple[np.ndarray, dict]:
    """At least `n_samples` of one installed engine and voice reading random sentences, with
    pauses between them (float32 mono, 16 kHz), and dict(engine, language, voice, rate, pitch).

    A language of `languages` is drawn first, then an engine among the installed ones of
    `engines` (None: all of ENGINES) that speaks it, uniformly; then one voice, rate and pitch
    for the whole stream, like one speaker's recording session. rate: espeak-ng's words per
    minute, else the duration stretch (1.2 = 20 % slower than the voice's own); pitch:
    espeak-ng's 0-99, else the target mean f0 in Hz (None where the voice has its own).
    rate is what was asked: festival voices other than the diphone ones (HTS, clunits) may
    not follow Duration_Stretch. The same rng state and installed engines give the same bytes.
    """
    pairs = choices(languages, engines)
    spoken = list(dict.fromkeys(lang for lang, _ in pairs))  # in the order of `languages`
    language = spoken[rng.integers(len(spoken))]
    engines_of = [e for lang, e in pairs if lang == language]
    engine = engines_of[rng.integers(len(engines_of))]
    if engine == "espeak":
        wave, info = espeak.espeak_stream(n_samples, rng, (language,))
        return wave, {"engine": engine, **info}
    voices = installed()[engine]
    voice = voices[rng.integers(len(voices))]
    stretch = round(float(rng.uniform(*STRETCH)), 3)
    span = FLITE_VOICES.get(voice) if engine == "flite" else FESTIVAL_LR_F0.get(voice)
    f0 = int(rng.integers(span[0], span[1] + 1)) if span else None
    say = _flite if engine == "flite" else _festival
    with tempfile.TemporaryDirectory(prefix="gesturegen-tts-") as tmp:
        wave = espeak.speak_session(n_samples, rng, language,
                                    lambda text: say(text, voice, stretch, f0, Path(tmp)),
                                    f"{engine} voice {voice}")
    return wave, {"engine": engine, "language": language, "voice": voice, "rate": stretch,
                  "pitch": f0}
