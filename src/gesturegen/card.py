"""A bundle's README.md: the facts model.json holds, as a model card to complete."""

from __future__ import annotations

from gesturegen.config import ModelConfig


def template_summary(cfg: ModelConfig) -> str:
    """'vae, dim 32, 2400 learned, seeds: learned' (or 'none'), for the card and `info`."""
    if cfg.template_kind == "none":
        return "none"
    return (f"{cfg.template_kind}, dim {cfg.template_dim}, {cfg.num_templates} learned, "
            f"seeds: {cfg.seed_sampling}")


def model_card(cfg: ModelConfig, sizes: dict | None = None) -> str:
    """README.md of a bundle: the facts model.json holds, as a model card to complete."""
    t = cfg.training or {}
    size = sum((sizes or {}).values())
    rows = [("name", cfg.name), ("preset", cfg.preset), ("norm", cfg.norm),
            ("template", template_summary(cfg)),
            ("pose form", "hierarchical" if cfg.hierarchical else "global"),
            ("weights", cfg.quantize if cfg.quantize != "none" else "fp32"),
            ("size on disk", f"{size / 1e6:.1f} MB" if sizes else "?")]
    for k, v in t.items():  # nested entries (a discriminator, the run it started from) flat
        items = v.items() if isinstance(v, dict) else [("", v)]
        rows += [(f"training: {k} {kk}".rstrip(), vv) for kk, vv in items
                 if vv is not None and not isinstance(vv, (dict, list))]
    rows += [(f"metric: {k}", f"{v:.4g}" if isinstance(v, float) else v)
             for k, v in (cfg.metrics or {}).items() if not isinstance(v, (dict, list))]
    q = (cfg.export or {}).get("quantization")
    if q:
        rows.append(("quantization error", f"{q['mean_px']:.3f} px mean, {q['max_px']:.2f} px "
                                           f"max vs fp32 at {cfg.canvas[0]}x{cfg.canvas[1]}"))
    parity = (cfg.export or {}).get("parity") or {}
    if parity.get("max_abs_diff"):
        rows.append(("export parity", f"max abs diff {max(parity['max_abs_diff']):.1e} "
                                      f"(onnxruntime vs torch, normalized poses)"))
    if "sample_max_abs_px" in parity:
        rows.append(("export parity", f"one step {parity['step_max_abs_diff']:.1e}; seeded "
                                      f"{parity['sample_frames']}-frame sample "
                                      f"{parity['sample_max_abs_px']:.1e} px"))
    table = "\n".join(f"| {k} | {v} |" for k, v in rows)
    return (f"# Model card: {cfg.name}\n\n{cfg.description or ''}\n\n| | |\n|---|---|\n"
            f"{table}\n\nFiles: " + ", ".join(sorted(sizes or {})) + ".\n")
