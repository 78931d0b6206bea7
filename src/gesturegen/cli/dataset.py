"""`gesturegen dataset synth|stats|merge|import|show`: make, measure, import and view training data."""

from __future__ import annotations

import time

import click

from gesturegen.cli.options import verbosity


def _quiet(ctx) -> bool:
    return bool((ctx.find_root().obj or {}).get("quiet"))


def _say(ctx, message: str) -> None:
    if not _quiet(ctx):
        click.echo(message, err=True)


@click.group()
def dataset():
    """Training data in the SDT layout (processed_137.csv + 64-frame clip NPZs)."""


@dataset.command()
@click.option("-o", "--output", "--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Dataset root; the speaker folder is made inside it.")
@click.option("--clips", type=click.IntRange(min=1), default=1000, show_default=True,
              help="Number of 64-frame clips (4.27 s each).")
@click.option("--seed", type=int, default=0, show_default=True, help="Same seed, same bytes.")
@click.option("--speaker", default="synth", show_default=True, help="Speaker folder name.")
@click.option("--audio", default="babble", show_default=True,
              help="babble (numpy formant speech), espeak (espeak-ng), tts (espeak-ng, flite "
                   "and festival, those installed), or a folder of speech files to cut into clips.")
@click.option("--languages", default="en,cmn", show_default=True,
              help="espeak languages, comma separated: en, cmn (Mandarin pinyin).")
@click.option("-j", "--jobs", type=click.IntRange(min=1), default=None,
              help="Worker processes (default: all cores). Output does not depend on it.")
@click.option("--overwrite", is_flag=True, help="Write into a speaker folder that has files.")
@click.option("--augment/--no-augment", default=False, show_default=True,
              help="Make the audio sound recorded (reverb, noise, telephone band, gain); the "
                   "motion still follows the clean speech.")
@click.option("--like", default="synth", show_default=True,
              help="Speaker preset: posture, proportions and motion fitted to a real speaker "
                   "of the paper's statistics (oliver, conan, jon, ...; see `gesturegen dataset "
                   "presets`), or synth, the mean of them.")
@click.option("--quiet-clips", "quiet_share", type=click.FloatRange(0, 1), default=0.0,
              show_default=True,
              help="Share of clips that hold only room tone (too faint to be speech) or "
                   "digital silence; the speaker rests in them with its lips shut, which "
                   "teaches a model silence.")
@click.option("--long-pauses", "pause_share", type=click.FloatRange(0, 1), default=0.0,
              show_default=True,
              help="Share of speaking clips with a pause of 1.5-3 s cut into the speech; the "
                   "speaker rests in it, lips shut, as in the pauses of real talk.")
@verbosity
@click.pass_context
def synth(ctx, out_dir, clips, seed, speaker, audio, languages, jobs, overwrite, augment, like,
          quiet_share, pause_share):
    """Generate a synthetic speaker: audio-driven gestures with hidden per-clip styles."""
    # lazily, as every command: --help stays fast
    from gesturegen.data.generate import make_synthetic

    langs = tuple(x.strip() for x in languages.split(",") if x.strip())
    t0 = time.perf_counter()
    summary = make_synthetic(out_dir, clips, seed=seed, speaker=speaker, audio=audio,
                             languages=langs, jobs=jobs, overwrite=overwrite,
                             progress=not _quiet(ctx), augment=augment, like=like,
                             quiet=quiet_share, pauses=pause_share)
    split = ", ".join(f"{k} {v}" for k, v in summary["splits"].items())
    short = (f"; the audio folder holds speech for only {summary['clips']} of the "
             f"{clips} clips asked for" if summary["clips"] < clips else "")
    _say(ctx, f"wrote {summary['clips']} clips ({split}) to {summary['speaker_dir']} "
              f"in {time.perf_counter() - t0:.1f} s{short}")


@dataset.command()
@verbosity
def presets():
    """List the speaker presets `dataset synth --like` takes, with their shoulder widths."""
    # lazily, as every command: --help stays fast
    from gesturegen.data.speakers import get_preset, preset_names

    for name in preset_names():
        click.echo(f"{name:10s} shoulder width {get_preset(name)['shoulder_px']:.0f} px")


@dataset.command()
@click.argument("speaker_dir", type=click.Path())
@verbosity
@click.pass_context
def stats(ctx, speaker_dir):
    """Compute the speaker statistics (mean/std, scale factor) into SPEAKER_DIR/stats.json,
    with the motion-realism measures of its clips beside the paper's Oliver model's (and its
    posture against the real speaker a `--like` set was made like)."""
    # lazily, as every command: --help stays fast
    from gesturegen.data.report import format_report, stats_with_report
    from gesturegen.data.stats import write_stats

    result = stats_with_report(speaker_dir)
    report = result["report"]
    path = write_stats(speaker_dir, result)
    _say(ctx, f"{path}: {result['num_clips']} training clips, shoulder width "
              f"{result['shoulder_width']:.1f} px, scale factor {result['scale_factor']:.4f}")
    click.echo(format_report(report))


@dataset.command()
@click.argument("sources", nargs=-1, required=True, type=click.Path(file_okay=False))
@click.option("-o", "--output", "--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Dataset root; the merged speaker folder is made inside it.")
@click.option("--speaker", required=True, help="Merged speaker folder name.")
@click.option("--stats-from", type=click.Path(file_okay=False), default=None,
              help="Keep this source's stats.json (the normalisation of a model fine-tuned "
                   "on the merged folder) instead of computing it over the merged clips.")
