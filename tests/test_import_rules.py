"""The layering holds in src/ (read with ast, function-local imports included), and the
checker itself sees a violation planted in a small synthetic package."""

import textwrap
from pathlib import Path

import pytest

from import_rules import Graph, violations

SRC = Path(__file__).resolve().parents[1] / "src"


def test_the_package_keeps_its_layers():
    assert violations(SRC) == []


def test_the_graph_sees_function_local_imports():
    g = Graph(SRC)
    assert "gesturegen.train.loop" in g.reach("gesturegen.cli.train")  # inside the command
    assert "torch" in g.reach("gesturegen.train.loop")
    assert "torch" not in g.reach("gesturegen.train.options")


def _tree(tmp_path, files: dict) -> Path:
    for rel, text in files.items():
        path = tmp_path / "pkg" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    return tmp_path


CLEAN = {
    "__init__.py": "",
    "files.py": "import os\n",
    "audio.py": "from pkg import files\n",
    "runtime.py": "from pkg import audio\n\ndef go():\n    import onnxruntime\n",
    "cli/__init__.py": "def main():\n    from pkg import runtime\n",
    "train/__init__.py": "",
    "train/options.py": "RECIPES = ()\n",
    "train/loop.py": "import torch\nfrom pkg import runtime\n",
}


def test_a_clean_synthetic_tree_passes(tmp_path):
    assert violations(_tree(tmp_path, CLEAN), "pkg") == []


@pytest.mark.parametrize("planted, expected", [
    ({"runtime.py": "def go():\n    from pkg.train import loop\n"}, "pkg.runtime reaches torch"),
    ({"audio.py": "def f():\n    import torch.nn\n"}, "pkg.audio reaches torch"),
    ({"audio.py": "from . import runtime\n"}, "pkg.audio reaches pkg.runtime"),
    ({"files.py": "def f():\n    from pkg.cli import main\n"}, "pkg.files imports pkg.cli"),
    ({"files.py": "def f():\n    from pkg import audio\n"},
     "import cycle: pkg.audio -> pkg.files"),
    ({"train/__init__.py": "import torch\n"}, "pkg.train.options reaches torch"),
])
def test_a_planted_violation_is_reported(tmp_path, planted, expected):
    root = _tree(tmp_path, {**CLEAN, **planted})
    assert expected in violations(root, "pkg")
