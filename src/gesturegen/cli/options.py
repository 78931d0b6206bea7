"""Option parsers shared by several commands."""

from __future__ import annotations

import re

import click

SIZE_PATTERN = re.compile(r"^(\d+)[xX](\d+)$")  # WIDTHxHEIGHT in pixels


def parse_size(ctx, param, value):
    """click callback for --size WxH: even sides (yuv420p needs them) of at least 16 px."""
    if value is None:
        return None
    match = SIZE_PATTERN.match(value.strip())
    if not match:
        raise click.BadParameter(f"expected WIDTHxHEIGHT such as 1280x720, got {value!r}")
    w, h = int(match[1]), int(match[2])
    from gesturegen.config import MAX_CANVAS  # only when --size is given: keeps --help light

    if w < 16 or h < 16 or w % 2 or h % 2 or w > MAX_CANVAS or h > MAX_CANVAS:
        raise click.BadParameter(f"width and height must be even, at least 16 and at most "
                                 f"{MAX_CANVAS}, got {value!r}")
    return w, h
