"""Hand-made mutation check: does the suite catch the one-line slips a real bug would be?

    python tests/mutants.py                 # every slip below, each with its own tests
    python tests/mutants.py --list          # names only
    python tests/mutants.py NAME [NAME ...] # some of them
    python tests/mutants.py --all-tests NAME  # run the whole suite instead of the named tests
    python tests/mutants.py --no-guards     # without tests/test_guards_*.py: what else misses

Each slip is one or two (file, old text, new text) replacements within one line. For each,
the tree (src/, tests/, pyproject.toml) is copied to a temporary folder, the slip is applied
there (the old text must be on exactly one line; a slip whose line has changed is reported
as stale, not as caught), the slip's tests run with that copy first on the path, and the
slip counts as caught when pytest fails. The working tree is never modified. Exit status:
0 when every slip is caught, 1 when one survives, is stale or times out. --no-guards leaves
out the tests/test_guards_*.py files only, not guard asserts added to other test files.

Not a test module (pytest collects test_*.py only); it is how the guard tests were checked.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
COPY = ("src", "tests", "pyproject.toml")
SKIP = shutil.ignore_patterns("__pycache__", "*.pyc", ".pytest_cache")
GUARDS = "test_guards_"  # the files written to catch these slips


@dataclass
class Slip:
    name: str
    edits: list  # [(file relative to the root, old text, new text)], old on one line only
    tests: list  # pytest arguments: files or node ids
    group: str = "issue"  # "issue": the 11 (+1) first listed; "own": later; "asserts"


S, T = "src/gesturegen/", "tests/"
SLIPS = [
    # -- the eleven, plus the fragile twelfth --------------------------------------
    Slip("skeleton-ears", [(S + "skeleton.py",
         "KEEP_122 = np.array(list(range(0, 8)) + [15, 16] + list(range(25, 137)))",
         "KEEP_122 = np.array(list(range(0, 8)) + [17, 18] + list(range(25, 137)))")],
         [T + "test_guards_core.py", T + "test_skeleton.py"]),
    Slip("skeleton-right-hand-on-left-wrist", [
        (S + "skeleton.py", "xy[..., HAND_RIGHT_121] -= xy[..., HAND_ROOT_RIGHT, None]",
         "xy[..., HAND_RIGHT_121] -= xy[..., HAND_ROOT_LEFT, None]"),
        (S + "skeleton.py", "xy[..., HAND_RIGHT_121] += xy[..., HAND_ROOT_RIGHT, None]",
         "xy[..., HAND_RIGHT_121] += xy[..., HAND_ROOT_LEFT, None]")],
         [T + "test_guards_core.py", T + "test_skeleton.py"]),
    Slip("runtime-windows-read-from-zero", [(S + "runtime.py",
         "before = wave[a - pad:a] if a >= pad else",
         "a = 0; before = wave[a - pad:a] if a >= pad else")],
         [T + "test_guards_runtime.py", T + "test_runtime_windows.py"]),
    Slip("runtime-template-index-truthy", [(S + "templates.py",
         "elif template_index is not None:", "elif template_index:")],
         [T + "test_guards_runtime.py", T + "test_runtime_synth.py"]),
    Slip("runtime-canvas-scale-max", [(S + "skeleton.py",
         "k = min(canvas[0] / cfg.canvas[0], canvas[1] / cfg.canvas[1])",
         "k = max(canvas[0] / cfg.canvas[0], canvas[1] / cfg.canvas[1])")],
         [T + "test_guards_runtime.py", T + "test_runtime_synth.py"]),
    Slip("templates-example-tail-dropped", [(S + "templates.py",
         "starts.append(num_frames - CLIP_FRAMES)", "pass")],
         [T + "test_guards_core.py", T + "test_runtime_synth.py"]),
    Slip("batch-resume-is-file", [(S + "batch.py",
         "if dst.exists() and not overwrite:", "if dst.is_file() and not overwrite:")],
         [T + "test_guards_io.py", T + "test_batch.py"]),
    Slip("metrics-lip-global-max", [(S + "metrics.py",
         "per_clip = np.abs(d - dh).mean(axis=-1) / (dh.max(axis=-1) + LIP_EPS)",
         "per_clip = np.abs(d - dh).mean(axis=-1) / (dh.max() + LIP_EPS)")],
         [T + "test_guards_core.py", T + "test_metrics.py"]),
    Slip("render-finger-colour-off-by-one", [(S + "render.py",
         "finger = (local - 1) // 4", "finger = local // 4")],
         [T + "test_guards_io.py", T + "test_render.py"]),
    Slip("export-parity-tolerance-loose", [(S + "train/onnx_check.py",
         "PARITY_TOL = 1e-4", "PARITY_TOL = 1e-2")],
         [T + "test_guards_train.py", T + "test_export.py"]),
    Slip("import-sdt-bn-key", [(S + "train/import_sdt.py",
         'return "BN" if any(k.endswith("norm.running_mean") for k in weights) else default',
         'return "BN" if any(k.endswith("bn.running_mean") for k in weights) else default')],
         [T + "test_guards_train.py", T + "test_import_sdt.py"]),
    Slip("models-in-and-in-star-swapped", [(S + "train/models.py",
         'return nn.InstanceNorm1d(channels) if norm == "IN" else ChannelNorm()',
         'return nn.InstanceNorm1d(channels) if norm == "IN*" else ChannelNorm()')],
         [T + "test_guards_train.py", T + "test_train_models.py"]),
    # -- more, in modules the first twelve do not touch ------------------------------------
    Slip("writers-openpose-hands-swapped", [
        (S + "formats.py", '"hand_left_keypoints_2d", 21, 95', '"hand_left_keypoints_2d", 21, 116'),
        (S + "formats.py", '"hand_right_keypoints_2d", 21, 116',
         '"hand_right_keypoints_2d", 21, 95')],
         [T + "test_guards_io.py", T + "test_writers.py"], "own"),
    Slip("writers-last-person", [(S + "readers.py",
         "_person_keypoints(people[0], path)", "_person_keypoints(people[-1], path)")],
         [T + "test_guards_io.py", T + "test_writers.py"], "own"),
    Slip("writers-frames-sorted-as-text", [(S + "readers.py",
         "return (0, int(m.group(1)), p.name) if m else (1, 0, p.name)",
         "return (0, m.group(1), p.name) if m else (1, '', p.name)")],
         [T + "test_guards_io.py", T + "test_writers.py"], "own"),
    Slip("writers-confidence-at-xy-decimals", [(S + "writers.py",
         "out[..., 2] = np.round(kp[..., 2].astype(np.float64), C_DECIMALS)",
         "out[..., 2] = np.round(kp[..., 2].astype(np.float64), XY_DECIMALS)")],
         [T + "test_guards_io.py", T + "test_writers.py"], "own"),
    Slip("writers-folder-guard-any", [(S + "formats.py",
         "return all(p.is_file() and p.name", "return any(p.is_file() and p.name")],
         [T + "test_guards_io.py", T + "test_writers.py"], "own"),
    Slip("import-clip-audio-at-source-fps", [(S + "data/openpose_import.py",
         "a0 = round(start * SAMPLE_RATE / FPS)", "a0 = round(start * SAMPLE_RATE / fps)")],
         [T + "test_guards_io.py", T + "test_data_import.py"], "own"),
    Slip("import-gap-limit-off-by-one", [(S + "data/openpose_import.py",
         "short = good[nxt] - good[nxt - 1] - 1 <= max_gap",
         "short = good[nxt] - good[nxt - 1] - 1 < max_gap")],
         [T + "test_guards_io.py", T + "test_data_import.py"], "own"),
    Slip("import-train-overlaps-dev", [(S + "data/openpose_import.py",
         'bounds = {"train": (0, n - 2 * tail),', 'bounds = {"train": (0, n - tail),')],
         [T + "test_guards_io.py", T + "test_data_import.py"], "own"),
    Slip("sdt-missing-if-either-coordinate", [(S + "data/sdt.py",
         "return np.any((xy[..., 0, :] <= MISSING_PX) & (xy[..., 1, :] <= MISSING_PX), axis=-1)",
         "return np.any((xy[..., 0, :] <= MISSING_PX) | (xy[..., 1, :] <= MISSING_PX), axis=-1)")],
         [T + "test_guards_io.py", T + "test_data_sdt.py"], "own"),
    Slip("evaluate-first-clips-not-spread", [(S + "eval/evaluate.py",
         "indices = np.unique(np.linspace(0, n - 1, take).round().astype(int))",
         "indices = np.arange(take)")],
         [T + "test_guards_eval.py", T + "test_evaluate.py"], "own"),
    Slip("evaluate-extractor-scale-inverted", [(S + "eval/evaluate.py",
         "stored = np.swapaxes(rel_px, -1, -2) / self.config.scale_factor  # (N, 64, 2, 121)",
         "stored = np.swapaxes(rel_px, -1, -2) * self.config.scale_factor  # (N, 64, 2, 121)")],
         [T + "test_guards_eval.py", T + "test_evaluate.py"], "own"),
    Slip("evaluate-mismatched-audio-is-matched", [(S + "eval/evaluate.py",
         "shift = max(1, len(gt) // 2)  # another clip's audio: BC's chance level on this data",
         "shift = len(gt)")],
         [T + "test_guards_eval.py", T + "test_evaluate.py"], "own"),
    Slip("loop-template-lr-scale-on-model", [(S + "train/loop.py",
         'base = o.lr * (o.template_lr_scale if name == "templates" else 1.0)',
         'base = o.lr * (o.template_lr_scale if name == "model" else 1.0)')],
         [T + "test_guards_train.py", T + "test_train_loop.py"], "own"),
    Slip("loop-same-order-every-epoch", [(S + "train/loop.py",
         "self.sampler.set_epoch(epoch)", "self.sampler.set_epoch(0)")],
         [T + "test_guards_train.py", T + "test_train_loop.py"], "own"),
    Slip("loop-no-final-checkpoint", [(S + "train/loop.py",
         "if self.step % self.every == 0 or self.step == stop:",
         "if self.step % self.every == 0:")],
         [T + "test_guards_train.py", T + "test_train_loop.py"], "own"),
    Slip("loop-lr-decay-one-step-late", [(S + "train/loop.py",
         "return LR_DECAY ** sum(step >= m for m in marks)",
         "return LR_DECAY ** sum(step > m for m in marks)")],
         [T + "test_guards_train.py", T + "test_train_loop.py"], "own"),
    Slip("quantize-first-conv-too", [(S + "train/quantize.py",
         "weight_type=QuantType.QInt8, nodes_to_quantize=convs[1:])",
         "weight_type=QuantType.QInt8, nodes_to_quantize=convs)")],
         [T + "test_guards_train.py", T + "test_export.py"], "own"),
    Slip("quantize-bf16-truncates", [(S + "train/quantize.py",
         "rounded = ((bits + 0x7FFF + ((bits >> 16) & 1)) >> 16).astype(np.uint16)  # nearest-even",
         "rounded = (bits >> 16).astype(np.uint16)")],
         [T + "test_guards_train.py", T + "test_export.py"], "own"),
    Slip("quantize-compares-fp32-with-itself", [(S + "train/quantize.py",
         'kb = model_space_to_keypoints(sb.run(["poses"], feeds)[0][0], cfg)',
         'kb = model_space_to_keypoints(sa.run(["poses"], feeds)[0][0], cfg)')],
         [T + "test_guards_train.py", T + "test_export.py"], "own"),
    # -- slips only the rewritten always-true asserts can see -------------------------------
    Slip("runtime-example-not-parted", [(S + "skeleton.py",
         "xy = to_hierarchical(xy)", "xy = xy")],
         [T + "test_runtime_synth.py"], "asserts"),
    Slip("evaluate-lip-error-of-gt-against-itself", [(S + "eval/evaluate.py",
         '"lip_sync_error": M.lip_sync_error(flat, gt_rep)',
         '"lip_sync_error": M.lip_sync_error(gt_rep, gt_rep)')],
         [T + "test_evaluate.py"], "asserts"),
]


def _edit(tree: Path, rel: str, old: str, new: str) -> str | None:
    """Replace `old` by `new` in the one line of `rel` that holds it; None, or why it cannot."""
    path = tree / rel
    if not path.is_file():
        return f"{rel} is missing"
    lines = path.read_text().splitlines(keepends=True)
    hits = [i for i, line in enumerate(lines) if old in line]
    if len(hits) != 1:
        return f"{rel}: {old!r} is on {len(hits)} lines, not one"
    lines[hits[0]] = lines[hits[0]].replace(old, new)
    path.write_text("".join(lines))
    return None


def run_slip(slip: Slip, all_tests: bool = False, guards: bool = True,
             timeout: int = 600) -> tuple[str, str]:
    """-> (verdict caught|survived|stale|timeout, detail) for one slip in a fresh copy."""
    with tempfile.TemporaryDirectory(prefix="gesturegen-mutant-") as tmp:
        tree = Path(tmp)
        for item in COPY:
            src = ROOT / item
            if src.is_dir():
                shutil.copytree(src, tree / item, ignore=SKIP)
            else:
                shutil.copy2(src, tree / item)
        for rel, old, new in slip.edits:
            problem = _edit(tree, rel, old, new)
            if problem:
                return "stale", problem
        env = dict(os.environ, PYTHONPATH=str(tree / "src"), PYTHONDONTWRITEBYTECODE="1")
        tests = ["tests"] if all_tests else [t for t in slip.tests
                                             if (tree / t.split("::")[0]).exists()]
        if not guards:  # the suite as it was before the guard tests: does it see the slip?
            tests = [t for t in tests if not Path(t).name.startswith(GUARDS)]
            tests += ["--ignore-glob", f"tests/{GUARDS}*"] if all_tests else []
        if not tests:
            return "stale", "no tests left to run"
        cmd = [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests]
        try:
            out = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True,
                                 timeout=timeout)
        except subprocess.TimeoutExpired:  # a hang, or a machine too busy: not a catch
            return "timeout", f"pytest ran past {timeout} s"
        tail = (out.stdout.strip().splitlines() or [""])[-1]
        if out.returncode == 0:
            return "survived", tail
        if out.returncode in (1, 2, 3):  # failures, interrupted (an import error), internal
            failed = [ln.split(" ")[1] for ln in out.stdout.splitlines()
                      if ln.startswith(("FAILED ", "ERROR "))]
            return "caught", (failed[0] if failed else tail)
        return "stale", f"pytest exit {out.returncode}: {tail}"  # 4 usage, 5 nothing ran


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="slips to run (default: all)")
    ap.add_argument("--list", action="store_true", help="print the slips and exit")
    ap.add_argument("--group", choices=("issue", "own", "asserts"), help="only this group")
    ap.add_argument("--all-tests", action="store_true", help="run the whole suite per slip")
    ap.add_argument("--no-guards", action="store_true",
                    help=f"leave out tests/{GUARDS}*.py (shows what the rest of the suite misses)")
    args = ap.parse_args(argv)
    slips = [s for s in SLIPS if (not args.names or s.name in args.names)
             and (args.group is None or s.group == args.group)]
    unknown = set(args.names) - {s.name for s in SLIPS}
    if unknown:
        ap.error(f"unknown slips: {', '.join(sorted(unknown))} (see --list)")
    if args.list:
        for s in slips:
            print(f"{s.group:5}  {s.name:40}  {', '.join(e[0] for e in s.edits)}")
        return 0
    counts = {"caught": 0, "survived": 0, "stale": 0, "timeout": 0}
    for s in slips:
        t0 = time.monotonic()
        verdict, detail = run_slip(s, args.all_tests, guards=not args.no_guards)
        counts[verdict] += 1
        print(f"{verdict:8}  {s.name:40}  {time.monotonic() - t0:5.1f} s  {detail}", flush=True)
    print(", ".join(f"{n} {k}" for k, n in counts.items()) + f" of {len(slips)}")
    return 0 if counts["caught"] == len(slips) else 1


if __name__ == "__main__":
    sys.exit(main())
