"""import-sdt: a checkpoint in the reference's key layout, made here, becomes a working bundle."""

from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

torch = pytest.importorskip("torch")

from gesturegen import audio  # noqa: E402
from gesturegen.cli import main  # noqa: E402
from gesturegen.eval.evaluate import pick_extractor  # noqa: E402
from gesturegen.runtime import load_model  # noqa: E402
from gesturegen.train import build_generator, build_template_vae  # noqa: E402
from gesturegen.train.import_sdt import (generator_from_state, load_state_dict,  # noqa: E402
                                         parse_speakers_stat, speaker_stats, vae_from_state)

DIM = 8


def _numbers(rng, n, scale):
    return ", ".join(repr(float(v)) for v in rng.normal(0, scale, n))


def _stats_file(path: Path) -> Path:
    rng = np.random.default_rng(3)
    body = ["import numpy as np", "", ""]
    for table in ("SPEAKERS_STAT_121", "SPEAKERS_STAT_121_parted"):
        body.append(f"{table} = {{")
        for spk, scale in (("oliver", 0.95), ("tiny_guy", 1.25)):
            std = ", ".join(repr(float(v)) for v in rng.uniform(2, 9, 242))
            body.append(f"    '{spk}': {{\n        'scale_factor': {scale},\n"
                        f"        'mean': np.array([\n            {_numbers(rng, 242, 40)},\n"
                        f"            ]),\n        'std': np.array([{std}]),\n        }},")
        body.append("}\n")
    path.write_text("\n".join(body))
    return path


def _reference_ckpts(tmp_path):
    torch.manual_seed(1)
    gen = build_generator("tiny", template_dim=DIM).eval()
    vae = build_template_vae("tiny", code_dim=DIM).eval()
    codes = torch.randn(30, DIM)
    sd = {f"module.netG.{k}": v for k, v in gen.state_dict().items()}
    sd["module.clips_code"] = codes
    sd.update({f"module.pose_encoder.{k}": v for k, v in vae.encoder.state_dict().items()})
    bp = tmp_path / "sdt_bp.pth"
    torch.save({"model_state_dict": sd, "epoch": 3, "step": 1234}, bp)
    ae = {f"module.ae.{k}": v for k, v in vae.state_dict().items()}
    ae["module.clip_code_mu"] = torch.randn(25, DIM)
    ae["module.clip_code_logvar"] = torch.zeros(25, DIM)
    v = tmp_path / "pose2pose.pth"
    torch.save({"model_state_dict": ae, "epoch": 1, "step": 10}, v)
    sdt_vae = tmp_path / "sdt_vae.pth"  # SDT-VAE: external templates, none in the checkpoint
    torch.save({"model_state_dict": {k: t for k, t in sd.items() if "clips_code" not in k}},
               sdt_vae)
    return gen, vae, codes, ae["module.clip_code_mu"], bp, v, sdt_vae


def test_speakers_stat_is_parsed_not_executed(tmp_path):
    stats = _stats_file(tmp_path / "speakers_stat.py")
    tables = parse_speakers_stat(stats)
    assert set(tables) == {"SPEAKERS_STAT_121", "SPEAKERS_STAT_121_parted"}
    st = speaker_stats(stats, "tiny_guy")
    assert len(st["mean"]) == 242 and st["scale_factor"] == 1.25
    with pytest.raises(ValueError, match="known: oliver, tiny_guy"):
        speaker_stats(stats, "nobody")
    evil = tmp_path / "evil.py"
    marker = tmp_path / "pwned"
    evil.write_text(f"SPEAKERS_STAT_121_parted = {{'x': __import__('os').mkdir({str(marker)!r})}}")
    with pytest.raises(ValueError, match="unsupported expression"):
        parse_speakers_stat(evil)
    assert not marker.exists()


