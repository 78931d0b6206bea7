"""Record each file's sha256 in the model.json of a bundle exported before hashes were.

    python tests/hash_bundle.py [BUNDLE ...]   # default: the tiny test bundle and the default model

`gesturegen export` records them itself; this is for bundles already committed.
"""

from __future__ import annotations

import sys
from pathlib import Path

from gesturegen.config import CONFIG_FILE, ModelConfig, bundle_hashes

HERE = Path(__file__).parent
DEFAULT_BUNDLES = (HERE / "fixtures" / "tiny_bundle",
                   HERE.parent / "src" / "gesturegen" / "models" / "default")


def record(folder) -> dict:
    """Rewrite folder/model.json with the sha256 of each bundle file; return them."""
    folder = Path(folder)
    cfg = ModelConfig.load(folder / CONFIG_FILE)
    cfg.files = bundle_hashes(folder)
    cfg.save(folder / CONFIG_FILE)
    return cfg.files


if __name__ == "__main__":
    for bundle in sys.argv[1:] or DEFAULT_BUNDLES:
        print(f"{bundle}: {', '.join(sorted(record(bundle)))}")
