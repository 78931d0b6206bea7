"""The `gesturegen` command: a thin click front end over the library, with one error policy."""

from __future__ import annotations

import importlib
import sys
import traceback

import click

from gesturegen import __version__

# Subcommands load on first use, so `gesturegen synth` never pays for training imports.
COMMANDS = {
    "synth": "gesturegen.cli.synth:synth",
    "batch": "gesturegen.cli.batch:batch",
    "render": "gesturegen.cli.render:render",
    "analyze": "gesturegen.cli.analyze:analyze",
    "pose": "gesturegen.cli.pose:pose",
    "info": "gesturegen.cli.info:info",
    "dataset": "gesturegen.cli.dataset:dataset",
    "train": "gesturegen.cli.train:train",
    "evaluate": "gesturegen.cli.evaluate:evaluate",
    "templates": "gesturegen.cli.evaluate:templates",
    "export": "gesturegen.cli.export:export",
    "import-sdt": "gesturegen.cli.export:import_sdt",
}

# What a user can cause: bad files, bad values, a failing tool. Anything else is our bug.
USER_ERRORS = (ValueError, RuntimeError, OSError)


class LazyGroup(click.Group):
    """A group whose commands are imported by dotted path when they are first needed."""

    def list_commands(self, ctx):
        return sorted(COMMANDS)

    def get_command(self, ctx, name):
        target = COMMANDS.get(name)
        if target is None:
            return None
        module_name, attr = target.split(":")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            if e.name and e.name.startswith("gesturegen"):
                return None  # a command whose module this installation lacks
            raise
        return getattr(module, attr)

    def invoke(self, ctx):
        try:
            return super().invoke(ctx)
        except (click.exceptions.Exit, click.ClickException, click.Abort):
            raise
        except USER_ERRORS as e:
            if (ctx.obj or {}).get("verbose"):
                traceback.print_exc()
            message = " ".join(str(e).split()) or type(e).__name__  # always one line
            click.echo(f"error: {message}", err=True)
            ctx.exit(1)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="gesturegen")
@click.option("-v", "--verbose", is_flag=True, help="More logging; tracebacks on errors.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bars or informational output.")
@click.pass_context
def main(ctx, verbose, quiet):
    """Speech audio in, 2D co-speech gesture keypoints out (OpenPose 137, 15 fps)."""
    ctx.obj = {"verbose": verbose, "quiet": quiet}


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main(prog_name="gesturegen"))
