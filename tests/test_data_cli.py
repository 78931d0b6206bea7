"""`gesturegen dataset synth|stats|import|show` through the CLI: success and clean failures."""

import subprocess
import sys

import numpy as np
import pytest
from click.testing import CliRunner

import gesturegen.cli


def _run(*args):
    return CliRunner().invoke(gesturegen.cli.main, ["-q", "dataset", *map(str, args)])


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    result = _run("synth", "-o", root, "--clips", 4, "--seed", 1, "--speaker", "s", "-j", 1)
    assert result.exit_code == 0, result.output
    return root / "s"


def test_synth_stats_show(small, tmp_path):
    from gesturegen.render import probe

    before = (small / "stats.json").read_bytes()
    assert _run("stats", small).exit_code == 0
    assert (small / "stats.json").read_bytes() == before
    out = tmp_path / "clip.mp4"
    result = _run("show", small, "--clip", 2, "-o", out)
    assert result.exit_code == 0, result.output
    info = probe(out)
    assert info["num_video_frames"] == 64 and info["audio_codec"] is not None


def test_synth_quiet_clips_share_is_not_the_quiet_flag(tmp_path):
    """--quiet-clips takes its share with -q given on the subcommand as well (the names of
    the two options once collided, and -q made every clip a quiet one)."""
    from gesturegen.data.sdt import read_rows

    result = CliRunner().invoke(gesturegen.cli.main, [
        "dataset", "synth", "-o", str(tmp_path), "--clips", "10", "--seed", "3", "-j", "1",
        "--quiet-clips", "0.3", "-q"])
    assert result.exit_code == 0, result.output
    quiet = sum(r["language"] == "none" for r in read_rows(tmp_path / "synth"))
    assert 1 <= quiet <= 6


def _one_error_line(result):
    assert result.exit_code == 1, result.output
    lines = [ln for ln in result.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    return lines[0]


def test_bad_inputs_exit_1_with_one_line(small, tmp_path):
    assert "not babble, espeak" in _one_error_line(
        _run("synth", "-o", tmp_path, "--clips", 2, "--audio", tmp_path / "nope"))
    assert "already holds files" in _one_error_line(
        _run("synth", "-o", small.parent, "--clips", 2, "--speaker", "s"))
    assert "unknown espeak language" in _one_error_line(
        _run("synth", "-o", tmp_path, "--clips", 2, "--audio", "espeak", "--languages", "xx"))
    assert "no audio files" in _one_error_line(
        _run("synth", "-o", tmp_path / "o", "--clips", 2, "--audio", tmp_path))
    assert "processed_137.csv" in _one_error_line(_run("stats", tmp_path))
    assert "out of range" in _one_error_line(_run("show", small, "--clip", 9, "-o",
                                                  tmp_path / "x.mp4"))
    assert "OpenPose" in _one_error_line(
        _run("import", "--keypoints", tmp_path / "none", "--audio", tmp_path / "a.wav",
             "-o", tmp_path, "--speaker", "me"))


def test_usage_errors_exit_2(tmp_path):
    assert _run("synth", "--clips", 2).exit_code == 2  # no -o
    assert _run("synth", "-o", tmp_path, "--clips", 0).exit_code == 2


def test_espeak_missing_is_a_clean_error(tmp_path, monkeypatch):
    import shutil

    real_which = shutil.which
    monkeypatch.setattr(shutil, "which", lambda n: None if n == "espeak-ng" else real_which(n))
    line = _one_error_line(_run("synth", "-o", tmp_path, "--clips", 2, "--audio", "espeak"))
    assert "espeak-ng is not installed" in line


def test_data_modules_never_import_torch():
    code = ("import sys; sys.modules['torch'] = None\n"
            "import gesturegen.data.sdt, gesturegen.data.stats, gesturegen.data.generate\n"
            "import gesturegen.data.espeak, gesturegen.data.openpose_import\n"
            "import gesturegen.cli.dataset")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


def test_dataset_synth_is_quiet_with_q_after_the_subcommand(tmp_path):
    from click.testing import CliRunner

    from gesturegen.cli import main

    r = CliRunner().invoke(main, ["dataset", "synth", "-o", str(tmp_path), "--clips", "2",
                                  "--audio", "babble", "-q"])
    assert r.exit_code == 0, r.output
    assert r.output.strip() == ""  # no "wrote 2 clips" line
    assert (tmp_path / "synth" / "processed_137.csv").is_file()


def test_merge_lists_each_source_clip_in_its_split(small, tmp_path):
    """The merged folder's splits are the sources' splits together, read through paths
    relative to the merged folder, and --stats-from keeps that source's normalisation."""
    from gesturegen.data.sdt import load_split, read_rows

    other = tmp_path / "src"
    assert _run("synth", "-o", other, "--clips", 6, "--seed", 2, "--speaker", "t", "-j", 1,
                "--like", "xing").exit_code == 0
    result = _run("merge", small, other / "t", "-o", tmp_path / "m", "--speaker", "both",
                  "--stats-from", small)
    assert result.exit_code == 0, result.output
    merged = tmp_path / "m" / "both"
    assert (merged / "stats.json").read_bytes() == (small / "stats.json").read_bytes()
    assert not (merged / "clips").exists()  # nothing copied
    rows = [read_rows(s) for s in (merged, small, other / "t")]
    assert [r["dataset"] for r in rows[0]] == [r["dataset"] for r in rows[1] + rows[2]]
    got = load_split(merged, "train")  # (4 + 6 clips: all in train)
    parts = [load_split(s, "train") for s in (small, other / "t")]
    assert got["speaker"] == "both" and len(got["pose_fn"]) == 10
    np.testing.assert_array_equal(got["pose"], np.concatenate([p["pose"] for p in parts]))
    np.testing.assert_array_equal(got["audio"], np.concatenate([p["audio"] for p in parts]))


def test_merge_computes_stats_and_refuses_bad_sources(small, tmp_path):
    from gesturegen.data.stats import load_stats

    result = _run("merge", small, small, "-o", tmp_path, "--speaker", "twice")
    assert result.exit_code == 0, result.output
    stats = load_stats(tmp_path / "twice")
    assert stats["num_clips"] == 2 * load_stats(small)["num_clips"]
    assert "already holds files" in _one_error_line(
        _run("merge", small, small, "-o", tmp_path, "--speaker", "twice"))
    assert "two or more" in _one_error_line(_run("merge", small, "-o", tmp_path, "--speaker", "x"))
    assert "processed_137.csv" in _one_error_line(
        _run("merge", small, tmp_path / "none", "-o", tmp_path, "--speaker", "y"))
    assert "is one of the sources" in _one_error_line(
        _run("merge", small, tmp_path / "twice", "-o", tmp_path, "--speaker", "twice"))
    assert "no stats.json" in _one_error_line(_run(
        "merge", small, small, "-o", tmp_path, "--speaker", "z", "--stats-from", tmp_path))
