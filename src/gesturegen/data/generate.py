"""Write a synthetic speaker in the SDT layout: clips, processed_137.csv, styles.csv, stats.json."""

from __future__ import annotations

import json
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from gesturegen.audio import (AUDIO_SUFFIXES, CLIP_FRAMES, CLIP_SAMPLES, FPS, SAMPLE_RATE,
                              load_audio)
from gesturegen.data import sdt
from gesturegen.data.augment import augment, describe, room_tone
from gesturegen.data.espeak import LANGUAGES, available, espeak_stream
from gesturegen.data.tts import choices, speech_stream
from gesturegen.data.features import QUIET_REF_DB, SILENCE_DB, analyse
from gesturegen.data.report import stats_with_report
from gesturegen.data.stats import write_stats
from gesturegen.data.babble import babble
from gesturegen.data.speakers import GENERIC, get_preset
from gesturegen.data.gestures import PHRASE_LOUDNESS
from gesturegen.data.synthetic import STYLE_COLUMNS, sample_style, simulate_clip
from gesturegen.files import atomic_path

CLIPS_PER_TASK = 8  # clips a worker makes per task; also clips per espeak voice session
SPLIT_OF_DIGIT = ["train"] * 8 + ["dev", "test"]  # clip k goes to SPLIT_OF_DIGIT[k % 10]
STYLES_NAME = "styles.csv"
INFO_NAME = "dataset.json"
MIN_SPEECH = 0.3  # a clip cut from a user's file needs speech in this share of its frames
PAUSE_SECONDS = (1.5, 3.0)  # a long pause cut into a speaking clip (--long-pauses)
PAUSE_EDGE = 0.3  # s of speech kept at least on either side of it
# frames of the talk around a clip that its motion is simulated over, then cut away: a clip is
# a stretch of talk that was going on, and a speaker planned from its first frame began every
# clip with a lurch and slowed at its end (the wrists' first step 2.9x their median speed,
# the last 0.7x; docs/results.md (v)). 15 frames are 16,000 samples, a whole number.
CONTEXT_FRAMES = 15
CONTEXT_SAMPLES = CONTEXT_FRAMES * SAMPLE_RATE // FPS
# dBFS: a quiet clip's room tone stays under the level at which the synthetic speaker would
# hear a phrase in it (loudness PHRASE_LOUDNESS above the floor of a quiet clip's reference)
ROOM_TONE_TOP_DB = QUIET_REF_DB - SILENCE_DB * (1.0 - PHRASE_LOUDNESS)


def _clip_seeds(seed: int, k: int):
    """Independent (style, audio, motion) generators of clip k: the same whatever the jobs."""
    return [np.random.default_rng(s) for s in np.random.SeedSequence([seed, k]).spawn(3)]


def _speech_waves(job: dict, n: int) -> tuple[list[np.ndarray], dict]:
    """The task's clips cut from one espeak-ng or TTS stream, each with CONTEXT_SAMPLES of
    the stream either side (with_context), and what spoke them."""
    rng = np.random.default_rng(np.random.SeedSequence([job["seed"], job["task"], 1]))
    length = n * CLIP_SAMPLES + 2 * CONTEXT_SAMPLES
    if job["audio"] == "espeak":
        stream, info = espeak_stream(length, rng, job["languages"])
    else:
        stream, info = speech_stream(length, rng, job["languages"])
        info = {**info, "voice": f"{info['engine']}:{info['voice']}"}
    span = CLIP_SAMPLES + 2 * CONTEXT_SAMPLES
    return [stream[i * CLIP_SAMPLES:i * CLIP_SAMPLES + span] for i in range(n)], info


def with_context(wave: np.ndarray, before=None, after=None) -> np.ndarray:
    """A clip's audio with CONTEXT_SAMPLES before and after it: the given talk around it,
    else the clip's own ends mirrored (a room tone or a clip with no talk around it)."""
    c = CONTEXT_SAMPLES
    before = wave[c:0:-1] if before is None else before
    after = wave[-2:-c - 2:-1] if after is None else after
    return np.concatenate([before[-c:], wave, after[:c]]).astype(np.float32)


