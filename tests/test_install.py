"""The install story and portability: what works without torch, fcntl; what says what it needs."""

import json
import os
import subprocess
import sys
from pathlib import Path

import click
import pytest
from click.testing import CliRunner

from gesturegen import cli

REPO = Path(__file__).parents[1]
ENV = {**os.environ, "PYTHONPATH": str(REPO / "src")}
BLOCK_TORCH = "import sys; sys.modules['torch'] = None; sys.modules['onnx'] = None\n"


def _py(code: str, *args, cwd=REPO):
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True,
                          text=True, env=ENV, cwd=cwd, timeout=120)


def test_readme_training_section_gives_a_cpu_torch():
    readme = (REPO / "README.md").read_text()
    training = readme[readme.index("## Training"):readme.index("## Speed")]
    assert "pip install torch --index-url https://download.pytorch.org/whl/cpu" in training
    quick = readme[readme.index("## Quick start"):readme.index("## Using it")]
    commands = [line for line in quick.splitlines() if line.startswith("pip install")]
    assert len(commands) == 2  # the main job and the tests, one line each


@pytest.mark.parametrize("bench", ["bench_synth.py", "bench_core.py"])
def test_benchmarks_say_they_need_the_training_extra(bench, tmp_path):
    code = BLOCK_TORCH + (f"import runpy; sys.argv = [{bench!r}]; "
                          f"sys.path.insert(0, {str(REPO / 'benchmarks')!r}); "
                          f"runpy.run_path({str(REPO / 'benchmarks' / bench)!r}, "
                          f"run_name='__main__')")
    proc = _py(code, cwd=tmp_path)
    assert proc.returncode == 1
    assert "needs the training extra" in proc.stderr and "Traceback" not in proc.stderr
    assert "download.pytorch.org/whl/cpu" in proc.stderr


def test_import_sdt_without_torch_is_one_line(tmp_path):
    ckpt = tmp_path / "x.pth"
    ckpt.write_bytes(b"0")
    code = BLOCK_TORCH + ("from gesturegen.cli import main\n"
                          "main(sys.argv[1:], prog_name='gesturegen')")
    proc = _py(code, "import-sdt", ckpt, "--speaker", "oliver", "--stats", ckpt,
               "-o", tmp_path / "b")
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "needs the training extra" in lines[0], proc.stderr
    proc = _py(code, "import-sdt", "--help")
    assert proc.returncode == 0 and "training extra" in proc.stdout
    proc = _py(code, "export", "run", "-o", tmp_path / "b")
    assert proc.returncode == 1 and "exporting needs the training extra" in proc.stderr


def test_render_works_without_fcntl(tmp_path):
    """Windows has no fcntl; the pipe-size tweak is only an optimisation."""
    code = ("import sys; sys.modules['fcntl'] = None\n"
            "import numpy as np\n"
            "from gesturegen import encode, render\n"
            "assert encode.fcntl is None\n"
            "kp = np.zeros((3, 137, 3), np.float32); kp[:, :8] = (640, 360, 1)\n"
            "render.render_video(kp, sys.argv[1], size=(64, 64))\n"
            "print(render.probe(sys.argv[1])['num_video_frames'])")
    proc = _py(code, tmp_path / "v.mp4")
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "3"


Q_V_COMMANDS = ("synth", "render", "info", "export", "import-sdt")


@pytest.mark.parametrize("name", Q_V_COMMANDS)
def test_every_option_has_help_and_q_v_after_the_subcommand(name):
    command = cli.main.get_command(None, name)
    options = [p for p in command.params if isinstance(p, click.Option)]
    assert {"-q", "-v"} <= {o for p in options for o in p.opts}, name
    for p in options:
        assert p.help and len(p.help) > 10, (name, p.opts)


def test_verbose_after_the_subcommand_shows_the_traceback(tmp_path):
    bad = tmp_path / "bad.wav"
    bad.write_text("not audio")
    tiny = str(REPO / "tests" / "fixtures" / "tiny_bundle")
    plain = CliRunner().invoke(cli.main, ["synth", str(bad), "--model", tiny,
                                          "-o", str(tmp_path / "o.json")])
    loud = CliRunner().invoke(cli.main, ["synth", str(bad), "--model", tiny,
                                         "-o", str(tmp_path / "o.json"), "-v"])
    assert plain.exit_code == loud.exit_code == 1
    assert "Traceback" not in plain.output and "Traceback" in loud.output
    assert json.dumps("bad.wav")[1:-1] in plain.output


def _all_commands(group, prefix=()):
    for name in group.list_commands(None):
        command = group.get_command(None, name)
        if isinstance(command, click.Group):
            yield from _all_commands(command, prefix + (name,))
        else:
            yield " ".join(prefix + (name,)), command


def test_every_option_of_every_command_has_help_and_one_output_spelling():
    for name, command in _all_commands(cli.main):
        for p in command.params:
            if not isinstance(p, click.Option):
                continue
            assert p.help and len(p.help) > 10, (name, p.opts)
            if "-o" in p.opts:
                assert "--output" in p.opts, (name, p.opts)  # --out stays as an alias


def test_quiet_batch_prints_nothing_when_all_went_well(tmp_path):
    import shutil

    tiny = str(REPO / "tests" / "fixtures" / "tiny_bundle")
    src = tmp_path / "in"
    src.mkdir()
    shutil.copy(REPO / "examples" / "speech.wav", src / "a.wav")
    ok = CliRunner().invoke(cli.main, ["batch", str(src), "-o", str(tmp_path / "o"),
                                       "--model", tiny, "-q"])
    assert ok.exit_code == 0 and ok.output.strip() == "", ok.output
    (src / "b.wav").write_text("not audio")
    bad = CliRunner().invoke(cli.main, ["batch", str(src), "-o", str(tmp_path / "o"),
                                        "--model", tiny, "-q"])
    assert bad.exit_code == 1 and "b.wav" in bad.output  # failures are never silenced


def test_every_command_takes_quiet_and_verbose_after_its_name():
    for name, command in _all_commands(cli.main):
        opts = {o for p in command.params if isinstance(p, click.Option) for o in p.opts}
        assert {"-q", "--quiet", "-v", "--verbose"} <= opts, name
