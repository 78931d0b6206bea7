"""`gesturegen render`: keypoints (JSON, NPZ or OpenPose folder) to an MP4 with audio."""

from __future__ import annotations

import os
from pathlib import Path

import click

from gesturegen.cli.options import (is_quiet, parse_canvas, parse_size, show_progress,
                                 verbosity)


def _canvas(meta: dict, kp, given, source: Path, quiet: bool) -> tuple[int, int]:
    """--canvas, else the file's own canvas, else a guess from the points (with a warning)."""
    from gesturegen.render import guess_canvas  # lazily, as every command: --help stays fast

    if given is not None:
        return given
    canvas = meta.get("canvas") or {}
    if "width" in canvas and "height" in canvas:
        return int(canvas["width"]), int(canvas["height"])
    guess = guess_canvas(kp)
    if not quiet:
        click.echo(f"warning: {source} does not say its canvas size; guessed {guess[0]}x"
                   f"{guess[1]} from the points' extent (set it with --canvas WxH)", err=True)
    return guess


def _even(size: tuple[int, int]) -> tuple[int, int]:
    return size[0] // 2 * 2, size[1] // 2 * 2  # H.264 yuv420p needs even sides


def _check_output(output: Path, *inputs) -> None:
    if output.suffix.lower() != ".mp4":
        raise click.BadParameter(f"the output must end in .mp4, got {output.name}",
                                 param_hint="-o/--output")
    for path in inputs:
        if path is not None and output.exists() and path.exists() and os.path.samefile(
                path, output):
            raise click.BadParameter(f"{output} is an input ({path}); choose another output",
                                     param_hint="-o/--output")


@click.command()
@click.argument("keypoints", type=click.Path(path_type=Path))
@click.option("-o", "--output", "output", required=True, type=click.Path(path_type=Path),
              help="MP4 file to write (replaced if it exists; never an input).")
@click.option("--audio", type=click.Path(dir_okay=False, path_type=Path),
              help="Soundtrack (any audio or video ffmpeg decodes); trimmed or padded to the "
                   "video.")
@click.option("--background", type=click.Path(dir_okay=False, path_type=Path),
              help="Image or video to draw on (resized; a video loops).")
@click.option("--canvas", callback=parse_canvas, metavar="WxH",
              help="Pixel space of the keypoints [default: the file's canvas; for files "
                   "without one (OpenPose folders), guessed from the points' extent].")
@click.option("--size", callback=parse_size, metavar="WxH",
              help="Video size; the canvas is scaled to fit [default: the canvas].")
@click.option("--fps", type=click.FloatRange(min=0, min_open=True),
              help="Frame rate [default: the keypoints' fps, else 15].")
@click.option("--strip", type=click.Path(path_type=Path),
              help="Also write a contact sheet PNG of every 8th frame.")
@verbosity
@click.pass_context
def render(ctx, keypoints, output, audio, background, canvas, size, fps, strip):
    """Draw KEYPOINTS as an OpenPose-style skeleton video (H.264 + AAC MP4)."""
    from gesturegen import render as rnd  # lazily, as every command: --help stays fast
    from gesturegen.audio import load_audio
    from gesturegen.writers import read_keypoints

    _check_output(output, keypoints, audio, background)
    quiet = is_quiet(ctx)
    kp, meta = read_keypoints(keypoints)
    canvas = _canvas(meta, kp, canvas, keypoints, quiet)
    fps = fps or float(meta.get("fps") or 15.0)
    wave = load_audio(audio) if audio is not None else None
    existed = output.exists()
    rnd.render_video(kp, output, fps=fps, audio=wave, size=size or _even(canvas),
                     background=background, progress=show_progress(ctx), canvas=canvas)
    if strip is not None:
        rnd.contact_sheet(kp, strip)
    if not quiet:
        verb = "replaced" if existed else "wrote"
        click.echo(f"{verb} {output} ({len(kp)} frames, {len(kp) / fps:.2f} s)", err=True)