def clip_of(span: np.ndarray) -> np.ndarray:
    """The clip in the middle of a with_context span."""
    return span[CONTEXT_SAMPLES:CONTEXT_SAMPLES + CLIP_SAMPLES]


def simulate_in_context(span: np.ndarray, style: dict, rng, preset, feats=None) -> np.ndarray:
    """The speaker's pose (CLIP_FRAMES, 3, 137) over the clip in the middle of `span`, its
    motion simulated over the whole span (feats: the span's prosody, when the caller has it)
    so that the clip starts and ends mid-talk."""
    pose = simulate_clip(span, style, rng, CLIP_FRAMES + 2 * CONTEXT_FRAMES, preset,
                         feats)["pose"]
    return pose[CONTEXT_FRAMES:CONTEXT_FRAMES + CLIP_FRAMES]


def _quiet_clip(job: dict, k: int) -> tuple[np.ndarray, str] | None:
    """Room tone for clip k if it is one of the quiet clips (a share job["quiet"]), else None.
    Its own random stream: the other clips are the same bytes with or without quiet ones."""
    rng = np.random.default_rng(np.random.SeedSequence([job["seed"], k, 3]))
    if not rng.random() < job.get("quiet", 0.0):
        return None
    return room_tone(CLIP_SAMPLES, rng, ROOM_TONE_TOP_DB)


def _long_pause(job: dict, k: int, wave: np.ndarray) -> tuple[np.ndarray, str]:
    """Speaking clip k with a pause of PAUSE_SECONDS cut into its speech if it is one of the
    share job["pauses"] (the speaker stops talking mid-clip, as real talk does for seconds,
    and rests there), and what was done. Its own random stream, like the quiet clips'."""
    rng = np.random.default_rng(np.random.SeedSequence([job["seed"], k, 4]))
    if not rng.random() < job.get("pauses", 0.0):
        return wave, ""
    n = int(rng.uniform(*PAUSE_SECONDS) * SAMPLE_RATE)
    start = int(rng.uniform(PAUSE_EDGE * SAMPLE_RATE, len(wave) - n - PAUSE_EDGE * SAMPLE_RATE))
    wave = wave.copy()
    wave[start:start + n] = 0.0  # the clean speech: the heard audio gets its room later
    return wave, f"pause {start / SAMPLE_RATE:.2f}-{(start + n) / SAMPLE_RATE:.2f} s"


def _heard(job: dict, k: int, wave: np.ndarray) -> tuple[np.ndarray, str]:
    """Clip k as the model hears it (augmented, as if recorded, when asked) and what was done."""
    if not job.get("augment"):
        return wave, ""
    rng = np.random.default_rng(np.random.SeedSequence([job["seed"], k, 2]))  # not jobs-bound
    heard, info = augment(wave, rng)
    return heard, describe(info)


def _make_task(job: dict) -> list[dict]:
    """Make and write the clips of one task; returns their CSV and style rows."""
    ks, seed, out = job["clips"], job["seed"], Path(job["speaker_dir"])
    voice = {"language": job["audio"], "voice": ""}  # what speaks in these clips
    if job["audio"] in ("espeak", "tts"):
        waves, voice = _speech_waves(job, len(ks))
    elif job["audio"] == "folder":
        waves = job["waves"]
    else:
        waves = [None] * len(ks)
    rows = []
    for i, (k, span) in enumerate(zip(ks, waves)):  # spans: each clip with its context
        if job["audio"] == "folder":
            voice = {"language": "folder", "voice": job["sources"][i]}
        r_style, r_audio, r_motion = _clip_seeds(seed, k)
        style = sample_style(r_style)
        quiet, spoke = _quiet_clip(job, k), voice
        if quiet is not None:  # nobody speaks: the speaker rests, lips shut, as recorded
            wave, what = quiet
            span, paused = with_context(wave), ""
            spoke = {"language": "none", "voice": what}
        else:
            if span is None:
                span = babble(CLIP_SAMPLES + 2 * CONTEXT_SAMPLES, r_audio)
            wave, paused = _long_pause(job, k, clip_of(span))
            span = with_context(wave, span[:CONTEXT_SAMPLES], span[-CONTEXT_SAMPLES:])
        pose = simulate_in_context(span, style, r_motion, job["like"])
        name = f"{job['speaker']}-{k:06d}"
        pose_fn = f"clips/{name}.npz"
        # the motion follows the clean speech; room tone is heard as it is
        heard, augmented = _heard(job, k, wave) if quiet is None else (wave, "")
        sdt.write_clip(out / pose_fn, pose, heard)
        rows.append({
            "dataset": SPLIT_OF_DIGIT[k % 10], "start": 0, "end": CLIP_FRAMES,
            "interval_id": name, "pose_fn": pose_fn, "audio_fn": pose_fn, "video_fn": "",
            "speaker": job["speaker"], "index": k, "language": spoke["language"],
            "voice": spoke["voice"], **({"augment": augmented} if job.get("augment") else {}),
            **({"pause": paused} if job.get("pauses") else {}),
            **{c: f"{style[c]:.6g}" for c in STYLE_COLUMNS},
        })
    return rows


