"""Speech from espeak-ng: random English sentences and Mandarin pinyin, several voices and rates."""

from __future__ import annotations

import io
import shutil
import subprocess

import numpy as np

from gesturegen.audio import SAMPLE_RATE

RATES_WPM = (130, 200)  # words per minute, espeak-ng -s
PITCH = (25, 75)  # espeak-ng -p, 0..99
VOICES = {
    "en": ["en-us", "en-gb", "en-gb-scotland", "en-gb-x-rp", "en-029", "en-us-nyc",
           "en-gb-x-gbclan"],
    "cmn": ["cmn-latn-pinyin"],  # the plain `cmn` voice reads tone digits aloud in English
}
VARIANTS = ["", "+m1", "+m3", "+m5", "+m7", "+f1", "+f2", "+f3", "+f4"]
LANGUAGES = tuple(VOICES)

_NOUNS = ("people government idea problem market story week company system program question "
          "country night point home water room mother money music party family city road "
          "teacher doctor garden window science future weather computer river picture").split()
_VERBS = ("know think want tell find give believe remember explain build change open follow "
          "understand watch bring carry start learn answer forget imagine need").split()
_ADJS = ("important small different large local political social real whole strong clear "
         "simple hard early young bright quiet strange honest serious wonderful").split()
_ADVS = ("really actually never always probably quickly finally certainly suddenly "
         "honestly").split()
_SUBJ = ("I you we they she he everyone nobody my friend the president our neighbour").split()
_TEMPLATES = (
    "{s} {adv} {v} the {a} {n}.",
    "{s} {v} that the {n} is {a}.",
    "Why would {s} {v} the {n}?",
    "The {n} of the {n2} is {adv} {a}, and {s} {v} it.",
    "{s} did not {v} the {a} {n} until last {n2}.",
    "Well, the {n} is {a}, but the {n2} is {a2}!",
    "If {s} {v} the {n}, {s2} will {v2} the {n2}.",
    "Listen, this {n} is {adv} {a}.",
)
_INITIALS = "b p m f d t n l g k h j q x zh ch sh r z c s y w".split()
_FINALS = ("a o e ai ei ao ou an en ang eng ong i ia ie iao iu ian in ing u ua uo uai ui uan "
           "un").split()


def available() -> bool:
    return shutil.which("espeak-ng") is not None


def _english(rng: np.random.Generator) -> str:
    pick = lambda words: words[rng.integers(len(words))]  # noqa: E731 - tiny local helper
    text = _TEMPLATES[rng.integers(len(_TEMPLATES))].format(
        s=pick(_SUBJ), s2=pick(_SUBJ), v=pick(_VERBS), v2=pick(_VERBS), n=pick(_NOUNS),
        n2=pick(_NOUNS), a=pick(_ADJS), a2=pick(_ADJS), adv=pick(_ADVS))
    return text[0].upper() + text[1:]


def _pinyin(rng: np.random.Generator) -> str:
    words = []
    for _ in range(int(rng.integers(3, 9))):
        syl = [_INITIALS[rng.integers(len(_INITIALS))] + _FINALS[rng.integers(len(_FINALS))]
               + str(int(rng.integers(1, 5))) for _ in range(int(rng.integers(1, 3)))]
        words.append("".join(syl))
    return " ".join(words) + rng.choice([".", ",", "?", "."])


def sentences(language: str, rng: np.random.Generator, n: int) -> str:
    """`n` random sentences of `language` ('en' or 'cmn') as one text."""
    make = _english if language == "en" else _pinyin
    return " ".join(make(rng) for _ in range(n))


def speak(text: str, voice: str, rate: int, pitch: int) -> np.ndarray:
    """Synthesize `text` with espeak-ng; float32 mono at 16 kHz."""
    import soundfile as sf  # lazily: `import gesturegen` and --help stay light
    import soxr

    exe = shutil.which("espeak-ng")
    if exe is None:
        raise ValueError("espeak-ng is not installed (apt install espeak-ng); "
                         "or use --audio babble or --audio FOLDER")
    cmd = [exe, "-v", voice, "-s", str(rate), "-p", str(pitch), "--stdout"]
    try:
        out = subprocess.run(cmd, input=text.encode("utf-8"), capture_output=True, check=True,
                             timeout=120).stdout
        wave, sr = sf.read(io.BytesIO(out), dtype="float32", always_2d=True)
    except (subprocess.SubprocessError, OSError, RuntimeError) as e:
        raise RuntimeError(f"espeak-ng failed for voice {voice}: {e}") from e
    wave = wave.mean(axis=1)
    if sr != SAMPLE_RATE:
        wave = soxr.resample(wave, sr, SAMPLE_RATE, quality="HQ")
    return np.asarray(wave, dtype=np.float32)


def espeak_stream(n_samples: int, rng: np.random.Generator,
                  languages=LANGUAGES) -> tuple[np.ndarray, dict]:
    """At least `n_samples` of one voice speaking random sentences, with pauses between them,
    and what spoke: dict(language, voice, rate, pitch).

    One voice, rate and pitch per stream, like one speaker's recording session.
    """
    language = languages[rng.integers(len(languages))]
    if language not in VOICES:
        raise ValueError(f"unknown espeak language {language!r}: use {', '.join(LANGUAGES)}")
    voices = VOICES[language]
    voice = voices[rng.integers(len(voices))] + VARIANTS[rng.integers(len(VARIANTS))]
    rate = int(rng.integers(RATES_WPM[0], RATES_WPM[1] + 1))
    pitch = int(rng.integers(PITCH[0], PITCH[1] + 1))
    stream = speak_session(n_samples, rng, language,
                           lambda text: speak(text, voice, rate, pitch), f"espeak-ng voice {voice}")
    return stream, {"language": language, "voice": voice, "rate": rate, "pitch": pitch}


def pause_seconds(rng: np.random.Generator) -> float:
    """A pause between phrases: short breaths (0.15-0.6 s) and, one time in three, the long
    pauses of real talk (0.8-2.5 s) in which a speaker's hands come to rest and the mouth
    closes; TTS alone pauses only briefly between sentences, so a model trained on it never
    learns silence."""
    if rng.random() < 1 / 3:
        return float(rng.uniform(0.8, 2.5))
    return float(rng.uniform(0.15, 0.6))


def speak_session(n_samples: int, rng: np.random.Generator, language: str, say,
                  name: str) -> np.ndarray:
    """At least `n_samples` of `say(text) -> wave` reading phrases of 1-3 random sentences of
    `language` with pauses between them (`pause_seconds`), scaled to a peak of 0.4-0.8."""
    parts, total = [], 0
    while total < n_samples:
        wave = say(sentences(language, rng, int(rng.integers(1, 4))))
        if wave.size == 0:
            raise RuntimeError(f"{name} produced no audio")
        pause = np.zeros(int(pause_seconds(rng) * SAMPLE_RATE), np.float32)
        parts += [wave, pause]
        total += wave.size + pause.size
    stream = np.concatenate(parts)
    peak = float(np.max(np.abs(stream))) or 1.0
    return stream * np.float32(rng.uniform(0.4, 0.8) / peak)
