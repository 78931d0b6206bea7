"""`gesturegen analyze`: the motion-realism measures of one take, beside the paper's Oliver model."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

from gesturegen.cli.options import verbosity

from gesturegen.files import atomic_path

RESULT_FORMAT = "gesturegen-realism"  # the "format" field of the --json file


@click.command()
@click.argument("keypoints", type=click.Path(path_type=Path))
@click.option("--audio", type=click.Path(dir_okay=False, path_type=Path),
              help="The take's speech: adds mouth closure in silence, lip-energy r and beat "
                   "alignment.")
@click.option("--json", "json_out", type=click.Path(dir_okay=False, path_type=Path),
              help="Also write the measures and the goals to this JSON file.")
@verbosity
def analyze(keypoints, audio, json_out):
    """Motion-realism measures of KEYPOINTS (JSON, NPZ or OpenPose folder) and its goals."""
    from gesturegen import realism  # lazily, as every command: --help stays fast
    from gesturegen.audio import load_audio
    from gesturegen.writers import read_keypoints

    kp, meta = read_keypoints(keypoints)
    fps = float(meta.get("fps") or 15.0)
    wave = load_audio(audio) if audio is not None else None
    take = realism.measures(kp, wave, fps=fps)
    goals = realism.check_goals(take)
    heard = f"audio {audio.name}" if audio is not None else "no audio (--audio adds the mouth " \
                                                            "and beat measures)"
    click.echo(f"{keypoints.name}: {len(kp)} frames, {len(kp) / fps:.1f} s, {heard}")
    click.echo(realism.format_table({"take": take, "Oliver": realism.OLIVER}, goals="take"))
    measured = [met for _, _, _, met in goals if met is not None]
    click.echo(f"goals met: {sum(measured)} of {len(measured)} measured here "
               f"({len(goals) - len(measured)} need what one take cannot give or --audio)")
    if json_out is not None:
        _write_json(json_out, {
            "format": RESULT_FORMAT, "version": 1, "keypoints": str(keypoints),
            "audio": None if audio is None else str(audio), "fps": fps, "num_frames": len(kp),
            "measures": take, "oliver": realism.OLIVER,
            "goals": [{"key": k, "value": v, "goal": g, "met": m} for k, v, g, m in goals]})


def _write_json(path: Path, doc: dict) -> None:
    def plain(obj):  # NaN is not JSON: an unmeasured value is null
        if isinstance(obj, dict):
            return {k: plain(v) for k, v in obj.items()}
        if isinstance(obj, list):
            return [plain(v) for v in obj]
        return None if isinstance(obj, float) and not math.isfinite(obj) else obj

    with atomic_path(path) as tmp:
        Path(tmp).write_text(json.dumps(plain(doc), indent=1) + "\n")