def folder_waves(folder, clips: int) -> tuple[list[np.ndarray], list[str]]:
    """Cut the speech files of a folder (sorted by name) into consecutive 64-frame clips;
    returns the clips, each with its file's audio around it (with_context), and the file
    (relative to the folder) each came from."""
    folder = Path(folder)
    files = sorted(p for p in folder.rglob("*") if p.suffix.lower() in AUDIO_SUFFIXES)
    if not files:
        raise ValueError(f"{folder}: no audio files ({', '.join(AUDIO_SUFFIXES)}) in the folder")
    waves, sources = [], []
    c = CONTEXT_SAMPLES
    for path in files:
        wave = load_audio(path)
        for start in range(0, wave.size - CLIP_SAMPLES + 1, CLIP_SAMPLES):
            end = start + CLIP_SAMPLES
            piece = wave[start:end]
            if (analyse(piece, CLIP_FRAMES)["loudness"] > 0.2).mean() >= MIN_SPEECH:
                waves.append(with_context(piece, wave[start - c:start] if start >= c else None,
                                          wave[end:end + c] if end + c <= wave.size else None))
                sources.append(path.relative_to(folder).as_posix())
            if len(waves) == clips:
                return waves, sources
    if not waves:
        raise ValueError(f"{folder}: no file holds a 4.3 s stretch of speech to cut a clip from")
    return waves, sources


