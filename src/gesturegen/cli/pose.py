"""`gesturegen pose`: a video to OpenPose 137 keypoints with MediaPipe Holistic (CPU, offline)."""

from __future__ import annotations

from pathlib import Path

import click

from gesturegen.cli.options import verbosity


def partial_path(out: Path) -> Path:
    """The checkpoint of an unfinished track: a hidden file beside the output."""
    return out.with_name(f".{out.name}.pose-partial.npz")


@click.command()
@click.argument("video", type=click.Path(dir_okay=False, path_type=Path))
@click.option("-o", "--output", "output", required=True, type=click.Path(path_type=Path),
              help="track.json, track.npz, or a folder (OpenPose per-frame JSON).")
@click.option("--fps", type=click.FloatRange(min=1.0, max=120.0), default=15.0,
              show_default=True, help="Frame rate of the track (the models use 15).")
@click.option("--restart", is_flag=True, help="Ignore a checkpoint left by a stopped run.")
@verbosity
@click.pass_context
def pose(ctx, video, output, fps, restart):
    """Track the person in VIDEO and write their 137 keypoints at the video's own size.

    Needs mediapipe 0.10.21 (see the README's optional step). A long video is checkpointed
    every 20 s of footage; running the same command again resumes where it stopped.
    """
    from gesturegen.data.video_pose import coverage  # lazily, as every command: --help stays fast
    from gesturegen.data.video_track import track_video
    from gesturegen.writers import output_format, write_keypoints

    fmt = output_format(output)  # a bad extension fails before minutes of tracking
    opts = ctx.find_root().obj or {}
    quiet = opts.get("quiet", False)
    partial = partial_path(output)
    if restart and partial.exists():
        partial.unlink()
    kp, meta = track_video(video, fps=fps, partial=partial, progress=not quiet,
                           verbose=opts.get("verbose", False))
    write_keypoints(output, kp, meta)
    if not quiet:
        c = coverage(kp)
        size = meta["canvas"]
        click.echo(f"wrote {output} ({fmt}, {len(kp)} frames at {fps:g} fps, "
                   f"{size['width']}x{size['height']}); found in {100 * c['body']:.0f}% of "
                   f"frames the body, {100 * c['face']:.0f}% the face, "
                   f"{100 * c['both_hands']:.0f}% both hands", err=True)
