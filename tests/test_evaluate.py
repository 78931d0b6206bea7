"""gesturegen evaluate / templates: comparison space, table and files, pictures, bad input."""

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

import gesturegen
from gesturegen.eval import evaluate as ev
from gesturegen.eval import table
from gesturegen.eval import plots
from gesturegen import realism
from gesturegen import skeleton as sk
from gesturegen.cli import main
from gesturegen.config import ModelConfig

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

DIM = 4  # template dimension of the tiny test models
N_CLIPS = 8
SR, CLIP_SAMPLES = 16000, 68267


def mean_pose() -> np.ndarray:
    """A plausible neck-relative (2, 121) global pose in stored pixels, deterministic."""
    rng = np.random.default_rng(7)
    xy = rng.normal(0, 15, (2, sk.NUM_LANDMARKS))
    xy[:, :7] = [[0, -60, -80, -90, 60, 80, 90], [-50, 0, 60, 110, 0, 60, 110]]  # nose, arms
    xy[:, sk.FACE_121] += np.array([[0], [-60]])
    xy[:, sk.HAND_LEFT_121] += xy[:, [sk.HAND_ROOT_LEFT]]
    xy[:, sk.HAND_RIGHT_121] += xy[:, [sk.HAND_ROOT_RIGHT]]
    return xy


def _init(name, a):
    return numpy_helper.from_array(np.asarray(a), name)


def _save(graph, path):
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    model.ir_version = 8
    onnx.save(model, str(path))


def write_generator(path, with_template=True):
    """poses = pattern + 0.5 mean(template) + 0.01 log mean(mel): depends on template and audio."""
    rng = np.random.default_rng(0)
    f32 = TensorProto.FLOAT
    inputs = [helper.make_tensor_value_info("mel", f32, [1, 80, "T"]),
              helper.make_tensor_value_info("num_frames", TensorProto.INT64, [1])]
    inits = [_init("pattern", rng.normal(0, 0.5, (1, 1, 2, 121)).astype(np.float32)),
             _init("head", np.array([1], np.int64)), _init("tail", np.array([2, 121], np.int64)),
             _init("s4", np.array([1, 1, 1, 1], np.int64)), _init("half", np.float32(0.5)),
             _init("cent", np.float32(0.01)), _init("eps", np.float32(1e-6))]
    nodes = [helper.make_node("Concat", ["head", "num_frames", "tail"], ["shape"], axis=0),
             helper.make_node("ConstantOfShape", ["shape"], ["zeros"]),
             helper.make_node("Add", ["zeros", "pattern"], ["base"]),
             helper.make_node("ReduceMean", ["mel"], ["mm"], keepdims=0),
             helper.make_node("Add", ["mm", "eps"], ["mme"]),
             helper.make_node("Log", ["mme"], ["lm"]),
             helper.make_node("Mul", ["lm", "cent"], ["audio_term"]),
             helper.make_node("Add", ["base", "audio_term"], ["b2"])]
    out = "b2"
    if with_template:
        inputs.append(helper.make_tensor_value_info("template", f32, [1, DIM]))
        nodes += [helper.make_node("ReduceMean", ["template"], ["tm"], keepdims=0),
                  helper.make_node("Mul", ["tm", "half"], ["tt"]),
                  helper.make_node("Add", ["b2", "tt"], ["b3"])]
        out = "b3"
    nodes.append(helper.make_node("Identity", [out], ["poses"]))
    outputs = [helper.make_tensor_value_info("poses", f32, [1, "F", 2, 121])]
    _save(helper.make_graph(nodes, "gen", inputs, outputs, inits), path)


def write_vae(folder):
    """A linear 'VAE': mu = W . mean-over-time pose, logvar = 0.1 mu; decoder code -> 64 frames."""
    rng = np.random.default_rng(1)
    f32 = TensorProto.FLOAT
    enc_nodes = [helper.make_node("ReduceMean", ["poses", "ax1"], ["m"], keepdims=0),
                 helper.make_node("Flatten", ["m"], ["flat"], axis=1),
                 helper.make_node("MatMul", ["flat", "W"], ["mu"]),
                 helper.make_node("Mul", ["mu", "tenth"], ["logvar"])]
    enc = helper.make_graph(
        enc_nodes, "enc", [helper.make_tensor_value_info("poses", f32, ["B", 64, 2, 121])],
        [helper.make_tensor_value_info("mu", f32, ["B", DIM]),
         helper.make_tensor_value_info("logvar", f32, ["B", DIM])],
        [_init("ax1", np.array([1], np.int64)), _init("tenth", np.float32(0.1)),
         _init("W", rng.normal(0, 0.1, (242, DIM)).astype(np.float32))])
    _save(enc, folder / "template_encoder.onnx")
    ramp = np.linspace(-1, 1, 64, dtype=np.float32)[None, :, None, None]
    ramp = ramp * np.ones((1, 64, 2, 121), np.float32)
    dec_nodes = [helper.make_node("MatMul", ["code", "W2"], ["flat"]),
                 helper.make_node("Reshape", ["flat", "shp"], ["one"]),
                 helper.make_node("Mul", ["one", "ramp"], ["poses"])]
    dec = helper.make_graph(
        dec_nodes, "dec", [helper.make_tensor_value_info("code", f32, ["B", DIM])],
        [helper.make_tensor_value_info("poses", f32, ["B", 64, 2, 121])],
        [_init("W2", rng.normal(0, 0.5, (DIM, 242)).astype(np.float32)),
         _init("shp", np.array([-1, 1, 2, 121], np.int64)), _init("ramp", ramp)])
    _save(dec, folder / "template_decoder.onnx")