def make_synthetic(out_dir, clips: int, seed: int = 0, speaker: str = "synth",
                   audio: str = "babble", languages=("en", "cmn"), jobs: int | None = None,
                   overwrite: bool = False, progress: bool = False,
                   augment: bool = False, like: str = GENERIC, quiet: float = 0.0,
                   pauses: float = 0.0) -> dict:
    """Generate `clips` synthetic clips into `<out_dir>/<speaker>/`; returns a summary dict.

    audio: 'babble' (numpy formant speech), 'espeak' (espeak-ng, `languages` of 'en'/'cmn'),
    'tts' (every installed engine of data/tts.py: espeak-ng, flite, festival), or a folder of
    the user's speech files cut into clips. augment: the clips are heard as if recorded
    (data/augment.py: reverb, noise, telephone, gain) while the motion follows the clean
    audio. like: the speaker preset (data/speakers.py) whose posture and motion statistics the
    speaker is fitted to. quiet: the share of clips that hold room tone, nobody speaking (the
    speaker rests with its lips shut), so a model learns what silence looks like. pauses: the
    share of speaking clips with a pause of 1.5-3 s cut into the speech (PAUSE_SECONDS), so a
    model learns to rest, lips shut, in the middle of talk too. Clip k
    depends only on (seed, k) (and, for espeak and tts, on its task of
    CLIPS_PER_TASK clips), so the bytes do not depend on jobs.
    """
    if clips < 1:
        raise ValueError(f"--clips must be at least 1, got {clips}")
    if not 0.0 <= quiet <= 1.0:
        raise ValueError(f"--quiet-clips must be a share from 0 to 1, got {quiet}")
    if not 0.0 <= pauses <= 1.0:
        raise ValueError(f"--long-pauses must be a share from 0 to 1, got {pauses}")
    get_preset(like)  # an unknown name fails here, before any work
    if not speaker or any(c in speaker for c in "/\\") or speaker.startswith("."):
        raise ValueError(f"speaker name {speaker!r} must be a plain folder name")
    speaker_dir = Path(out_dir) / speaker
    languages = tuple(languages)
    waves = None
    if audio == "espeak":
        bad = [lang for lang in languages if lang not in LANGUAGES]
        if bad or not languages:
            raise ValueError(f"unknown espeak language(s) {bad}: use {', '.join(LANGUAGES)}")
        if not available():
            raise ValueError("espeak-ng is not installed (apt install espeak-ng); "
                             "use --audio babble or --audio FOLDER instead")
    elif audio == "tts":
        choices(languages)  # a clear error before any work when no engine can speak
    elif audio != "babble":
        if not Path(audio).is_dir():
            raise ValueError(f"--audio {audio}: not babble, espeak, tts or an existing folder")
        waves, sources = folder_waves(audio, clips)
        clips = len(waves)
    sdt.check_target(speaker_dir, overwrite)
    tasks = []
    for t, start in enumerate(range(0, clips, CLIPS_PER_TASK)):
        ks = list(range(start, min(start + CLIPS_PER_TASK, clips)))
        tasks.append({"task": t, "clips": ks, "seed": seed, "speaker": speaker,
                      "speaker_dir": str(speaker_dir), "languages": languages,
                      "augment": augment, "like": like, "quiet": quiet, "pauses": pauses,
                      "audio": "folder" if waves is not None else audio,
                      "waves": [waves[k] for k in ks] if waves is not None else None,
                      "sources": [sources[k] for k in ks] if waves is not None else None})
    rows = _run(tasks, jobs, progress)
    info = {"generator": "gesturegen synthetic speaker", "seed": seed, "clips": clips,
            "audio": audio if waves is None else "folder", "languages": list(languages),
            "augment": augment, "like": like, "quiet_clips": quiet, "long_pauses": pauses}
    return finish_dataset(speaker_dir, rows, info)


def _run(tasks: list[dict], jobs: int | None, progress: bool) -> list[dict]:
    from tqdm import tqdm  # lazily: only a shown progress bar needs it

    jobs = max(1, min(jobs or os.cpu_count() or 1, len(tasks)))
    bar = tqdm(total=sum(len(t["clips"]) for t in tasks), unit="clip", disable=not progress,
               desc="synthesizing")
    rows = []
    if jobs == 1:
        for task in tasks:
            rows += _make_task(task)
            bar.update(len(task["clips"]))
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            for task, result in zip(tasks, pool.map(_make_task, tasks)):
                rows += result
                bar.update(len(task["clips"]))
    bar.close()
    return rows


def finish_dataset(speaker_dir: Path, rows: list[dict], info: dict, styles: bool = True) -> dict:
    """Write processed_137.csv (+ styles.csv), dataset.json and stats.json; a summary."""
    extra = [c for c in ("language", "voice", "augment", "pause") if rows and c in rows[0]]
    sdt.write_rows(speaker_dir, rows, sdt.CSV_COLUMNS + extra)
    if styles:
        sdt.write_rows(speaker_dir, rows, ["index", "pose_fn", "dataset"] + STYLE_COLUMNS,
                       STYLES_NAME)

    with atomic_path(speaker_dir / INFO_NAME) as tmp, open(tmp, "w", encoding="utf-8") as f:
        json.dump(info, f, indent=1)
        f.write("\n")
    stats_path = write_stats(speaker_dir, stats_with_report(speaker_dir))
    counts = {s: sum(r["dataset"] == s for r in rows) for s in sdt.SPLITS}
    return {"speaker_dir": str(speaker_dir), "clips": len(rows), "splits": counts,
            "stats": stats_path}
