"""batch --cluster on a local two-worker Ray cluster: same bytes as --jobs 1, resume, failures."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf
from click.testing import CliRunner

import gesturegen
from gesturegen.cli import main

# CI sets this where it installed the cluster extra: there a missing Ray is a failure, not a skip.
if os.environ.get("GESTUREGEN_CLUSTER_TESTS") == "required":
    import ray
else:
    ray = pytest.importorskip("ray", reason="the cluster extra (ray) is not installed")

TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"
SRC = Path(gesturegen.__file__).parents[1]  # the sources under test, for subprocesses
WAIT = 90  # s: the longest a test waits for a subprocess (Ray starts slowly on a busy machine)


def _wav(path, seconds, seed, sr=16000):
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    sf.write(path, (rng.standard_normal(int(seconds * sr)) * 0.1).astype(np.float32), sr)


def _inputs(root: Path) -> Path:
    src = root / "in"
    for i, (rel, seconds) in enumerate([("a.wav", 1.3), ("b.wav", 2.0), ("sub/c.wav", 1.7),
                                        ("sub/d.flac", 0.9), ("e.wav", 2.4)]):
        _wav(src / rel, seconds, seed=i)
    (src / "bad.wav").write_bytes(b"RIFF....WAVEjunk")
    return src


def _batch(*args):
    return CliRunner().invoke(main, ["batch", *map(str, args), "--model", str(TINY)])


def _files(out: Path) -> dict:
    return {p.relative_to(out).as_posix(): p.read_bytes()
            for p in sorted(out.rglob("*")) if p.is_file()}


@pytest.fixture
def cluster_off():
    """No driver connected before or after a test: each run starts and stops its own."""
    assert not ray.is_initialized()
    yield
    if ray.is_initialized():  # a failed test must not leave its cluster running
        ray.shutdown()


@pytest.fixture
def connected(cluster_off):
    """A local two-CPU cluster this test connects to; `--cluster local` then joins it."""
    ray.init(num_cpus=2, include_dashboard=False, object_store_memory=100 * 1024 ** 2,
             log_to_driver=False)
    yield
    ray.shutdown()


def _same_as_one_job(tmp_path, src, fmt, *cluster_args):
    one = _batch(src, "-o", tmp_path / f"one-{fmt}", "--format", fmt, "--jobs", "1")
    two = _batch(src, "-o", tmp_path / f"two-{fmt}", "--format", fmt, *cluster_args)
    for res in (one, two):  # a failing file is a failure line; the run goes on, exit 1
        assert res.exit_code == 1, res.output
        assert "5 written, 0 skipped (already there), 1 failed" in res.output, res.output
        assert "failed: bad.wav" in res.output
    a, b = _files(tmp_path / f"one-{fmt}"), _files(tmp_path / f"two-{fmt}")
    assert len(a) == 5 and sorted(a) == sorted(b)
    assert all(a[k] == b[k] for k in a), [k for k in a if a[k] != b[k]]


def test_local_cluster_matches_one_job_byte_for_byte(tmp_path, cluster_off):
    _same_as_one_job(tmp_path, _inputs(tmp_path), "json", "--jobs", "2", "--cluster", "local")
    assert not ray.is_initialized()  # the local cluster it started is shut down


def test_joined_cluster_matches_one_job_and_resumes(tmp_path, connected):
    src, out = _inputs(tmp_path), tmp_path / "out"
    _same_as_one_job(tmp_path, src, "npz", "--cluster", "local")  # one worker per CPU
    assert ray.is_initialized()  # a cluster the caller connected to is left to the caller

    (src / "bad.wav").unlink()
    res = _batch(src, "-o", out, "--cluster", "local")
    assert res.exit_code == 0 and "5 written, 0 skipped (already there), 0 failed" in res.output
    first = _files(out)
    (out / "sub" / "c.json").unlink()
    (out / "a.json").write_bytes(first["a.json"][:100])  # a half-written output is redone
    mtime = (out / "b.json").stat().st_mtime_ns
    res = _batch(src, "-o", out, "--cluster", "local")
    assert res.exit_code == 0 and "2 written, 3 skipped" in res.output, res.output
    assert (out / "b.json").stat().st_mtime_ns == mtime  # finished files are not touched
    assert _files(out) == first


def test_missing_address_is_one_clear_error(tmp_path, cluster_off):
    src = _inputs(tmp_path)
    res = _batch(src, "-o", tmp_path / "out", "--cluster", "127.0.0.1:1")
    assert res.exit_code == 1 and res.output.startswith("error: --cluster 127.0.0.1:1"), \
        res.output
    assert "ray start --head" in res.output and "Traceback" not in res.output


def test_missing_ray_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if the extra were not installed
    res = _batch(_inputs(tmp_path), "-o", tmp_path / "out", "--cluster", "local")
    assert res.exit_code == 1 and "gesturegen[cluster]" in res.output, res.output
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_ctrl_c_stops_the_cluster_run(tmp_path, cluster_off):
    src, out = tmp_path / "in", tmp_path / "out"
    for i in range(24):
        _wav(src / f"f{i:02d}.wav", seconds=20, seed=i)
    cmd = [sys.executable, "-m", "gesturegen", "-q", "batch", str(src), "-o", str(out),
           "--model", str(TINY), "--format", "openpose", "--jobs", "2", "--cluster", "local"]
    env = dict(os.environ, PYTHONPATH=str(SRC))
    # Its own session, so the signal goes to its whole process group, as Ctrl-C does.
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + WAIT
    while not any(p.is_dir() and not p.name.startswith(".") for p in out.glob("*")):
        if time.monotonic() > deadline or proc.poll() is not None:
            os.killpg(proc.pid, signal.SIGKILL)
            pytest.fail(f"batch wrote nothing in {WAIT} s: {proc.communicate()[1]}")
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=WAIT)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        pytest.fail("batch did not stop after Ctrl-C")
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err, err
    assert len([p for p in out.iterdir() if not p.name.startswith(".")]) < 24
    assert not [p for p in out.rglob("*") if p.name.startswith(".")]  # no temporaries, lock
    assert _session_gone(proc.pid), "cluster processes outlived the batch"


def _session_gone(sid, wait=20.0) -> bool:
    """True once no process is left in session `sid` (Ray's daemons included); else kill."""
    deadline = time.monotonic() + wait
    while True:
        left = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid and fields[0] != "Z":
                left.append(int(stat.parent.name))
        if not left:
            return True
        if time.monotonic() > deadline:
            for pid in left:
                with __import__("contextlib").suppress(OSError):
                    os.kill(pid, signal.SIGKILL)
            return False
        time.sleep(0.2)
