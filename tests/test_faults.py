"""Fault injection on batch: any per-file failure, collisions, signals, leftovers, locks, paths."""

import json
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
from gesturegen import batch, runtime
from gesturegen.batch import run_batch
from gesturegen.cli import main

TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"
SRC = Path(gesturegen.__file__).parents[1]  # the sources under test, for subprocesses
WAIT = 60  # s: the longest any test waits for a subprocess; no test can hang CI


def _wav(path, seconds=1.5, seed=0, sr=16000):
    path.parent.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    sf.write(path, (rng.standard_normal(int(seconds * sr)) * 0.1).astype(np.float32), sr)
    return path


def _batch(*args):
    return CliRunner().invoke(main, ["batch", *map(str, args), "--model", str(TINY)])


def _files(root):
    return sorted(p.relative_to(root).as_posix() for p in Path(root).rglob("*") if p.is_file())


# -- 1: whatever a file raises becomes that file's failure line ------------------------------

def test_non_utf8_name_is_processed_not_fatal(tmp_path):
    src = tmp_path / "in"
    _wav(src / "a.wav")
    bad = os.fsencode(src) + b"/b\xff.wav"
    with open(bad, "wb") as fh:
        fh.write((src / "a.wav").read_bytes())
    res = _batch(src, "-o", tmp_path / "out")
    assert "1 written" in res.output and "1 failed" in res.output, res.output
    assert "b\\xff.wav: the file name is not valid UTF-8" in res.output
    assert _files(tmp_path / "out") == ["a.json"]


@pytest.mark.parametrize("exc", [MemoryError(), KeyError("x"), IndexError("bad index"),
                                 RecursionError("deep")], ids=lambda e: type(e).__name__)
def test_any_exception_is_one_failure_line(tmp_path, monkeypatch, exc):
    src = tmp_path / "in"
    for name in ("a.wav", "b.wav", "c.wav"):
        _wav(src / name)
    real = runtime.Model.synthesize

    def flaky(self, wave, **kw):
        if kw.get("seed") == batch.file_seed(0, "b.wav"):
            raise exc
        return real(self, wave, **kw)

    monkeypatch.setattr(runtime.Model, "synthesize", flaky)
    result = run_batch(src, tmp_path / "out", model=TINY, progress=False)
    assert result.done == ["a.wav", "c.wav"]
    assert [rel for rel, _ in result.failed] == ["b.wav"]
    assert result.failed[0][1]  # a message, whatever the exception said
    assert _files(tmp_path / "out") == ["a.json", "c.json"]


def test_onnxruntime_error_is_one_failure_line(tmp_path, monkeypatch):
    from onnxruntime.capi.onnxruntime_pybind11_state import Fail

    src = tmp_path / "in"
    _wav(src / "a.wav")
    _wav(src / "b.wav")

    def broken(self, wave, frames, vector):
        raise Fail("[ONNXRuntimeError] : 1 : FAIL : injected")

    monkeypatch.setattr(runtime.Model, "_run", broken)
    result = run_batch(src, tmp_path / "out", model=TINY, progress=False)
    assert [rel for rel, _ in result.failed] == ["a.wav", "b.wav"]
    assert all("injected" in msg for _, msg in result.failed)


# -- 2 and 10: colliding output names --------------------------------------------------------

def test_colliding_names_get_distinct_outputs(tmp_path):
    src = tmp_path / "in"
    for i, name in enumerate(("x.wav", "x.flac", "x.WAV", "y.wav")):
        _wav(src / name, seed=i)
    res = _batch(src, "-o", tmp_path / "out")
    # x.wav and x.WAV differ only in case: refused (they collide on case-insensitive disks)
    assert "2 written" in res.output and "2 failed" in res.output, res.output
    assert "collides" in res.output and "x.WAV" in res.output
    assert _files(tmp_path / "out") == ["x_flac.json", "y.json"]
    again = _batch(src, "-o", tmp_path / "out")
    assert "0 written, 2 skipped" in again.output  # the plan is the same on resume


def test_file_and_folder_of_one_name_do_not_collide_in_openpose(tmp_path):
    src = tmp_path / "in"
    _wav(src / "d.wav", seed=1)
    _wav(src / "d" / "b.wav", seed=2)
    res = _batch(src, "-o", tmp_path / "out", "--format", "openpose")
    assert res.exit_code == 0 and "2 written" in res.output, res.output
    assert (tmp_path / "out" / "d_wav").is_dir() and (tmp_path / "out" / "d" / "b").is_dir()
    assert not any(p.name.startswith("d_") for p in (tmp_path / "out" / "d").iterdir())


