"""Pre-optimised generator graphs: same keypoints as the plain graph, used only where they fit."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from gesturegen import runtime, sessions
from gesturegen.runtime import Model

TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"


@pytest.fixture
def bundles(tmp_path):
    plain = tmp_path / "plain"
    shutil.copytree(TINY, plain)
    for p in sessions.optimized_paths(plain / "generator.onnx"):
        p.unlink(missing_ok=True)  # the fixture itself has none: the fallback case
    opt = tmp_path / "opt"
    shutil.copytree(plain, opt)
    gen = opt / "generator.onnx"
    sessions.write_optimized(gen, sessions.session_options(None), sessions.cached_sha256(
        str(gen), gen.stat().st_mtime_ns))
    sessions._session.cache_clear()
    return plain, opt


def keypoints(folder):
    wave = (np.random.default_rng(3).standard_normal(16000 * 7) * 0.1).astype(np.float32)
    return Model(folder).synthesize(wave, seed=1)[0]


def test_optimised_graph_is_used_and_gives_the_plain_keypoints(bundles):
    plain, opt = bundles
    gen = opt / "generator.onnx"
    found = sessions.usable_optimized(gen, lambda: Model(opt).sha256)
    assert found == opt / "generator.opt.onnx" and found.stat().st_size > 0
    assert sessions.usable_optimized(plain / "generator.onnx", lambda: "x") is None
    a, b = keypoints(plain), keypoints(opt)
    assert a.shape == b.shape and np.isfinite(b).all()
    assert np.abs(a - b).max() <= 1e-4


@pytest.mark.parametrize("damage", ["other cpu", "other source", "bad key", "bad graph"])
def test_an_optimised_graph_that_does_not_fit_falls_back_to_the_plain_one(bundles, damage):
    plain, opt = bundles
    graph, key = sessions.optimized_paths(opt / "generator.onnx")
    made_for = json.loads(key.read_text())
    if damage == "other cpu":
        key.write_text(json.dumps({**made_for, "simd": ["none"]}))
    elif damage == "other source":
        key.write_text(json.dumps({**made_for, "source_sha256": "0" * 64}))
    elif damage == "bad key":
        key.write_text("{not json")
    else:
        graph.write_bytes(b"not an onnx graph")
    if damage != "bad graph":
        assert sessions.usable_optimized(opt / "generator.onnx", lambda: Model(opt).sha256) is None
    sessions._session.cache_clear()
    np.testing.assert_allclose(keypoints(opt), keypoints(plain), atol=1e-4)


def test_a_load_reads_each_bundle_file_once_for_its_hash(bundles, monkeypatch):
    """model.json's hashes and the optimised graph's key share one sha256 per file (a
    paper-size generator is 18-28 MB: a second pass over it cost a cold start ~12-20 ms)."""
    _, opt = bundles
    from gesturegen import files

    hashed = []
    real = files.sha256
    monkeypatch.setattr(files, "sha256", lambda path: hashed.append(Path(path).name) or real(path))
    files.cached_sha256.cache_clear()
    sessions._session.cache_clear()
    model = Model(opt)
    assert model._generator is not None and model.sha256
    assert sorted(hashed) == sorted(set(hashed)) and "generator.onnx" in hashed