def make_bundle(folder, kind="vae", scale=2.0, name=None):
    from gesturegen.config import ModelConfig

    folder.mkdir(parents=True)
    mean = sk.to_hierarchical(mean_pose()).reshape(-1)
    write_generator(folder / "generator.onnx", with_template=kind != "none")
    n_templates = 0
    if kind != "none":
        rows = np.random.default_rng(2).normal(0, 1, (30, DIM)) * [3, 1, 0.5, 0.2]
        np.save(folder / "templates.npy", rows.astype(np.float32))
        n_templates = len(rows)
    if kind == "vae":
        write_vae(folder)
    ModelConfig(name=name or folder.name, mean=mean.tolist(), std=[10.0] * 242,
                scale_factor=scale, hierarchical=True, template_kind=kind, template_dim=DIM,
                num_templates=n_templates, preset="tiny").save(folder / "model.json")
    return folder


def gt_clip(i: int) -> np.ndarray:
    """Clip i in the data-pack form (64, 3, 137), stored pixels, neck wandering on the canvas."""
    rng = np.random.default_rng(100 + i)
    t = np.arange(64) / 15.0
    rel = mean_pose()[None] + rng.normal(0, 3, (64, 2, sk.NUM_LANDMARKS))
    rel[:, :, 1:7] += 20 * np.sin(2 * np.pi * (0.7 + 0.1 * i) * t)[:, None, None]
    neck = np.stack([300 + 5 * t, 200 + 2 * np.cos(t)], axis=1)
    return sk.to_absolute(rel.astype(np.float32), neck.astype(np.float32))


def clip_audio(i: int) -> np.ndarray:
    rng = np.random.default_rng(200 + i)
    w = rng.normal(0, 1e-3, CLIP_SAMPLES).astype(np.float32)
    for t in (0.4 + 0.1 * i, 1.5, 2.6, 3.5):
        a = int(t * SR)
        w[a:a + 800] += rng.normal(0, 0.3, 800).astype(np.float32) * np.exp(-np.arange(800) / 200)
    return w


def make_speaker(root, scale=1.5):
    """An SDT-layout speaker folder: processed_137.csv, one NPZ per clip, stats.json."""
    spk = root / "tiny"
    (spk / "clips").mkdir(parents=True)
    lines = ["dataset,pose_fn,speaker"]
    for i in range(N_CLIPS + 2):
        split = "test" if i < N_CLIPS else "train"
        fn = f"clips/clip_{i:03d}.npz"
        np.savez(spk / fn, pose=gt_clip(i), audio=clip_audio(i))
        lines.append(f"{split},{fn},tiny")
    (spk / "processed_137.csv").write_text("\n".join(lines) + "\n")
    mean = mean_pose().reshape(-1).tolist()
    stats = {"format": "gesturegen-speaker-stats", "version": 1, "speaker": "tiny",
             "num_clips": N_CLIPS + 2, "shoulder_width": 331.085 / scale, "scale_factor": scale,
             "relative": {"mean": mean, "std": [10.0] * 242},
             "hierarchical": {"mean": sk.to_hierarchical(mean_pose()).reshape(-1).tolist(),
                              "std": [10.0] * 242}}
    (spk / "stats.json").write_text(json.dumps(stats))
    return spk


class PerfectModel:
    """Stands in for a runtime Model: returns the ground truth of the clip whose audio it gets,
    at its own scale (stored x model scale) with the neck at a fixed anchor."""

    def __init__(self, scale, folder):
        self.scale = scale
        self.config = ModelConfig.load(Path(folder) / "model.json")  # what evaluate reads
        self.templates = None
        self.by_audio = {clip_audio(i).tobytes(): gt_clip(i) for i in range(N_CLIPS)}

    def synthesize(self, wave, seed=None, template=None, **_):
        pose = self.by_audio[np.asarray(wave, np.float32).tobytes()]
        rel, _ = sk.to_relative(pose)
        kp = sk.to_absolute(rel[:, :2] * self.scale, np.array([640.0, 300.0], np.float32))
        return sk.frames_major(kp), {}


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("eval")
    return {"vae": make_bundle(root / "vae_model", "vae"),
            "bp": make_bundle(root / "bp_model", "bp"),
            "none": make_bundle(root / "plain_model", "none"),
            "speaker": make_speaker(root / "data"), "root": root}


