"""Build the tiny test bundle (tiny preset, random weights, made-up stats) for torch-free tests.

    python tests/make_tiny_model.py [OUT_DIR]     # default: tests/fixtures/tiny_bundle

The bundle is committed so runtime tests run without torch; rerun this after a change to
the bundle format or the models.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
DEFAULT_OUT = HERE / "fixtures" / "tiny_bundle"
TEMPLATE_DIM = 8  # small, so the committed files stay tiny
NUM_TEMPLATES = 20


def fake_stats(hierarchical: bool = True) -> tuple[list, list]:
    """A plausible neck-relative mean pose (stored px) and std, (2, 121) flattened to 242."""
    rng = np.random.default_rng(7)
    xy = np.zeros((2, 121))
    body = {0: (0, -100), 1: (-80, 0), 2: (-100, 100), 3: (-60, 180), 4: (80, 0),
            5: (100, 100), 6: (60, 180), 7: (-15, -115), 8: (15, -115)}
    for i, p in body.items():
        xy[:, i] = p
    ang = np.linspace(0, 2 * np.pi, 70, endpoint=False)
    xy[:, 9:79] = np.stack([40 * np.cos(ang), 50 * np.sin(ang)])  # face around the nose tip
    xy[:, 79:121] = rng.uniform(-20, 20, (2, 42))  # fingers around the wrists
    std = np.full((2, 121), 8.0)
    std[:, 9:79] = 3.0
    if hierarchical:
        xy[:, 39] = (0, -95)  # the head root keeps a global position
    else:
        xy[:, 9:79] += np.array([[0], [-95]])
        xy[:, 79:100] += xy[:, [6]]
        xy[:, 100:121] += xy[:, [3]]
    return xy.reshape(-1).tolist(), std.reshape(-1).tolist()


def build(out_dir=DEFAULT_OUT, preset: str = "tiny", template_dim: int = TEMPLATE_DIM,
          with_vae: bool = True, check: bool = True, name: str = "tiny", seed: int = 0):
    """Random-weight generator (+ VAE) -> bundle at out_dir; returns (generator, vae, report)."""
    import torch

    from gesturegen.config import ModelConfig, default_anchor
    from gesturegen.skeleton import to_global
    from gesturegen.train import build_generator, build_template_vae
    from gesturegen.train.export import write_bundle

    torch.manual_seed(seed)
    gen = build_generator(preset, template_dim=template_dim).eval()
    vae = build_template_vae(preset, code_dim=template_dim).eval() if with_vae else None
    mean, std = fake_stats()
    scale = 1.2
    anchor = default_anchor(to_global(np.asarray(mean, np.float32).reshape(2, 121)), scale)
    cfg = ModelConfig(name=name, mean=mean, std=std, scale_factor=scale, hierarchical=True,
                      anchor=anchor, template_kind="vae" if with_vae else "bp",
                      template_dim=template_dim, preset=preset,
                      description="random weights for tests; gestures mean nothing",
                      training={"data": "none (random weights)", "steps": 0})
    templates = np.random.default_rng(seed).standard_normal((NUM_TEMPLATES, template_dim))
    report = write_bundle(out_dir, gen, cfg, vae=vae, templates=templates, check=check)
    return gen, vae, report


if __name__ == "__main__":
    out = Path(sys.argv[1]) if len(sys.argv) > 1 else DEFAULT_OUT
    _, _, rep = build(out)
    size = sum(p.stat().st_size for p in out.iterdir())
    print(f"wrote {out} ({size / 1024:.0f} KiB); parity max abs diff "
          f"{max(rep['parity']['max_abs_diff']):.2e}")
