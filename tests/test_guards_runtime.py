"""Guards on synthesize: each window hears its own audio, template 0 is a template, and a
canvas of another shape keeps the figure inside and centred."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from gesturegen import runtime, skeleton, templates
from gesturegen.config import file_sha256
from gesturegen.runtime import load_model, plan_windows

TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"
SR, FPS = 16000, 15


def _wave(seconds, seed=0):
    rng = np.random.default_rng(seed)
    n = int(seconds * SR)
    t = np.arange(n) / SR
    return (rng.standard_normal(n) * 0.1 * (1 + np.sin(2 * np.pi * 0.7 * t))).astype(np.float32)


def _bundle(tmp_path, window=None, rows=None):
    folder = tmp_path / "bundle"
    shutil.copytree(TINY, folder)
    if window is not None:
        cfg = json.loads((folder / "model.json").read_text())
        cfg["window"].update(seconds=window[0], overlap=window[1])
        (folder / "model.json").write_text(json.dumps(cfg))
    if rows is not None:
        np.save(folder / "templates.npy", rows.astype(np.float32))
        cfg = json.loads((folder / "model.json").read_text())
        cfg.setdefault("files", {})["templates.npy"] = file_sha256(folder / "templates.npy")
        (folder / "model.json").write_text(json.dumps(cfg))  # as export records it
    return load_model(folder)


def test_every_window_hears_its_own_audio(tmp_path):
    """Outside the cross-fades, the long output equals each window's audio (with its
    EDGE_FRAMES of context each side, mirrored past the input's ends) run on its own."""
    model = _bundle(tmp_path, window=(8.0, 2.0))
    total = 120 + 4 * 90  # frames: five 8 s windows exactly, 2 s overlap
    wave = _wave(total / FPS)
    vector, _ = model.resolve_template(seed=3)
    long_poses = model.generate(wave, vector)
    edge = runtime.EDGE_FRAMES
    padded = np.pad(wave, edge * SR // FPS, mode="reflect")  # the input with its mirrors
    plan = plan_windows(total, 120, 30, 3)
    assert len(long_poses) == total and len(plan) == 5
    for i, (s, e) in enumerate(plan):
        heard = padded[s * SR // FPS:(e + 2 * edge) * SR // FPS]  # [s - edge, e + edge)
        alone = model._run(heard, e - s + 2 * edge, vector)[edge:edge + e - s]
        lo = plan[i - 1][1] if i else s  # after the fade with the window before
        hi = plan[i + 1][0] if i + 1 < len(plan) else e  # before the fade with the next one
        np.testing.assert_allclose(long_poses[lo:hi], alone[lo - s:hi - s], atol=1e-5,
                                   err_msg=f"window {i} ({s}..{e})")
        shifted = model._run(padded[(s + 3) * SR // FPS:(e + 3 + 2 * edge) * SR // FPS],
                             e - s + 2 * edge, vector)[edge:edge + e - s]
        assert np.abs(shifted[lo - s:hi - s] - long_poses[lo:hi]).max() > 1e-3  # can fail


def test_template_index_zero_is_row_zero_not_a_seed(tmp_path):
    rows = np.random.default_rng(11).standard_normal((5, 8)) * 2
    assert not np.allclose(rows[0], templates.sample(0, 8))  # unlike the committed fixture
    model = _bundle(tmp_path, rows=rows)
    vec, meta = model.resolve_template(template_index=0)
    assert meta["mode"] == "index" and meta["index"] == 0
    np.testing.assert_allclose(vec, rows[0], atol=1e-6)
    wave = _wave(3.0)
    by_index, m = model.synthesize(wave, template_index=0)
    by_vector, _ = model.synthesize(wave, template=rows[0])
    by_seed, _ = model.synthesize(wave, seed=0)
    assert m["template"]["mode"] == "index"
    np.testing.assert_allclose(by_index, by_vector, atol=1e-4)
    assert np.abs(by_index - by_seed).max() > 1e-2


@pytest.mark.parametrize("size", [(720, 720), (360, 640), (1920, 720), (640, 360)])
def test_other_canvas_scales_by_the_tighter_side_and_centres(size):
    model = load_model(TINY)
    wave = _wave(3.0, seed=2)
    ref, _ = model.synthesize(wave, seed=1)
    got, meta = model.synthesize(wave, seed=1, size=size)
    assert meta["canvas"] == {"width": size[0], "height": size[1]}
    (w0, h0), (w, h) = model.config.canvas, size
    k = min(w / w0, h / h0)
    on = skeleton.PRODUCED_137
    want = (ref[:, on, :2] - [w0 / 2, h0 / 2]) * k + [w / 2, h / 2]
    np.testing.assert_allclose(got[:, on, :2], want, atol=1e-2)
    # What fitted the model's canvas fits this one: a box inside maps inside.
    inside = ((ref[..., 0] >= 0) & (ref[..., 0] <= w0) & (ref[..., 1] >= 0)
              & (ref[..., 1] <= h0))[:, on]
    xy = got[:, on, :2][inside]
    assert inside.any() and xy[:, 0].min() >= -0.01 and xy[:, 0].max() <= w + 0.01
    assert xy[:, 1].min() >= -0.01 and xy[:, 1].max() <= h + 0.01
