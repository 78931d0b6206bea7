"""The CLI frame: version, help, error policy, and inference without torch."""

import subprocess
import sys

import click
import pytest
from click.testing import CliRunner

import gesturegen
from gesturegen import cli


def test_version_and_help():
    runner = CliRunner()
    result = runner.invoke(cli.main, ["--version"])
    assert result.exit_code == 0 and gesturegen.__version__ in result.output
    result = runner.invoke(cli.main, ["--help"])
    assert result.exit_code == 0 and "gesture" in result.output


def test_unknown_command_is_a_usage_error():
    result = CliRunner().invoke(cli.main, ["no-such-command"])
    assert result.exit_code == 2


@pytest.fixture
def failing_command(monkeypatch):
    @click.command()
    @click.argument("kind")
    def boom(kind):
        if kind == "value":
            raise ValueError("speech.wav: not an audio file\n(second line)")
        if kind == "usage":
            raise click.BadParameter("bad value")
        raise KeyError("a bug")

    import types

    module = types.ModuleType("gesturegen_test_boom")
    module.boom = boom
    monkeypatch.setitem(sys.modules, "gesturegen_test_boom", module)
    monkeypatch.setitem(cli.COMMANDS, "boom", "gesturegen_test_boom:boom")


def test_user_error_is_one_line_and_exit_1(failing_command):
    result = CliRunner().invoke(cli.main, ["boom", "value"])
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert lines == ["error: speech.wav: not an audio file (second line)"]
    assert "Traceback" not in result.output


def test_verbose_shows_traceback(failing_command):
    result = CliRunner().invoke(cli.main, ["-v", "boom", "value"])
    assert result.exit_code == 1 and "Traceback" in result.stderr


def test_usage_error_exits_2(failing_command):
    assert CliRunner().invoke(cli.main, ["boom", "usage"]).exit_code == 2


def test_cli_and_runtime_import_with_torch_blocked():
    code = (
        "import sys; sys.modules['torch'] = None\n"
        "import gesturegen, gesturegen.cli, gesturegen.skeleton\n"
        "import importlib\n"
        "for name in ['audio', 'writers', 'render', 'runtime', 'templates', 'batch', 'metrics',"
        " 'evaluate', 'data', 'cli.synth', 'cli.render', 'cli.dataset', 'cli.evaluate',"
        " 'cli.export', 'cli.train']:\n"
        "    try:\n"
        "        importlib.import_module('gesturegen.' + name)\n"
        "    except ModuleNotFoundError as e:\n"
        "        if not (e.name or '').startswith('gesturegen'):\n"
        "            raise\n"
        "from click.testing import CliRunner\n"
        "r = CliRunner().invoke(gesturegen.cli.main, ['--help'])\n"
        "assert r.exit_code == 0, r.output\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