def test_bp_checkpoint_maps_onto_the_generator(tmp_path):
    """Key mapping alone (no export): weights, templates and the carried pose encoder."""
    gen, vae, codes, mu, bp, vae_ckpt, sdt_vae = _reference_ckpts(tmp_path)
    got, templates = generator_from_state(load_state_dict(bp), bp)
    assert got.preset == "tiny" and got.template_dim == DIM
    for (k, a), (k2, b) in zip(gen.state_dict().items(), got.state_dict().items()):
        assert k == k2 and torch.equal(a, b)
    assert np.array_equal(templates, codes.numpy())
    enc, none, has_decoder = vae_from_state(load_state_dict(bp), bp, DIM)
    assert none is None and not has_decoder
    assert all(torch.equal(a, b) for a, b in zip(vae.encoder.state_dict().values(),
                                                 enc.encoder.state_dict().values()))
    _, no_templates = generator_from_state(load_state_dict(sdt_vae), sdt_vae)
    assert no_templates is None
    full, vae_templates, has_decoder = vae_from_state(load_state_dict(vae_ckpt), vae_ckpt, DIM)
    assert has_decoder and np.array_equal(vae_templates, mu.numpy())


def test_import_bp_bundle_matches_torch(tmp_path):
    """One full import (the slow part: ONNX export); the VAE variants are checked above."""
    gen, vae, codes, _, bp, _, _ = _reference_ckpts(tmp_path)
    stats = _stats_file(tmp_path / "speakers_stat.py")
    out = tmp_path / "bundle"
    res = CliRunner().invoke(main, ["import-sdt", str(bp), "--speaker", "tiny_guy",
                                    "--stats", str(stats), "-o", str(out)])
    assert res.exit_code == 0, res.output
    model = load_model(out)
    cfg = model.config
    st = speaker_stats(stats, "tiny_guy")
    assert cfg.template_kind == "bp" and cfg.template_dim == DIM and cfg.preset == "tiny"
    assert np.allclose(cfg.mean, st["mean"]) and cfg.scale_factor == 1.25 and cfg.hierarchical
    assert np.allclose(model.templates, codes.numpy())
    # The FGD encoder the checkpoint carries does not map into the BP templates: it is no
    # template encoder, only FTD's feature extractor (ftd_encoder.onnx, hashed, recorded).
    assert not (out / "template_encoder.onnx").exists()
    assert not (out / "template_decoder.onnx").exists()
    assert (out / "ftd_encoder.onnx").is_file() and "ftd_encoder.onnx" in cfg.files
    assert cfg.export["ftd_encoder"]["code_dim"] == DIM
    assert cfg.export["ftd_encoder"]["parity_max_abs_diff"] <= 1e-4
    extractor = pick_extractor([out])
    assert extractor.info["file"] == "ftd_encoder.onnx"
    codes_mu, codes_lv = extractor.encode(np.random.default_rng(1).normal(0, 30, (3, 64, 121, 2)))
    assert codes_mu.shape == codes_lv.shape == (3, DIM) and np.isfinite(codes_mu).all()
    assert "exporting the generator" in res.output  # the slow stage is announced
    mu = codes
    # The bundle computes what the reference generator computes on the same mel.
    n = 70001
    wave = np.random.default_rng(0).standard_normal(n).astype(np.float32) * 0.1
    frames = audio.num_frames(n)
    mel = audio.mel_spectrogram(wave[:frames * 16000 // 15])
    with torch.no_grad():
        ref = gen(torch.from_numpy(mel)[None], frames, mu[5:6]).numpy()[0]
    got = model._run(wave, frames, model.templates[5])  # one pass: the raw graph
    assert got.shape == ref.shape == (frames, 2, 121)
    assert np.abs(got - ref).max() <= 1e-4
    kp, meta = model.synthesize(wave, template_index=5)
    assert kp.shape == (frames, 137, 3) and meta["model"]["name"] == "sdt-tiny_guy"
    with pytest.raises(ValueError, match="needs a VAE model"):
        model.synthesize(wave, template_from=kp.repeat(2, axis=0))


def test_import_errors(tmp_path):
    stats = _stats_file(tmp_path / "speakers_stat.py")
    junk = tmp_path / "junk.pth"
    junk.write_bytes(b"not a checkpoint")
    wrong = tmp_path / "wrong.pth"
    torch.save({"model_state_dict": {"module.something.weight": torch.zeros(3)}}, wrong)
    for ckpt, text in ((junk, "not a readable torch checkpoint"),
                       (wrong, "no generator weights"),
                       (tmp_path / "missing.pth", "not found")):
        res = CliRunner().invoke(main, ["import-sdt", str(ckpt), "--speaker", "oliver",
                                        "--stats", str(stats), "-o", str(tmp_path / "b")])
        assert res.exit_code == 1 and text in res.output, res.output
    assert not (tmp_path / "b").exists()


def _import(tmp_path, ckpt, *extra):
    stats = _stats_file(tmp_path / "speakers_stat.py")
    return CliRunner().invoke(main, ["import-sdt", str(ckpt), "--speaker", "oliver",
                                     "--stats", str(stats), "-o", str(tmp_path / "b"), *extra])


def test_mismatched_checkpoints_are_refused_with_the_reason(tmp_path):
    """Refusals come before the ONNX export, so these cost a fraction of a second each."""
    _, _, _, _, bp, pose2pose, sdt_vae = _reference_ckpts(tmp_path)
    for ckpt, extra, text in (
            (sdt_vae, [], "an SDT-VAE checkpoint"),
            (bp, ["--vae", str(pose2pose)], "an SDT-BP checkpoint"),
            (sdt_vae, ["--vae", str(bp)], "a voice2pose checkpoint")):
        res = _import(tmp_path, ckpt, *extra)
        assert res.exit_code == 1 and text in res.output, res.output
    assert not (tmp_path / "b").exists()


def test_import_error_messages_are_short_and_name_the_file(tmp_path):
    _, _, _, _, bp, _, _ = _reference_ckpts(tmp_path)
    junk = tmp_path / "random.pth"
    junk.write_bytes(np.random.default_rng(0).bytes(4096))
    res = _import(tmp_path, junk)
    assert res.exit_code == 1 and "random.pth: not a readable torch checkpoint" in res.output
    assert len(res.output) < 300 and "weights_only" not in res.output
    assert "Warning" not in res.output  # torch's pickle notices stay out of stderr
    binary = tmp_path / "stats.bin"
    binary.write_bytes(b"\xff\xfe\x00\x81" * 50)
    res = CliRunner().invoke(main, ["import-sdt", str(bp), "--speaker", "oliver",
                                    "--stats", str(binary), "-o", str(tmp_path / "b")])
    assert res.exit_code == 1 and "stats.bin: not a text file" in res.output
    taken = tmp_path / "taken"
    taken.mkdir()
    (taken / "notes.txt").write_text("mine")
    res = CliRunner().invoke(main, ["import-sdt", str(tmp_path / "missing.pth"), "--speaker",
                                    "x", "--stats", str(binary), "-o", str(taken)])
    assert res.exit_code == 1 and "is not a model bundle" in res.output  # before any loading
    assert (taken / "notes.txt").read_text() == "mine"


def test_pose_form_from_config_or_checkpoint(tmp_path):
    from gesturegen.train.import_sdt import _pose_form

    sdt = build_generator("tiny", template_dim=DIM)
    s2g = build_generator("tiny", norm="BN", template=None)
    assert _pose_form(None, None, sdt)[0] is True
    assert _pose_form(None, None, s2g)[0] is False  # the reference's S2G config: global poses
    yaml = tmp_path / "voice2pose_s2g.yaml"
    yaml.write_text("DATASET:\n  NAME: 'GestureDataset'\n  HIERARCHICAL_POSE: False\n")
    assert _pose_form(None, yaml, sdt) == (False, "from voice2pose_s2g.yaml")
    assert _pose_form(False, yaml, sdt)[0] is False
    with pytest.raises(ValueError, match="HIERARCHICAL_POSE: False"):
        _pose_form(True, yaml, sdt)
    plain = tmp_path / "voice2pose_sdt_bp.yaml"
    plain.write_text("PIPELINE_TYPE: 'Voice2Pose'\n")
    assert _pose_form(None, plain, s2g)[0] is True  # the reference default when unsaid
