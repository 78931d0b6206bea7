"""Where does a generator lose the wrists' timing: in what it hears, or in what it is asked?

    python docs/timing_probe.py probe RUN [--checkpoint PT] [--data DIR]
    python docs/timing_probe.py finetune RUN [--checkpoint PT] [--data DIR] [--steps 450]
        [--variants l1,recipe,recipe+timing=2]

`probe`: ridge regressions of the ground truth's wrist speed at each frame (the two wrists'
mean, in pixels) from +-CONTEXT frames of: the power mel the generator is given, its log, the
synthetic speaker's own prosodic events (`gesturegen.data.features`: onsets, pitch peaks,
loudness), and the run's trained audio encoder's output. Fit on PROBE_CLIPS training clips,
scored on TEST_CLIPS test clips as the r per clip, averaged. It says how much of the timing
a linear read-out of each input can find.

`finetune`: copies of the run's generator (an sdt-vae run: its VAE gives each clip's
template) fine-tuned from the same weights for --steps steps on TRAIN_CLIPS clips, each with
one objective: `l1` the paper's pixel-weighed L1 alone; `recipe` the run's own L1, mouth,
energy, coupling and lip-gap terms (its discriminator left out); either followed by
`+TERM=WEIGHT` to set a term's weight (mouth, energy, coupling, lip_gap, timing, motion,
speed: `recipe+energy=2+timing=5`). After each third of the steps, on test clips each given
its VAE template: the r of the generator's wrist speed against the ground truth's, its
wrists' mean speed beside the truth's, and the beat z of `gesturegen.realism` over groups of
BEAT_GROUP clips played one after another (the truth's beside it). Needs the train extras
(torch).
"""

from __future__ import annotations

import argparse
import copy

import numpy as np
from realism_check import wrist_speed  # this folder's: the wrists' mean speed per frame

CONTEXT = 4  # frames either side in a probe's input
TRAIN_CLIPS, TEST_CLIPS = 1200, 150  # finetune's; probe fits on PROBE_CLIPS training clips
PROBE_CLIPS = 600
BEAT_GROUP = 15  # test clips (64 s) per beat z: a 4 s clip holds too few onsets for one
TERMS = ("mouth", "energy", "coupling", "lip_gap", "timing", "motion", "speed")


def _r(a, b) -> float:
    from gesturegen.realism import _corr

    return float(np.nanmean([_corr(x, y) for x, y in zip(a, b)]))


def _with_context(x: np.ndarray) -> np.ndarray:
    """(F, D) -> (F, D * (2 CONTEXT + 1)): each frame beside its neighbours (edges repeated)."""
    p = np.pad(x, ((CONTEXT, CONTEXT), (0, 0)), mode="edge")
    return np.concatenate([p[i:i + len(x)] for i in range(2 * CONTEXT + 1)], axis=1)


def _probe_inputs(wave: np.ndarray, model) -> dict:
    import torch

    from gesturegen.data import features
    from gesturegen.train.data import clip_features

    mel = clip_features(wave)  # (80, 427)
    edges = np.round(np.linspace(0, mel.shape[1], 65)).astype(int)
    frames = np.stack([mel[:, a:b].mean(1) for a, b in zip(edges[:-1], edges[1:])])
    f = features.analyse(wave, 64)
    events = np.zeros((64, 3))
    for col, (times, strength) in enumerate(((f["onsets"], f["onset_strength"]),
                                             (f["pitch_peaks"], f["pitch_strength"]))):
        for t, s in zip(times, strength):
            events[min(int(t), 63), col] += s
    events[:, 2] = f["loudness"]
    with torch.no_grad():
        enc = model.audio_encoder(torch.from_numpy(mel)[None], 64)[0].T.numpy()
    return {"power mel": frames / (frames.mean() + 1e-9), "log mel": np.log(frames + 1e-8),
            "speaker's prosodic events": events, "trained audio encoder": enc}


def probe(run: str, checkpoint, data: str) -> None:
    from gesturegen.data.sdt import load_split
    from gesturegen.train.runs import load_run

    _, model, _ = load_run(run, checkpoint)
    inputs, speed = {}, {}
    for split, n in (("train", PROBE_CLIPS), ("test", TEST_CLIPS)):
        clips = load_split(data, split, limit=n)
        inputs[split] = [{k: _with_context(v) for k, v in _probe_inputs(wave, model).items()}
                         for wave in clips["audio"]]
        # each frame's speed since the one before; the first frame repeats the second's
        speed[split] = [np.concatenate([v[:1], v]) for v in
                        (wrist_speed(np.swapaxes(pose, -1, -2)) for pose in clips["pose"])]
    y = np.concatenate(speed["train"])
    print(f"ridge probes of the wrists' speed, {len(speed['train'])} train / "
          f"{len(speed['test'])} test clips, +-{CONTEXT} frames; r per test clip:")
    for name in inputs["train"][0]:
        x = np.concatenate([i[name] for i in inputs["train"]])
        mu, sd = x.mean(0), x.std(0) + 1e-6
        xs = (x - mu) / sd
        best = -1.0
        for lam in (1e1, 1e2, 1e3, 1e4):  # the best ridge on the test clips: an upper bound
            w = np.linalg.solve(xs.T @ xs + lam * np.eye(xs.shape[1]), xs.T @ (y - y.mean()))
            pred = [((i[name] - mu) / sd) @ w for i in inputs["test"]]
            best = max(best, _r(pred, speed["test"]))
        print(f"  {name:28s} {best:6.3f}")


