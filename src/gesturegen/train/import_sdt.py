"""Convert the paper's released checkpoints (reference `model_state_dict`) into a model bundle.

Reference layout (its trainer saves `{'model_state_dict': model.state_dict(), ...}` of a
DataParallel model, hence the `module.` prefix):

    voice2pose (SDT-BP / SDT-VAE)    module.netG.*            the generator
                                     module.clips_code (N, D) BP templates (absent for VAE)
                                     module.pose_encoder.*    the FGD encoder (VAE encoder)
    pose2pose (template VAE)         module.ae.encoder.*, module.ae.decoder.*
                                     module.clip_code_mu (N, D)  the VAE templates

Speaker statistics come from the reference's `core/datasets/speakers_stat.py`, parsed with
`ast` (never executed): SPEAKERS_STAT_121_parted[speaker] for the hierarchical pose form
(the reference default), SPEAKERS_STAT_121[speaker] for the global one.
"""

from __future__ import annotations

import ast
import os
import re
import warnings
from pathlib import Path

import numpy as np
import torch

from gesturegen.config import ModelConfig, default_anchor
from gesturegen.skeleton import to_global
from gesturegen.train.export import write_bundle
from gesturegen.train.models import PRESETS, build_generator, build_template_vae

GEN_PREFIXES = ("module.netG.", "netG.")
VAE_PREFIXES = ("module.ae.", "ae.")
ENCODER_PREFIXES = ("module.pose_encoder.", "pose_encoder.")
FIRST_CONV = "audio_encoder.specgram_encoder_2d.0.0.conv.weight"
E0_CONV = "unet.e0.conv.weight"
ENCODER_FIRST_CONV = "blocks.0.conv.weight"
ERROR_CHARS = 200  # characters of a library's error quoted in ours


# -- speakers_stat.py -------------------------------------------------------------------------

def _literal(node, source: str):
    """Evaluate numbers, lists, dicts and np.array([...]) calls; refuse anything else."""
    if isinstance(node, ast.Constant) and isinstance(node.value, (int, float, str)):
        return node.value
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
        value = _literal(node.operand, source)
        if not isinstance(value, (int, float)):
            raise ValueError(f"{source}:{node.lineno}: sign on a non-number")
        return -value if isinstance(node.op, ast.USub) else value
    if isinstance(node, (ast.List, ast.Tuple)):
        return [_literal(e, source) for e in node.elts]
    if isinstance(node, ast.Dict):
        return {_literal(k, source): _literal(v, source) for k, v in zip(node.keys, node.values)}
    if isinstance(node, ast.Call) and _is_array_call(node.func) and len(node.args) == 1:
        return np.asarray(_literal(node.args[0], source), dtype=np.float64)
    raise ValueError(f"{source}:{getattr(node, 'lineno', '?')}: unsupported expression "
                     f"{type(node).__name__} in speaker statistics (only literals and "
                     f"np.array([...]) are read)")


def _is_array_call(func) -> bool:
    if isinstance(func, ast.Attribute) and func.attr in ("array", "asarray"):
        return isinstance(func.value, ast.Name) and func.value.id in ("np", "numpy")
    return isinstance(func, ast.Name) and func.id in ("array", "asarray")


def parse_speakers_stat(path) -> dict:
    """{'SPEAKERS_STAT_121': {speaker: {...}}, 'SPEAKERS_STAT_121_parted': {...}} from the file."""
    path = Path(path)
    try:
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    except FileNotFoundError as e:
        raise ValueError(f"{path}: speaker statistics file not found") from e
    except UnicodeDecodeError as e:
        raise ValueError(f"{path}: not a text file; give the reference's "
                         f"core/datasets/speakers_stat.py") from e
    except SyntaxError as e:
        raise ValueError(f"{path}: not valid Python ({e.msg}, line {e.lineno})") from e
    except (RecursionError, MemoryError) as e:  # hostile nesting: the parser gives up
        raise ValueError(f"{path}: nested too deeply to be a statistics table; give the "
                         f"reference's core/datasets/speakers_stat.py") from e
    tables = {}
    for node in tree.body:
        if isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(
                node.targets[0], ast.Name) and node.targets[0].id.startswith("SPEAKERS_STAT"):
            try:
                tables[node.targets[0].id] = _literal(node.value, str(path))
            except (RecursionError, MemoryError) as e:
                raise ValueError(f"{path}: nested too deeply to be a statistics table") from e
    if not tables:
        raise ValueError(f"{path}: no SPEAKERS_STAT_* tables found; give the reference's "
                         f"core/datasets/speakers_stat.py")
    return tables