def test_a_model_that_returns_the_ground_truth_scores_zero(world, monkeypatch):
    pytest.importorskip("gesturegen.data.sdt")
    monkeypatch.setattr(ev, "load_model", lambda folder, *_a, **_k: PerfectModel(2.0, folder))
    res = ev.evaluate([str(world["vae"])], world["speaker"], samples=2)
    row = res["rows"][0]
    assert row["l2"] == pytest.approx(0.0, abs=1e-3)  # neck anchor and scale 2.0 vs 1.5 undone
    assert row["lip_sync_error"] == pytest.approx(0.0, abs=1e-5)
    assert row["ftd_mu"] == pytest.approx(0.0, abs=1e-6)
    assert row["sample_diversity"] == pytest.approx(0.0, abs=1e-3)
    gt = res["ground_truth"]
    assert row["bc"] == pytest.approx(gt["bc"]) and row["l1_div"] == pytest.approx(gt["l1_div"])
    assert res["data"]["num_clips"] == N_CLIPS and res["data"]["scale_factor"] == 1.5
    for key, value in gt["motion"].items():  # measured in shoulder widths: the scale drops out
        assert row["motion"][key] == pytest.approx(value, rel=1e-4, abs=1e-6, nan_ok=True), key


def test_evaluate_cli_two_models_table_json_csv(world, tmp_path):
    pytest.importorskip("gesturegen.data.sdt")
    out = tmp_path / "res" / "results.json"
    r = CliRunner().invoke(main, ["--quiet", "evaluate", "--model", str(world["vae"]), "--model",
                                  str(world["none"]), "--data", str(world["speaker"]),
                                  "--samples", "2", "--max-clips", "5", "-o", str(out)])
    assert r.exit_code == 0, r.output
    assert "L2 dist." in r.output and "E_lip" in r.output and "FTD" in r.output
    assert "(ground truth)" in r.output and "FTD extractor: vae_model" in r.output
    res = json.loads(out.read_text())
    assert [x["model"] for x in res["rows"]] == ["vae_model", "plain_model"]
    assert res["data"]["num_clips"] == 5 and len(res["extractor"]["sha256"]) == 64
    for row in res["rows"]:  # random-weight models: every error is strictly above the 0 of
        # the perfect model (test above), so a score of a clip against itself would show here
        assert row["l2"] > 1 and row["lip_sync_error"] > 1e-3 and row["ftd_mu"] > 1e-3
    assert res["rows"][0]["l2"] != res["rows"][1]["l2"]
    assert res["rows"][0]["sample_diversity"] > 0  # templates differ between the 2 samples
    assert res["rows"][1]["sample_diversity"] == pytest.approx(0.0, abs=1e-4)  # no template
    lines = list(csv.DictReader(out.with_suffix(".csv").open()))
    assert [x["model"] for x in lines] == ["vae_model", "plain_model", "(ground truth)"]
    for line, row in zip(lines, res["rows"]):
        for key in ("l2", "lip_sync_error", "ftd_mu"):
            assert float(line[key]) == pytest.approx(row[key], rel=1e-3), key
    check_motion_table(r.output, res, world["speaker"])


def check_motion_table(output, res, speaker):
    """The motion table is printed, and its ground-truth row is realism's summary of the
    evaluated clips, each put back into the 137-point layout by hand."""
    table = output[output.index("motion (gesturegen.realism"):].splitlines()[1:]
    assert table[0].split() == ["measure", "unit", "vae_model", "plain_model", "(ground",
                                "truth)", "Oliver"]
    assert any(x.startswith("speed_mean") and "2.65" in x for x in table)
    gt, audio, _ = ev.load_clips(speaker, "test", 5)  # the 5 clips the command evaluated
    kp = np.zeros(gt.shape[:2] + (137, 3))
    kp[:, :, sk.KEEP_121, :2] = gt
    kp[:, :, sk.KEEP_121, 2] = 1.0
    expected = realism.summarize([realism.measures(k, a) for k, a in zip(kp, audio)])
    got = res["ground_truth"]["motion"]
    assert set(got) == set(expected) and math.isfinite(expected["speed_mean"])
    for key, value in expected.items():
        assert got[key] is None if math.isnan(value) else got[key] == pytest.approx(value), key
    for row in res["rows"]:
        assert set(row["motion"]) == set(expected) and row["motion"]["speed_mean"] >= 0


