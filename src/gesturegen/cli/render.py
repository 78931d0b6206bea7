"""`gesturegen render`: keypoints (JSON, NPZ or OpenPose folder) to an MP4 with audio."""

from __future__ import annotations

from pathlib import Path

import click

from gesturegen.cli.options import parse_size


def _canvas(meta: dict) -> tuple[int, int]:
    canvas = meta.get("canvas") or {}
    return int(canvas.get("width", 1280)), int(canvas.get("height", 720))


def _even(size: tuple[int, int]) -> tuple[int, int]:
    return size[0] // 2 * 2, size[1] // 2 * 2  # H.264 yuv420p needs even sides


@click.command()
@click.argument("keypoints", type=click.Path(path_type=Path))
@click.option("-o", "--output", "output", required=True, type=click.Path(path_type=Path),
              help="MP4 file to write.")
@click.option("--audio", type=click.Path(dir_okay=False, path_type=Path),
              help="Soundtrack (any format libsndfile reads); trimmed or padded to the video.")
@click.option("--background", type=click.Path(dir_okay=False, path_type=Path),
              help="Image or video to draw on (resized; a video loops).")
@click.option("--size", callback=parse_size, metavar="WxH",
              help="Video size [default: the keypoints' canvas, else 1280x720].")
@click.option("--fps", type=click.FloatRange(min=0, min_open=True),
              help="Frame rate [default: the keypoints' fps, else 15].")
@click.option("--strip", type=click.Path(path_type=Path),
              help="Also write a contact sheet PNG of every 8th frame.")
@click.pass_context
def render(ctx, keypoints, output, audio, background, size, fps, strip):
    """Draw KEYPOINTS as an OpenPose-style skeleton video (H.264 + AAC MP4)."""
    from gesturegen import render as rnd
    from gesturegen.audio import load_audio
    from gesturegen.writers import read_keypoints

    if output.suffix.lower() != ".mp4":
        raise click.BadParameter(f"the output must end in .mp4, got {output.name}",
                                 param_hint="-o/--output")
    kp, meta = read_keypoints(keypoints)
    canvas = _canvas(meta)
    fps = fps or float(meta.get("fps") or 15.0)
    wave = load_audio(audio) if audio is not None else None
    quiet = (ctx.obj or {}).get("quiet", False)
    rnd.render_video(kp, output, fps=fps, audio=wave, size=size or _even(canvas),
                     background=background, progress=not quiet, canvas=canvas)
    if strip is not None:
        rnd.contact_sheet(kp, strip)
    if not quiet:
        click.echo(f"wrote {output} ({len(kp)} frames, {len(kp) / fps:.2f} s)", err=True)