def speaker_stats(path, speaker: str, hierarchical: bool = True) -> dict:
    """mean (242,), std (242,), scale_factor of one speaker."""
    table_name = "SPEAKERS_STAT_121_parted" if hierarchical else "SPEAKERS_STAT_121"
    tables = parse_speakers_stat(path)
    if table_name not in tables:
        raise ValueError(f"{path}: has no {table_name} table (found {', '.join(tables)})")
    table = tables[table_name]
    if speaker not in table:
        raise ValueError(f"{path}: no speaker {speaker!r} in {table_name}; known: "
                         f"{', '.join(sorted(table))}")
    entry = table[speaker]
    try:
        mean = np.asarray(entry["mean"], dtype=np.float64).reshape(-1)
        std = np.asarray(entry["std"], dtype=np.float64).reshape(-1)
        scale = float(np.asarray(entry["scale_factor"]).reshape(-1)[0])
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"{path}: {table_name}[{speaker!r}] lacks mean/std/scale_factor") from e
    if mean.size != 242 or std.size != 242:
        raise ValueError(f"{path}: {table_name}[{speaker!r}] mean/std must have 242 values, "
                         f"got {mean.size}/{std.size}")
    return {"mean": mean.tolist(), "std": std.tolist(), "scale_factor": scale}


# -- checkpoints ------------------------------------------------------------------------------

def load_state_dict(path) -> dict:
    """The reference checkpoint's `model_state_dict` (or a bare state dict), tensors only."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: checkpoint not found" if not path.exists() else
                         f"{path}: is not a file; give the reference's .pth checkpoint")
    try:
        with warnings.catch_warnings():  # torch's pickle notices mean nothing to a user here
            warnings.simplefilter("ignore")
            ckpt = torch.load(os.fspath(path), map_location="cpu", weights_only=True)
    except Exception as e:  # unpickling errors come in many types
        raise ValueError(f"{path}: not a readable torch checkpoint ({_torch_reason(e)})") from e
    state = ckpt.get("model_state_dict", ckpt) if isinstance(ckpt, dict) else None
    if not isinstance(state, dict) or not all(torch.is_tensor(v) for v in state.values()):
        raise ValueError(f"{path}: holds no model_state_dict of tensors")
    return state


def _torch_reason(e: Exception) -> str:
    """The cause inside torch.load's error, without its paragraphs of weights_only advice."""
    text = str(e).strip()
    marker = "WeightsUnpickler error:"
    if marker in text:  # the advice comes first, the cause after the marker
        cause = next((line.strip() for line in text.split(marker, 1)[1].splitlines()
                      if line.strip()), "")
        return f"pickled data other than tensors: {cause}"[:ERROR_CHARS]
    first = (text.splitlines() or [type(e).__name__])[0]
    return first.split(". ")[0][:ERROR_CHARS]


def pose_form_from_config(path) -> bool:
    """DATASET.HIERARCHICAL_POSE of a reference config (.yaml) -> hierarchical?, read as text."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not a readable config file ({e})") from e
    match = re.search(r"^\s*HIERARCHICAL_POSE:\s*(\w+)", text, flags=re.MULTILINE)
    if match is None:
        return True  # the reference's configs/default.py: _C.DATASET.HIERARCHICAL_POSE = True
    value = match[1].lower()
    if value not in ("true", "false"):
        raise ValueError(f"{path}: HIERARCHICAL_POSE is {match[1]!r}, expected True or False")
    return value == "true"


def _pose_form(hierarchical, config, gen) -> tuple[bool, str]:
    """The pose form: the user's flag, the reference config, else read off the checkpoint."""
    from_config = None if config is None else pose_form_from_config(config)
    if hierarchical is not None:
        if from_config is not None and from_config != hierarchical:
            raise ValueError(f"{config}: says HIERARCHICAL_POSE: {from_config}, but "
                             f"{'--hierarchical' if hierarchical else '--global-pose'} was "
                             f"given; leave the flag out")
        return hierarchical, "given"
    if from_config is not None:
        return from_config, f"from {Path(config).name}"
    if not gen.template_dim and gen.norm == "BN":  # the reference's voice2pose_s2g.yaml
        return False, "inferred: a template-free BN generator is the reference's S2G config"
    return True, "inferred: the reference's default"


