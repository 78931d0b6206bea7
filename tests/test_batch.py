"""gesturegen batch: mirrored outputs, resume, failure isolation, results independent of --jobs."""

import json
from pathlib import Path

import numpy as np
import soundfile as sf
from click.testing import CliRunner

from gesturegen.batch import file_seed, find_audio, output_path, run_batch
from gesturegen.cli import main

TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"


def _tree(root: Path) -> Path:
    rng = np.random.default_rng(0)
    src = root / "in"
    for rel, n, sr in [("a.wav", 20000, 16000), ("sub/b.flac", 30000, 22050),
                       ("sub/deeper/c.wav", 25000, 16000)]:
        (src / rel).parent.mkdir(parents=True, exist_ok=True)
        sf.write(src / rel, (rng.standard_normal(n) * 0.1).astype(np.float32), sr)
    (src / "bad.wav").write_bytes(b"RIFF....WAVEjunk")
    (src / "notes.txt").write_text("not audio")
    return src


def _batch(*args):
    return CliRunner().invoke(main, ["batch", *map(str, args), "--model", str(TINY)])


def test_walk_seed_and_paths(tmp_path):
    src = _tree(tmp_path)
    rels = [p.as_posix() for p in find_audio(src)]
    assert rels == ["a.wav", "bad.wav", "sub/b.flac", "sub/deeper/c.wav"]
    assert [p.as_posix() for p in find_audio(src, "sub/**/*.wav")] == ["sub/deeper/c.wav"]
    assert file_seed(0, "sub/b.flac") == file_seed(0, Path("sub") / "b.flac")
    assert len({file_seed(0, r) for r in rels} | {file_seed(1, "a.wav")}) == 5
    assert output_path("o", "sub/b.flac", "openpose") == Path("o/sub/b")
    assert output_path("o", "sub/b.flac", "npz") == Path("o/sub/b.npz")


def test_batch_isolates_failures_and_resumes(tmp_path):
    src, out = _tree(tmp_path), tmp_path / "out"
    res = _batch(src, "-o", out)
    assert res.exit_code == 1
    assert "3 written, 0 skipped" in res.output and "1 failed" in res.output
    assert "bad.wav" in res.output
    written = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert written == ["a.json", "sub/b.json", "sub/deeper/c.json"]  # no temp files left
    doc = json.loads((out / "sub/b.json").read_text())
    assert doc["template"]["seed"] == file_seed(0, "sub/b.flac")
    assert doc["num_frames"] == 30000 * 15 // 22050

    # Resume: only the missing output is made; the others are left untouched.
    (out / "sub/b.json").unlink()
    before = (out / "a.json").stat().st_mtime_ns
    (src / "bad.wav").unlink()
    res = _batch(src, "-o", out)
    assert res.exit_code == 0 and "1 written, 2 skipped" in res.output, res.output
    assert (out / "a.json").stat().st_mtime_ns == before
    assert json.loads((out / "sub/b.json").read_text()) == doc
    res = _batch(src, "-o", out, "--overwrite")
    assert res.exit_code == 0 and "3 written, 0 skipped" in res.output


def test_results_do_not_depend_on_jobs(tmp_path):
    src = _tree(tmp_path)
    (src / "bad.wav").unlink()
    one = run_batch(src, tmp_path / "j1", model=TINY, jobs=1, seed=5, progress=False)
    two = run_batch(src, tmp_path / "j2", model=TINY, jobs=2, seed=5, progress=False)
    assert one.done == two.done == ["a.wav", "sub/b.flac", "sub/deeper/c.wav"]
    for rel in ("a.json", "sub/b.json", "sub/deeper/c.json"):
        assert (tmp_path / "j1" / rel).read_bytes() == (tmp_path / "j2" / rel).read_bytes()


def test_batch_formats_and_glob(tmp_path):
    src, out = _tree(tmp_path), tmp_path / "out"
    res = _batch(src, "-o", out, "--format", "npz", "--glob", "**/*.wav")
    assert res.exit_code == 1  # bad.wav matches the glob and fails
    assert sorted(p.relative_to(out).as_posix() for p in out.rglob("*.npz")) == [
        "a.npz", "sub/deeper/c.npz"]
    res = _batch(src, "-o", tmp_path / "op", "--format", "openpose", "--glob", "a.wav")
    assert res.exit_code == 0
    assert len(list((tmp_path / "op" / "a").glob("a_*_keypoints.json"))) == 20000 * 15 // 16000


def test_batch_bad_arguments(tmp_path):
    res = _batch(tmp_path / "nope", "-o", tmp_path / "o")
    assert res.exit_code == 1 and "not a folder" in res.output
    src = _tree(tmp_path)
    res = _batch(src, "-o", src)
    assert res.exit_code == 1 and "must differ" in res.output
    res = _batch(src, "-o", tmp_path / "o", "--format", "gif")
    assert res.exit_code == 2
