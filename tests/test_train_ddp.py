"""Two CPU processes under torchrun (gloo): DDP trains, rank 0 alone writes the run folder."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("torch")

from test_train_fixtures import one_torch_thread, tiny_speaker  # noqa: E402,F401

TIMEOUT = 120  # s; the run itself takes a few seconds


def test_torchrun_two_processes(tiny_speaker, tmp_path):
    run = tmp_path / "run"
    # batch 12 = all 12 clips, 6 per process: every step sees every clip, so the loss falls
    # step by step and every template row gets a gradient from one of the two processes
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node",
           "2", "-m", "gesturegen", "train", "--recipe", "sdt-bp", "--data", tiny_speaker,
           "-o", str(run), "--steps", "4", "--preset", "tiny", "--batch-size", "12",
           "--lr", "1e-3", "--checkpoint-every", "4", "--device", "cpu", "--quiet"]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    assert sorted(os.listdir(run / "checkpoints")) == ["last.pt", "step_0000004.pt"]
    lines = [json.loads(ln) for ln in (run / "metrics.jsonl").read_text().splitlines()]
    l1 = [m["l1"] for m in lines if "l1" in m]
    assert len(l1) == 4  # one line a step: only rank 0 writes
    assert all(b < a for a, b in zip(l1, l1[1:])), l1
    templates = np.load(run / "templates.npy")
    assert templates.shape == (12, 32) and np.all(np.abs(templates).max(axis=1) > 0)
    config = json.loads((run / "config.json").read_text())
    assert config["recipe"] == "sdt-bp" and config["options"]["batch_size"] == 12