def test_evaluate_bad_inputs(world, tmp_path):
    pytest.importorskip("gesturegen.data.sdt")
    run = lambda *a: CliRunner().invoke(main, ["--quiet", *a])  # noqa: E731
    r = run("evaluate", "--model", str(tmp_path / "nope"), "--data", str(world["speaker"]))
    assert r.exit_code == 1 and "error:" in r.output
    r = run("evaluate", "--model", str(world["bp"]), "--data", str(world["speaker"]),
            "--template-mode", "gt", "-o", str(tmp_path / "r.json"))
    assert r.exit_code == 1 and "template encoder" in r.output
    r = run("evaluate", "--data", str(world["speaker"]))
    assert r.exit_code == 2  # --model is required
    r = run("templates", str(world["vae"]))
    assert r.exit_code == 2 and "--plot" in r.output
    r = run("templates", str(world["none"]), "--plot", str(tmp_path / "p.png"))
    assert r.exit_code == 1 and "templates.npy" in r.output
    r = run("templates", str(world["bp"]), "--decode", str(tmp_path / "d.png"))
    assert r.exit_code == 1 and "template_decoder.onnx" in r.output


def test_templates_plot_and_decode_sheet(world, tmp_path):
    pytest.importorskip("gesturegen.data.sdt")
    plot, sheet = tmp_path / "t.png", tmp_path / "s.png"
    r = CliRunner().invoke(main, ["templates", str(world["vae"]), "--plot", str(plot), "--data",
                                  str(world["speaker"]), "--decode", str(sheet),
                                  "--directions", "2"])
    assert r.exit_code == 0, r.output
    img = cv2.imread(str(plot))
    assert img.shape == (plots.PANEL[1], 2 * plots.PANEL[0], 3)  # templates + encodings panels
    assert (img != 255).any(axis=2).mean() > 0.005  # something is drawn
    s = cv2.imread(str(sheet))
    assert s.shape[0] == 4 * plots.TILE_HEIGHT  # +PC1, -PC1, +PC2, -PC2
    assert "30 templates" in r.output


def test_pca_and_direction_codes():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 3)) * [5.0, 1.0, 0.1] + [1.0, 2.0, 3.0]
    mean, comps, ratio, std = plots.pca(x, 2)
    assert np.allclose(mean, x.mean(0)) and abs(abs(comps[0, 0]) - 1) < 1e-2
    assert ratio[0] > 0.9 and std[0] == pytest.approx(5.0, rel=0.1)
    codes = plots.direction_codes(x, 2, 3)
    assert codes.shape == (4, 3)
    assert np.allclose((codes[0] + codes[1]) / 2, x.mean(0), atol=1e-5)  # opposite about the mean
    assert np.linalg.norm(codes[0] - codes[1]) == pytest.approx(4 * std[0], rel=1e-5)
    axes = plots.direction_codes(None, 1, 3)
    assert np.allclose(axes, [[2, 0, 0], [-2, 0, 0]])
    with pytest.raises(ValueError):
        plots.pca(x[:1])


def test_result_files_write_nan_as_null(tmp_path):
    res = {"format": ev.RESULT_FORMAT, "version": 1, "extractor": None,
           "data": {"speaker": "s", "split": "test", "num_clips": 2, "available_clips": 2},
           "settings": {"samples": 1, "template_mode": "train"},
           "ground_truth": {"l2": 0.0, "bc": float("nan")},
           "rows": [{"model": "m", "l2": 1.25, "bc": float("nan"), "codes": np.zeros(3)}]}
    j, c = table.write_results(res, tmp_path / "r.json")
    doc = json.loads(j.read_text())
    assert doc["rows"][0]["bc"] is None and "codes" not in doc["rows"][0]
    assert "FTD extractor: none" in table.format_table(res)
    assert list(csv.DictReader(c.open()))[0]["l2"] == "1.25"


def test_cli_modules_never_import_torch():
    code = ("import sys; sys.modules['torch'] = None; import gesturegen.cli.evaluate, "
            "gesturegen.eval.evaluate, gesturegen.eval.plots, gesturegen.metrics; print('ok')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr


def test_line_plot_draws_named_curves(tmp_path):
    x = np.arange(50)
    out = plots.line_plot({"plain": (x, 1 / (x + 1)), "templates": (x, 0.5 / (x + 1))},
                          tmp_path / "c.png", title="loss", log_y=True)
    img = cv2.imread(str(out))
    assert img.shape == (520, 900, 3) and (img != 255).any(axis=2).mean() > 0.01
    with pytest.raises(ValueError, match="no series"):
        plots.line_plot({"one point": ([0], [1])}, tmp_path / "d.png")