def _objective(name: str, recipe: dict) -> dict:
    """A variant's loss weights: `l1` or `recipe`, then any `+TERM=WEIGHT`."""
    base, *terms = name.split("+")
    if base not in ("l1", "recipe"):
        raise SystemExit(f"variant {name!r}: start with l1 or recipe")
    weights = dict(recipe) if base == "recipe" else {}
    for term in terms:
        key, _, value = term.partition("=")
        if key not in TERMS or not value:
            raise SystemExit(f"variant {name!r}: write +TERM=WEIGHT, TERM one of "
                             f"{', '.join(TERMS)}")
        weights[f"lambda_{key}"] = float(value)
    return weights


def _beat_z(wrists: np.ndarray, waves: np.ndarray) -> float:
    """Mean beat z over groups of BEAT_GROUP clips, each group's clips played in a row
    (wrists (N, F, 2, 2) pixels, waves (N, samples))."""
    from gesturegen.realism import _beat_z as beat_z

    z = [beat_z(np.concatenate(wrists[i:i + BEAT_GROUP]), np.concatenate(waves[i:i + BEAT_GROUP]),
                15.0) for i in range(0, len(wrists) - BEAT_GROUP + 1, BEAT_GROUP)]
    return float(np.nanmean(z))


def finetune(run: str, checkpoint, data: str, steps: int, variants: list) -> None:
    import torch

    from gesturegen.data.sdt import load_split
    from gesturegen.train import data as tdata
    from gesturegen.train.recipes import WRISTS, GeneratorNet, pixel_weights
    from gesturegen.train.runs import load_run

    config, generator, extras = load_run(run, checkpoint)
    if extras["vae"] is None:
        raise SystemExit(f"{run}: not an sdt-vae run; its clips' templates need its VAE")
    o = config["options"]
    recipe = dict(lambda_mouth=o["mouth_loss"], lambda_energy=o["energy_loss"],
                  lambda_coupling=o["coupling_loss"], lambda_lip_gap=o["lip_gap_loss"])
    objectives = {name: _objective(name, recipe) for name in variants}
    mean, std = tdata.form_stats(config["stats"], True)
    sets = {s: tdata.load_clips(data, s, config["stats"], True) for s in ("train", "test")}
    mel = {s: torch.from_numpy(c.mel[:n]) for s, c, n in
           (("train", sets["train"], TRAIN_CLIPS), ("test", sets["test"], TEST_CLIPS))}
    poses = {s: torch.from_numpy(sets[s].poses[:len(mel[s])]) for s in mel}
    waves = load_split(data, "test", limit=len(mel["test"]))
    assert waves["pose_fn"] == sets["test"].names[:len(mel["test"])]
    waves = waves["audio"]
    with torch.no_grad():
        codes = {s: torch.cat([extras["vae"].encoder(p[i:i + 200])[0]
                               for i in range(0, len(p), 200)]) for s, p in poses.items()}

    wrists = list(WRISTS)

    def pixels(p):  # (B, F, 2, 121) normalised -> (B, F, 2 wrists, 2) neck-relative pixels
        return np.swapaxes(p[..., wrists].numpy() * std[:, wrists] + mean[:, wrists], -1, -2)

    def speed(x):  # -> (B, F - 1) both wrists' speed in pixels
        return np.linalg.norm(np.diff(x, axis=1), axis=-1).sum(-1)

    truth = pixels(poses["test"])
    print(f"the truth: speed {speed(truth).mean():.1f} px, beat z {_beat_z(truth, waves):.2f}")

    def timing(g) -> str:
        g.eval()
        with torch.no_grad():
            pred = torch.cat([g(mel["test"][i:i + 50], 64, codes["test"][i:i + 50])
                              for i in range(0, len(mel["test"]), 50)])
        g.train()
        x = pixels(pred)
        a, b = speed(x), speed(truth)
        return f"speed r {_r(a, b):.3f}, speed {a.mean():.1f} px, beat z {_beat_z(x, waves):.2f}"

    print(f"the run's generator: {timing(copy.deepcopy(generator))}")
    n = len(mel["train"])
    for name in variants:
        g = copy.deepcopy(generator).train()
        net = GeneratorNet(g, n, "vae", codes["train"].numpy(), weights=pixel_weights(std, True),
                           **objectives[name])
        opt = torch.optim.Adam(g.parameters(), lr=o["lr"])
        rng = np.random.default_rng(0)
        for step in range(1, steps + 1):
            idx = torch.from_numpy(rng.choice(n, o["batch_size"], replace=False))
            loss, _ = net.losses(net(mel["train"][idx], poses["train"][idx], idx),
                                 poses["train"][idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
            if step % max(1, steps // 3) == 0:
                print(f"{name} step {step}: {timing(g)}", flush=True)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=("probe", "finetune"))
    ap.add_argument("run")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--data", default="data/s3r/xing")
    ap.add_argument("--steps", type=int, default=450)
    ap.add_argument("--variants", default="l1,recipe,recipe+timing=2")
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(2)
    if a.what == "probe":
        probe(a.run, a.checkpoint, a.data)
    else:
        finetune(a.run, a.checkpoint, a.data, a.steps, a.variants.split(","))


if __name__ == "__main__":
    main()
