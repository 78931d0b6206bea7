"""Models by name: bundled, $GESTUREGEN_MODELS, the user data folder; `info` lists them."""

import os
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from gesturegen import registry
from gesturegen.cli import main

TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"


@pytest.fixture
def homes(tmp_path, monkeypatch):
    """An empty $GESTUREGEN_MODELS folder and an empty user data folder."""
    env_dir, data = tmp_path / "env-models", tmp_path / "xdg"
    env_dir.mkdir()
    monkeypatch.setenv("GESTUREGEN_MODELS", os.pathsep.join([str(tmp_path / "nowhere"),
                                                             str(env_dir)]))
    monkeypatch.setenv("XDG_DATA_HOME", str(data))
    monkeypatch.setenv("LOCALAPPDATA", str(data))
    monkeypatch.setattr(registry.Path, "home", classmethod(lambda cls: data))
    return env_dir, registry.user_models_dir()


def test_names_are_found_on_the_search_path(homes, tmp_path, monkeypatch):
    env_dir, user_dir = homes
    assert str(tmp_path) in str(user_dir)
    with pytest.raises(ValueError, match="known: default.*GESTUREGEN_MODELS"):
        registry.resolve_model_dir("mymodel")
    shutil.copytree(TINY, user_dir / "mymodel")
    assert registry.resolve_model_dir("mymodel") == (user_dir / "mymodel").resolve()
    shutil.copytree(TINY, env_dir / "mymodel")  # the environment variable comes first
    assert registry.resolve_model_dir("mymodel") == (env_dir / "mymodel").resolve()
    shutil.copytree(TINY, env_dir / "default")  # a bundled name is never shadowed
    assert registry.resolve_model_dir("default") == (registry.MODELS_DIR / "default").resolve()
    monkeypatch.chdir(tmp_path)
    wav = Path(__file__).parents[1] / "examples" / "speech.wav"
    res = CliRunner().invoke(main, ["synth", str(wav), "--model", "mymodel", "-o", "k.json"])
    assert res.exit_code == 0, res.output
    names = [name for name, _ in registry.find_models()]
    assert names.count("mymodel") == 1 and names.count("default") == 1


def test_info_lists_found_models_and_says_fp32(homes):
    env_dir, _ = homes
    shutil.copytree(TINY, env_dir / "mymodel")
    res = CliRunner().invoke(main, ["info"])
    assert res.exit_code == 0, res.output
    assert "mymodel:" in res.output and "default:" in res.output
    assert str(env_dir / "mymodel") in res.output and "2 model(s) found" in res.output
    assert "fp32 weights" in res.output and "none weights" not in res.output
    res = CliRunner().invoke(main, ["info", "mymodel"])
    assert res.exit_code == 0 and "fp32" in res.output
