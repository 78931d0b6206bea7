"""Bad input to `gesturegen train`: one clear error line, exit 1, nothing written or overwritten."""

import json
import os

import pytest

pytest.importorskip("torch")

from click.testing import CliRunner  # noqa: E402

import gesturegen.cli  # noqa: E402
from test_train_fixtures import one_torch_thread, tiny_speaker, write_speaker  # noqa: E402,F401

TINY = ["--preset", "tiny", "--batch-size", "4", "--quiet", "--steps", "2"]


def cli(*args):
    return CliRunner().invoke(gesturegen.cli.main, [str(a) for a in args])


def snapshot(folder):
    """{relative path: (size, mtime_ns)} of every file under folder."""
    out = {}
    for root, _, files in os.walk(folder):
        for f in files:
            p = os.path.join(root, f)
            st = os.stat(p)
            out[os.path.relpath(p, folder)] = (st.st_size, st.st_mtime_ns)
    return out


def assert_one_line_error(result, *words):
    assert result.exit_code == 1, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert lines[-1].startswith("error: ") and "Traceback" not in result.output
    for w in words:
        assert w in result.output, result.output


@pytest.fixture(scope="module")
def vae_run(tiny_speaker, tmp_path_factory):
    run = tmp_path_factory.mktemp("vae") / "run"
    r = cli("train", "--recipe", "vae", "--data", tiny_speaker, "-o", run, *TINY)
    assert r.exit_code == 0, r.output
    return run


def test_speaker_without_train_clips(tmp_path):
    empty = write_speaker(str(tmp_path), n_train=0, n_dev=2)
    r = cli("train", "--recipe", "regression", "--data", empty, "-o", tmp_path / "run", *TINY)
    assert_one_line_error(r, "no 'train' clips")
    assert not (tmp_path / "run").exists()


def test_folder_that_is_not_a_speaker(tmp_path):
    r = cli("train", "--recipe", "regression", "--data", tmp_path, "-o", tmp_path / "run", *TINY)
    assert_one_line_error(r, "processed_137.csv")
    assert not (tmp_path / "run").exists()


def test_clip_of_the_wrong_shape(tmp_path):
    bad = write_speaker(str(tmp_path), n_train=3, n_dev=0, pose_shape=(64, 2, 137))
    r = cli("train", "--recipe", "regression", "--data", bad, "-o", tmp_path / "run", *TINY)
    assert_one_line_error(r, "0000.npz", "shape")
    assert not (tmp_path / "run").exists()


def test_existing_run_folder_is_not_overwritten(tiny_speaker, vae_run):
    before = snapshot(vae_run)
    r = cli("train", "--recipe", "vae", "--data", tiny_speaker, "-o", vae_run, *TINY)
    assert_one_line_error(r, "not empty", "--resume")
    assert snapshot(vae_run) == before


def test_vae_of_another_template_dim(tiny_speaker, vae_run, tmp_path):
    r = cli("train", "--recipe", "sdt-vae", "--vae", vae_run, "--template-dim", 16,
            "--data", tiny_speaker, "-o", tmp_path / "run", *TINY)
    assert_one_line_error(r, "template dim 32")
    assert not (tmp_path / "run").exists()


def test_vae_of_another_layout(tiny_speaker, vae_run, tmp_path):
    r = cli("train", "--recipe", "sdt-vae", "--vae", vae_run, "--global-pose",
            "--data", tiny_speaker, "-o", tmp_path / "run", *TINY)
    assert_one_line_error(r, "hierarchical")
    assert not (tmp_path / "run").exists()


def test_vae_run_that_is_not_a_vae(tiny_speaker, tmp_path):
    gen = tmp_path / "gen"
    assert cli("train", "--recipe", "regression", "--data", tiny_speaker, "-o", gen,
               *TINY).exit_code == 0
    r = cli("train", "--recipe", "sdt-vae", "--vae", gen, "--data", tiny_speaker,
            "-o", tmp_path / "run", *TINY)
    assert_one_line_error(r, "not a VAE run")
    r = cli("train", "--recipe", "sdt-vae", "--vae", tmp_path / "nothing",
            "--data", tiny_speaker, "-o", tmp_path / "run", *TINY)
    assert_one_line_error(r, "config.json")
    assert not (tmp_path / "run").exists()


def test_resume_with_another_recipe(tiny_speaker, vae_run):
    before = snapshot(vae_run)
    r = cli("train", "--recipe", "sdt-bp", "--resume", vae_run, "--quiet")
    assert_one_line_error(r, "is a vae run")
    assert snapshot(vae_run) == before


def test_resume_of_a_folder_that_is_no_run(tmp_path):
    r = cli("train", "--resume", tmp_path, "--quiet")
    assert_one_line_error(r, "config.json")


def test_usage_errors_exit_2(tiny_speaker, tmp_path):
    assert cli("train", "--data", tiny_speaker, "-o", tmp_path / "r").exit_code == 2
    assert cli("train", "--recipe", "gan", "--data", tiny_speaker).exit_code == 2
    r = cli("train", "--recipe", "regression", "--data", tiny_speaker, "-o", tmp_path / "r",
            "--epochs", 1, *TINY)
    assert_one_line_error(r, "not both")


def test_other_data_on_resume(tiny_speaker, vae_run, tmp_path):
    other = write_speaker(str(tmp_path), name="other", n_train=5, n_dev=0, seed=1)
    before = snapshot(vae_run)
    r = cli("train", "--resume", vae_run, "--data", other, "--quiet")
    assert_one_line_error(r, "other training clips")
    assert snapshot(vae_run) == before
    assert json.loads((vae_run / "config.json").read_text())["recipe"] == "vae"