def _strip(state: dict, prefixes) -> dict:
    out = {}
    for key, value in state.items():
        for prefix in prefixes:
            if key.startswith(prefix):
                out[key[len(prefix):]] = value
                break
    return out


def _preset_of(channels: int, base: int, what: str) -> str:
    for name, preset in PRESETS.items():
        if preset.ch(base) == channels:
            return name
    raise ValueError(f"{what} has {channels} channels where a preset has "
                     f"{', '.join(str(p.ch(base)) for p in PRESETS.values())}")


def _norm_of(weights: dict, default: str) -> str:
    return "BN" if any(k.endswith("norm.running_mean") for k in weights) else default


def generator_from_state(state: dict, path) -> tuple:
    """Rebuild the generator from a voice2pose state dict -> (generator, templates or None)."""
    weights = _strip(state, GEN_PREFIXES)
    if FIRST_CONV not in weights or E0_CONV not in weights:
        raise ValueError(f"{path}: no generator weights (module.netG.*); is this a voice2pose "
                         f"checkpoint?")
    preset = _preset_of(weights[FIRST_CONV].shape[0], 64, f"{path}: the first audio conv")
    c256 = PRESETS[preset].ch(256)
    dim = int(weights[E0_CONV].shape[1]) - c256
    codes = next((v for k, v in state.items() if k.split(".")[-1] == "clips_code"), None)
    if codes is not None and codes.dim() == 3:
        raise ValueError(f"{path}: frame-wise templates (N, D, F) are not supported")
    gen = build_generator(preset, template_dim=max(dim, 1), norm=_norm_of(weights, "IN*"),
                          template="clip" if dim > 0 else None)
    try:
        gen.load_state_dict(weights)
    except RuntimeError as e:
        raise ValueError(f"{path}: generator weights do not fit the {preset} preset "
                         f"({str(e).splitlines()[0]})") from e
    return gen.eval(), None if codes is None else codes.float().numpy()


def vae_from_state(state: dict, path, dim: int) -> tuple:
    """(TemplateVAE, templates or None, has_decoder) from a pose2pose state dict, or from the
    pose encoder a voice2pose checkpoint carries."""
    weights = _strip(state, VAE_PREFIXES)
    has_decoder = any(k.startswith("decoder.") for k in weights)
    if not weights:
        enc = _strip(state, ENCODER_PREFIXES)
        weights = {f"encoder.{k}": v for k, v in enc.items()}
    key = f"encoder.{ENCODER_FIRST_CONV}"
    if key not in weights:
        raise ValueError(f"{path}: no template VAE weights (module.ae.* or module.pose_encoder.*)")
    preset = _preset_of(weights[key].shape[0], 256, f"{path}: the pose encoder")
    vae = build_template_vae(preset, norm=_norm_of(weights, "BN"), code_dim=dim)
    missing, unexpected = vae.load_state_dict(weights, strict=False)
    bad = [k for k in missing if has_decoder or k.startswith("encoder.")]
    if bad or unexpected:
        raise ValueError(f"{path}: VAE weights do not fit the {preset} preset with code "
                         f"dim {dim} (missing {bad[:3]}, unexpected {unexpected[:3]})")
    mu = state.get("module.clip_code_mu", state.get("clip_code_mu"))
    return vae.eval(), None if mu is None else mu.float().numpy(), has_decoder


def ftd_encoder_from_state(state: dict, path):
    """The FGD pose encoder a voice2pose checkpoint carries (module.pose_encoder.*), as an
    encoder-only TemplateVAE of its own code size; None when the checkpoint has none."""
    enc = _strip(state, ENCODER_PREFIXES)
    last = sorted((k for k in enc if k.startswith("blocks.") and k.endswith(".conv.weight")),
                  key=lambda k: int(k.split(".")[1]))
    if ENCODER_FIRST_CONV not in enc or not last:
        return None
    dim = int(enc[last[-1]].shape[0]) // 2  # mu and logvar interleave in the last conv
    vae, _, _ = vae_from_state({f"module.pose_encoder.{k}": v for k, v in enc.items()}, path,
                               dim)
    return vae


