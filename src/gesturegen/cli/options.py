"""Option parsers shared by several commands."""

from __future__ import annotations

import re
import sys

import click

SIZE_PATTERN = re.compile(r"^(\d+)[xX](\d+)$")  # WIDTHxHEIGHT in pixels
# --format choices in the order --help lists them (gesturegen.formats.FORMAT_SUFFIX holds
# their suffixes; a test keeps the two the same set). Literal here: --help imports no numpy.
FORMATS = ("json", "openpose", "npz", "mp4")


def _parse_wh(value: str) -> tuple[int, int]:
    match = SIZE_PATTERN.match(value.strip())
    if not match:
        raise click.BadParameter(f"expected WIDTHxHEIGHT such as 1280x720, got {value!r}")
    return int(match[1]), int(match[2])


def parse_size(ctx, param, value):
    """click callback for --size WxH: even sides (yuv420p needs them) of at least 16 px."""
    if value is None:
        return None
    w, h = _parse_wh(value)
    from gesturegen.config import MAX_CANVAS  # only when --size is given: keeps --help light

    if w < 16 or h < 16 or w % 2 or h % 2 or w > MAX_CANVAS or h > MAX_CANVAS:
        raise click.BadParameter(f"width and height must be even, at least 16 and at most "
                                 f"{MAX_CANVAS}, got {value!r}")
    return w, h


def parse_canvas(ctx, param, value):
    """click callback for --canvas WxH: the pixel space keypoints are in (any positive size)."""
    if value is None:
        return None
    w, h = _parse_wh(value)
    if w < 1 or h < 1:
        raise click.BadParameter(f"width and height must be positive, got {value!r}")
    return w, h


def _set_flag(ctx, param, value):
    if value:
        ctx.ensure_object(dict)[param.name] = True
    return value


def verbosity(command):
    """-q/--quiet and -v/--verbose on a subcommand too (`gesturegen synth a.wav -q`)."""
    command = click.option("-v", "--verbose", is_flag=True, expose_value=False,
                           callback=_set_flag, help="More logging; tracebacks on errors.")(command)
    return click.option("-q", "--quiet", is_flag=True, expose_value=False, callback=_set_flag,
                        help="No progress bars or informational output.")(command)


def is_quiet(ctx) -> bool:
    return bool((ctx.obj or {}).get("quiet"))


def show_progress(ctx) -> bool:
    """Bars only for a person watching: not with -q, and not when stderr is a file or pipe."""
    return not is_quiet(ctx) and sys.stderr.isatty()