@click.option("--overwrite", is_flag=True, help="Write into a speaker folder that has files.")
@verbosity
@click.pass_context
def merge(ctx, sources, out_dir, speaker, stats_from, overwrite):
    """Train on several speaker folders as one (say, synthetic clips with TTS audio and
    with recorded speech): one CSV lists every source's clips where they are, in their
    splits. Nothing is copied, so keep the sources where they are."""
    # lazily, as every command: --help stays fast
    from pathlib import Path

    from gesturegen.data.merge import merge_speakers

    summary = merge_speakers(Path(out_dir) / speaker, sources, speaker=speaker,
                             stats_from=stats_from, overwrite=overwrite)
    for c in summary["sources"]:
        _say(ctx, f"  {c['source']}: " + ", ".join(f"{k} {c[k]}" for k in ("train", "dev", "test")))
    _say(ctx, f"wrote {summary['clips']} clips to {summary['out']} (stats: {summary['stats']})")


@dataset.command(name="import")
@click.option("--keypoints", type=click.Path(),
              help="OpenPose output folder (one *_keypoints.json per frame).")
@click.option("--audio", "audio_path", type=click.Path(),
              help="The recording's audio: a sound file or the video itself.")
@click.option("--video", "videos", multiple=True, type=click.Path(dir_okay=False),
              help="A plain video of the speaker, tracked here with MediaPipe (needs "
                   "mediapipe, see the README); repeat for more videos. Replaces "
                   "--keypoints and --audio.")
@click.option("-o", "--output", "--out", "out_dir", required=True, type=click.Path(file_okay=False),
              help="Dataset root; the speaker folder is made inside it.")
@click.option("--speaker", required=True, help="Speaker folder name.")
@click.option("--fps", type=click.FloatRange(min=1.0, max=240.0), default=None,
              help="Frame rate of the keypoints (default: the video's, else inferred).")
@click.option("--overwrite", is_flag=True, help="Write into a speaker folder that has files.")
@verbosity
@click.pass_context
def import_(ctx, keypoints, audio_path, videos, out_dir, speaker, fps, overwrite):
    """Build a dataset from an OpenPose recording plus its audio, or from plain videos."""
    if videos:
        if keypoints or audio_path or fps:
            raise click.UsageError("--video takes no --keypoints, --audio or --fps: the pose "
                                   "and the sound both come from the video")
        return _import_videos(ctx, videos, out_dir, speaker, overwrite)
    if not (keypoints and audio_path):
        raise click.UsageError("pass --keypoints and --audio, or --video")
    # lazily, as every command: --help stays fast
    from gesturegen.data.openpose_import import import_recording

    summary = import_recording(keypoints, audio_path, out_dir, speaker, fps=fps,
                               overwrite=overwrite)
    split = ", ".join(f"{k} {v}" for k, v in summary["splits"].items())
    _say(ctx, f"wrote {summary['clips']} clips ({split}) to {summary['speaker_dir']}; "
              f"dropped {summary['dropped_frames']} of {summary['frames']} frames as outliers")


def _found(c: dict) -> str:
    return (f"body {100 * c['body']:.0f}%, face {100 * c['face']:.0f}%, both hands "
            f"{100 * c['both_hands']:.0f}% (left {100 * c['left_hand']:.0f}%, right "
            f"{100 * c['right_hand']:.0f}%)")


def _import_videos(ctx, videos, out_dir, speaker, overwrite):
    # lazily, as every command: --help stays fast
    from gesturegen.data.video_import import import_videos

    summary = import_videos(videos, out_dir, speaker, overwrite=overwrite,
                            progress=not _quiet(ctx))
    for v in summary["videos"]:
        _say(ctx, f"{v['video']}: {v['frames']} frames, found: {_found(v['coverage'])}")
    for reason in summary["skipped"]:
        click.echo(f"warning: skipped {reason}", err=True)  # shown even with -q
    split = ", ".join(f"{k} {v}" for k, v in summary["splits"].items())
    _say(ctx, f"wrote {summary['clips']} clips ({split}) to {summary['speaker_dir']}; "
              f"dropped {summary['dropped_frames']} of {summary['frames']} frames (a point "
              f"missing or a tracking jump); found in all: {_found(summary['coverage'])}")


@dataset.command()
@click.argument("speaker_dir", type=click.Path())
@click.option("--clip", "clip", type=click.IntRange(min=0), default=0, show_default=True,
              help="Row of processed_137.csv (0-based).")
@click.option("--clips", "count", type=click.IntRange(min=1, max=64), default=6,
              show_default=True, help="Clips on a contact sheet (.png), one row each.")
@click.option("-o", "--output", "--out", "out_path", required=True, type=click.Path(dir_okay=False),
              help="MP4 of the clip with its audio, or a PNG contact sheet of several.")
@verbosity
@click.pass_context
def show(ctx, speaker_dir, clip, count, out_path):
    """Render one clip with its audio (.mp4), or a contact sheet of clips (.png)."""
    # lazily, as every command: --help stays fast
    from gesturegen.data.sdt import render_clip, sheet_clips

    if out_path.lower().endswith(".png"):
        rows = sheet_clips(speaker_dir, clip, count, out_path)
        _say(ctx, f"wrote {out_path} ({len(rows)} clips from row {clip}, every 4th frame)")
        return
    info = render_clip(speaker_dir, clip, out_path)
    _say(ctx, f"wrote {out_path} ({info['pose_fn']}, split {info['dataset']})")