def _templates_and_vae(state, ckpt, vae_ckpt, gen, templates) -> tuple:
    """(templates, template VAE or None, has_decoder), refusing checkpoint mixes that would
    label a bundle with the wrong template space."""
    dim = gen.template_dim
    if not dim:
        if vae_ckpt is not None:
            raise ValueError(f"{ckpt}: the generator takes no template, so --vae has no use; "
                             f"leave it out")
        return None, None, False
    if templates is not None:
        if vae_ckpt is not None:
            raise ValueError(f"{ckpt}: an SDT-BP checkpoint (its templates, module.clips_code, "
                             f"were learned by back-propagation); a --vae encoder would map "
                             f"examples into another space, so leave --vae out")
        # The carried pose encoder is the FGD feature extractor, not an encoder into these
        # templates: it travels as ftd_encoder.onnx, never as the template encoder (that
        # would make --template-from quietly wrong).
        return templates, None, False
    if vae_ckpt is None:
        raise ValueError(f"{ckpt}: an SDT-VAE checkpoint (template-conditioned, no learned "
                         f"templates inside); give the pose2pose checkpoint it was trained "
                         f"with as --vae: its mu of each training clip are the templates")
    vae_state = load_state_dict(vae_ckpt)
    if not any(k.startswith(VAE_PREFIXES) for k in vae_state):
        what = ("a voice2pose checkpoint (generator weights)" if _strip(vae_state, GEN_PREFIXES)
                else "not a template VAE checkpoint")
        raise ValueError(f"--vae {vae_ckpt}: {what}; --vae takes the reference's pose2pose "
                         f"checkpoint (module.ae.*)")
    vae, vae_templates, has_decoder = vae_from_state(vae_state, vae_ckpt, dim)
    if vae_templates is None:
        raise ValueError(f"--vae {vae_ckpt}: holds no clip_code_mu, the templates an SDT-VAE "
                         f"generator needs")
    return vae_templates, vae, has_decoder


def import_sdt(ckpt, speaker: str, stats, out_dir, vae_ckpt=None, hierarchical=None,
               name: str | None = None, quantize: str = "none", force: bool = False,
               config=None) -> dict:
    """Reference checkpoint(s) + speakers_stat.py -> model bundle at out_dir; the report.

    `hierarchical` None reads the pose form from `config` (the reference's .yaml) or, without
    one, from the checkpoint (a template-free BN generator is the S2G config: global form).
    """
    state = load_state_dict(ckpt)
    gen, templates = generator_from_state(state, ckpt)
    hierarchical, form_source = _pose_form(hierarchical, config, gen)
    st = speaker_stats(stats, speaker, hierarchical)
    templates, vae, has_decoder = _templates_and_vae(state, ckpt, vae_ckpt, gen, templates)
    dim = gen.template_dim
    kind = "none" if not dim else ("vae" if vae is not None else "bp")
    mean = np.asarray(st["mean"], dtype=np.float32).reshape(2, 121)
    anchor = default_anchor(to_global(mean) if hierarchical else mean, st["scale_factor"])
    cfg = ModelConfig(
        name=name or f"sdt-{speaker}", mean=st["mean"], std=st["std"],
        scale_factor=st["scale_factor"], hierarchical=hierarchical, anchor=anchor,
        template_kind=kind, template_dim=dim or 0, preset=gen.preset, norm=gen.norm,
        description=f"imported from the reference implementation's checkpoint "
                    f"{Path(ckpt).name} (speaker {speaker})",
        training={"source": "reference checkpoint", "checkpoint": Path(ckpt).name,
                  "vae_checkpoint": Path(vae_ckpt).name if vae_ckpt else None,
                  "speaker": speaker,
                  "pose_form": f"{'hierarchical' if hierarchical else 'global'} "
                               f"({form_source})"})
    # A VAE bundle's template encoder gives FTD; any other keeps the carried FGD encoder.
    ftd = ftd_encoder_from_state(state, ckpt) if kind != "vae" else None
    return write_bundle(out_dir, gen, cfg, vae=vae, templates=templates, quantize=quantize,
                        force=force, vae_decoder=has_decoder, ftd_encoder=ftd)