# -- 7 and 10: nothing outside IN_DIR, hidden folders skipped, -o a file ---------------------

def test_glob_cannot_leave_in_dir(tmp_path):
    src, victim = tmp_path / "in", tmp_path / "victim"
    _wav(src / "a.wav")
    _wav(victim / "v.wav")
    res = _batch(src, "-o", tmp_path / "out", "--glob", "../victim/*.wav")
    assert res.exit_code == 1 and "IN_DIR" in res.output
    (src / "link").symlink_to(victim)
    res = _batch(src, "-o", tmp_path / "out", "--glob", "**/*.wav")
    assert res.exit_code == 0 and _files(tmp_path / "out") == ["a.json"]
    assert _files(victim) == ["v.wav"]


def test_hidden_folders_are_skipped_like_hidden_files(tmp_path):
    src = tmp_path / "in"
    _wav(src / "a.wav")
    _wav(src / ".cache" / "b.wav")
    _wav(src / ".c.wav")
    res = _batch(src, "-o", tmp_path / "out")
    assert res.exit_code == 0 and _files(tmp_path / "out") == ["a.json"]


def test_output_that_is_a_file_is_one_error(tmp_path):
    src = tmp_path / "in"
    for i in range(5):
        _wav(src / f"f{i}.wav", seed=i)
    (tmp_path / "afile").write_text("x")
    res = _batch(src, "-o", tmp_path / "afile")
    assert res.exit_code == 1
    assert res.output.count("\n") == 1 and "not a folder" in res.output, res.output


# -- 4: resume checks completeness and removes its own stale temporaries ---------------------

