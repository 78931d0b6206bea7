"""ModelConfig: round trip through model.json, version and field checks, bundle loading errors."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from gesturegen.config import FORMAT_VERSION, ModelConfig, default_anchor

TINY = Path(__file__).parent / "fixtures" / "tiny_bundle"


def _cfg(**kw):
    base = dict(name="m", mean=[0.0] * 242, std=[1.0] * 242)
    base.update(kw)
    return ModelConfig(**base)


def test_round_trip_through_json(tmp_path):
    cfg = _cfg(scale_factor=1.5, anchor=(600.0, 310.5), template_kind="vae", template_dim=8,
               num_templates=3, training={"steps": 10}, metrics={"FTD": 1.25})
    cfg.save(tmp_path / "model.json")
    back = ModelConfig.load(tmp_path / "model.json")
    assert back == cfg
    assert back.to_dict() == cfg.to_dict()
    assert json.loads((tmp_path / "model.json").read_text())["format_version"] == FORMAT_VERSION


def test_other_format_version_is_refused_clearly(tmp_path):
    d = _cfg().to_dict()
    d["format_version"] = FORMAT_VERSION + 1
    with pytest.raises(ValueError, match=r"format version .* not supported.*re-export"):
        ModelConfig.from_dict(d)


@pytest.mark.parametrize("change, message", [
    ({"format": "something-else"}, "not a gesturegen model config"),
    ({"stats": {"mean": [0.0] * 10, "std": [1.0] * 242}}, "242"),
    ({"template": {"kind": "weird", "dim": 8}}, "template kind"),
])
def test_bad_fields_name_the_problem(change, message):
    d = _cfg().to_dict()
    d.update(change)
    with pytest.raises(ValueError, match=message):
        ModelConfig.from_dict(d, source="x/model.json")


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ValueError, match="no model config"):
        ModelConfig.load(tmp_path / "model.json")
    (tmp_path / "model.json").write_text("{not json")
    with pytest.raises(ValueError, match="not valid JSON"):
        ModelConfig.load(tmp_path / "model.json")


def test_default_anchor_centres_the_mean_pose():
    mean = np.zeros((2, 121))
    mean[0, :] = np.linspace(-100, 100, 121)
    mean[1, :] = np.linspace(-200, 100, 121)
    ax, ay = default_anchor(mean, 1.0, (1280, 720))
    assert ax == 640 and ay == 360 + 50


def test_load_model_errors_say_what_is_wrong(tmp_path):
    from gesturegen.runtime import load_model

    with pytest.raises(ValueError, match="known:"):
        load_model("no-such-model")
    bundle = tmp_path / "b"
    shutil.copytree(TINY, bundle)
    (bundle / "template_encoder.onnx").unlink()
    with pytest.raises(ValueError, match="missing template_encoder.onnx"):
        load_model(bundle)
    d = json.loads((TINY / "model.json").read_text())
    d["format_version"] = 99
    shutil.copy(TINY / "template_encoder.onnx", bundle)
    (bundle / "model.json").write_text(json.dumps(d))
    with pytest.raises(ValueError, match="version 99"):
        load_model(bundle)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="not a model bundle"):
        load_model(empty)


def test_model_card_lists_the_facts():
    from gesturegen.card import model_card

    cfg = _cfg(name="card", training={"recipe": "sdt-bp", "steps": 5000, "nested": {"x": 1}},
               metrics={"FTD": 12.345678}, export={"parity": {"max_abs_diff": [1e-6, 3e-5]}})
    text = model_card(cfg, {"generator.onnx": 2_000_000, "model.json": 9000})
    assert text.startswith("# Model card: card")
    for needle in ("| training: steps | 5000 |", "| metric: FTD | 12.35 |", "2.0 MB",
                   "max abs diff 3.0e-05", "generator.onnx, model.json"):
        assert needle in text
    assert "| training: nested x | 1 |" in text  # nested entries flat, never a dict's repr
    assert f"| template | {cfg.template_kind}, dim {cfg.template_dim}" in text
    assert f"seeds: {cfg.seed_sampling} |" in text
    assert "{" not in text