def test_resume_redoes_incomplete_outputs_and_removes_temporaries(tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    for name in ("a.wav", "b.wav", "c.wav"):
        _wav(src / name)
    out.mkdir()
    (out / "a.json").write_bytes(b"")  # 0 bytes: not done
    (out / "b.json").mkdir()  # a folder where a file belongs: a failure line, not "done"
    (out / ".c.tmp-0123abcd.json").write_text('{"format": "gesturegen-keypoints", "fr')
    (out / ".d.tmp-89abcdef").mkdir()
    (out / ".d.tmp-89abcdef" / "d_000000000000_keypoints.json").write_text("{}")
    (out / ".keep.json").write_text("a user's hidden file, not ours")
    res = _batch(src, "-o", out)
    assert "2 written, 0 skipped" in res.output and "1 failed" in res.output, res.output
    assert "b.wav" in res.output and "not an output" in res.output
    assert _files(out) == [".keep.json", "a.json", "c.json"]
    assert json.loads((out / "a.json").read_text())["num_frames"] == 22


def test_resume_checks_npz_and_mp4_outputs(tmp_path):
    from gesturegen.resume import output_state

    (tmp_path / "t.npz").write_bytes(b"PK\x03\x04 truncated")
    assert output_state(tmp_path / "t.npz", "npz") == "incomplete"
    (tmp_path / "t.mp4").write_bytes(b"\x00\x00\x00\x18ftypisom" + b"\x00" * 12 + b"\x00" * 40)
    assert output_state(tmp_path / "t.mp4", "mp4") == "incomplete"
    assert output_state(tmp_path / "none.json", "json") == "missing"


# -- 11: one batch per output folder at a time ----------------------------------------------

def test_second_batch_on_the_same_output_is_refused(tmp_path):
    src, out = tmp_path / "in", tmp_path / "out"
    _wav(src / "a.wav")
    with batch.output_lock(out.mkdir() or out):
        res = _batch(src, "-o", out)
        assert res.exit_code == 1 and "another gesturegen batch" in res.output, res.output
    res = _batch(src, "-o", out)
    assert res.exit_code == 0 and _files(out) == ["a.json"]  # the lock file goes with the run


# -- 3: signals stop the run at once, with its workers ---------------------------------------

def _long_batch(tmp_path, files=16):
    src = tmp_path / "in"
    for i in range(files):
        _wav(src / f"f{i:02d}.wav", seconds=30, seed=i)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "gesturegen", "-q", "batch", str(src), "-o", str(out),
           "--model", str(TINY), "--jobs", "2", "--format", "openpose"]
    env = dict(os.environ, PYTHONPATH=str(SRC))
    proc = subprocess.Popen(cmd, env=env, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + WAIT
    while not any(p.is_dir() and not p.name.startswith(".") for p in out.glob("*")):
        if time.monotonic() > deadline or proc.poll() is not None:
            proc.kill()
            pytest.fail(f"batch wrote nothing in {WAIT} s: {proc.communicate()[1]}")
        time.sleep(0.05)
    return proc, out, files


def _children(pid):
    kids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.append(int(stat.parent.name))
    return kids


def _gone(pids, wait=WAIT):
    deadline = time.monotonic() + wait
    while time.monotonic() < deadline:
        alive = [p for p in pids if Path(f"/proc/{p}").exists()
                 and "Z" not in Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1][:3]]
        if not alive:
            return True
        time.sleep(0.1)
    for p in pids:
        with __import__("contextlib").suppress(OSError):
            os.kill(p, signal.SIGKILL)
    return False


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
@pytest.mark.parametrize("signum, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_signal_stops_batch_and_workers(tmp_path, signum, code):
    proc, out, files = _long_batch(tmp_path)
    workers = _children(proc.pid)
    sent = time.monotonic()
    proc.send_signal(signum)
    try:
        _, err = proc.communicate(timeout=WAIT)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("batch did not stop after the signal")
    print(f"stopped {time.monotonic() - sent:.2f} s after the signal")
    assert proc.returncode == code, err
    assert "interrupted" in err and "Traceback" not in err, err
    done = [p for p in out.iterdir() if not p.name.startswith(".")]
    assert len(done) < files  # the queue was dropped, not run to the end
    assert not [p for p in out.iterdir() if p.name.startswith(".")]  # no temporaries, no lock
    assert _gone(workers, wait=10)


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_workers_die_with_a_killed_parent(tmp_path):
    proc, out, files = _long_batch(tmp_path)
    workers = _children(proc.pid)
    assert workers
    proc.kill()
    proc.wait(timeout=WAIT)
    assert _gone(workers, wait=10), "workers outlived their parent"


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="reads /proc")
def test_a_killed_worker_fails_its_file_and_the_batch_goes_on(tmp_path):
    proc, out, files = _long_batch(tmp_path, files=6)
    workers = [p for p in _children(proc.pid)
               if b"resource_tracker" not in Path(f"/proc/{p}/cmdline").read_bytes()]
    os.kill(workers[0], signal.SIGKILL)
    try:
        _, err = proc.communicate(timeout=WAIT * 3)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("batch did not finish after losing a worker")
    assert proc.returncode == 1, err
    assert f"{files - 1} written" in err and "1 failed" in err, err
    assert "worker processing it stopped" in err


def _crash_on_b(task):
    """Pool work for the test below: a native crash (no Python exception) on task 'b'."""
    if task == "b":
        os._exit(9)
    return None


def test_pool_reports_the_task_of_a_crashed_worker():
    from gesturegen.pool import Pool

    got = dict(Pool(2).run(_crash_on_b, [(k, k) for k in "abcd"]))
    assert set(got) == set("abcd")
    assert got["a"] is got["c"] is got["d"] is None
    assert "exit status 9" in got["b"]


def test_a_worker_stops_once_a_second_stop_while_it_leaves_changes_nothing():
    """A stopped worker's clean exit must not be broken by a second SIGTERM (its parent-watch
    thread sends one once the stopping parent has exited): no second KeyboardInterrupt."""
    script = (
        "import os, signal, sys, time\n"
        "from gesturegen import pool\n"
        "pool._worker_init(os.getppid())\n"
        "try:\n"
        "    os.kill(os.getpid(), signal.SIGTERM)\n"
        "    time.sleep(5)\n"
        "    sys.exit('the first stop did not interrupt')\n"
        "except KeyboardInterrupt:\n"
        "    pass\n"
        "os.kill(os.getpid(), signal.SIGTERM)  # the second, while leaving\n"
        "time.sleep(0.2)\n"
        "print('left once')\n")
    res = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=30)
    assert res.returncode == 0 and res.stdout.strip() == "left once", res.stderr
    assert "Traceback" not in res.stderr
