"""The training loop shared by all recipes: data order, optimisers, LR schedule, checkpoints."""

from __future__ import annotations

import glob
import math
import os
import sys
import time

import torch
from torch.utils.data import DistributedSampler

from gesturegen.registry import is_model_name, resolve_model_dir
from gesturegen.train import data as tdata
from gesturegen.train import runs
from gesturegen.train.audio2body import Audio2BodyNet
from gesturegen.train.discriminator import MotionGAN
from gesturegen.train.models import (ENERGY_KEYS, ENERGY_LR_SCALE, build_generator,
                                     build_template_vae, num_parameters)
from gesturegen.train.moglow import MoGlowNet
from gesturegen.train.recipes import GeneratorNet, VAENet, pixel_weights
from gesturegen.train.setup import (DEFAULT_EPOCHS, TrainOptions, check_new_run_dir, check_options,
                                    check_precision, init_distributed, model_norm,
                                    options_for_resume, recipe_defaults, run_config)

LR_DECAY = 0.1  # reference MultiStepLR gamma
NOISE_SEED_OFFSET = 7919  # keeps the VAE's noise stream apart from the init stream
BASELINE_NETS = {"audio2body": Audio2BodyNet.build, "moglow": MoGlowNet.build}


class _Order:
    """The data order as a pure function of (seed, epoch): exact resumes, DDP sharding."""

    def __init__(self, n: int, batch: int, seed: int, rank: int, world: int):
        self.sampler = DistributedSampler(range(n), num_replicas=world, rank=rank,
                                          shuffle=True, seed=seed, drop_last=True)
        self.batch = batch
        self.per_epoch = len(self.sampler) // batch  # drop_last, as the reference

    def batch_at(self, step: int) -> torch.Tensor:
        epoch, k = divmod(step, self.per_epoch)
        self.sampler.set_epoch(epoch)
        order = list(self.sampler)
        return torch.tensor(order[k * self.batch:(k + 1) * self.batch])


def _lr_factor(step: int, total: int, per_epoch: int, o: TrainOptions) -> float:
    """The reference's MultiStepLR: x0.1 at epochs E-10 and E-2 (at 90% and 98% of --steps)."""
    if o.lr_schedule == "none":
        return 1.0
    if o.steps is None:
        epochs = o.epochs or math.ceil(total / per_epoch)
        marks = [m * per_epoch for m in (epochs - 10, epochs - 2) if m > 0]
    else:
        marks = [round(total * 0.9), round(total * 0.98)]
    return LR_DECAY ** sum(step >= m for m in marks)


def _vae_templates(o: TrainOptions, train_set):
    """The fixed templates and VAE of an sdt-vae run, checked against this run's layout."""
    if runs.is_bundle(o.vae):
        return _bundle_vae_templates(o, train_set)
    vae_cfg = runs.read_config(o.vae)
    where = f"--vae {o.vae}"
    if vae_cfg["recipe"] != "vae":
        raise ValueError(f"{where}: is a {vae_cfg['recipe']} run, not a VAE run (--recipe vae)")
    if vae_cfg["hierarchical"] != o.hierarchical:
        form = "hierarchical" if vae_cfg["hierarchical"] else "global"
        raise ValueError(f"{where}: was trained on the {form} pose form; train this run the "
                         "same way (--global-pose to match) or train a matching VAE")
    if vae_cfg["template"]["dim"] != o.template_dim:
        raise ValueError(f"{where}: has template dim {vae_cfg['template']['dim']}, this run "
                         f"{o.template_dim}; pass --template-dim {vae_cfg['template']['dim']}")
    if vae_cfg["data"]["train_fingerprint"] != train_set.fingerprint():
        raise ValueError(f"{where}: was trained on other clips ({vae_cfg['data']['path']}); "
                         "its templates belong to those clips. Train the VAE on this data")
    _, vae, extras = runs.load_run(o.vae)
    info = dict(vae_cfg["model"], run=os.path.abspath(o.vae), hierarchical=o.hierarchical)
    return extras["templates"], vae, info


@torch.no_grad()
def _bundle_vae_templates(o: TrainOptions, train_set, batch: int = 256):
    """A model bundle's template VAE and its mu of this run's training clips."""
    vae, cfg = runs.bundle_vae(o.vae)
    hierarchical = cfg.hierarchical
    if hierarchical != o.hierarchical or vae.code_dim != o.template_dim:
        form = "hierarchical" if hierarchical else "global"
        raise ValueError(f"--vae {o.vae}: its VAE takes {form} poses and gives "
                         f"{vae.code_dim}-number templates; train this run the same way "
                         f"(--global-pose, --template-dim)")
    mu = torch.cat([vae.encoder(torch.from_numpy(train_set.poses[i:i + batch]))[0]
                    for i in range(0, len(train_set), batch)])
    info = {"kind": "vae", "preset": vae.preset, "norm": vae.norm, "template_dim": vae.code_dim,
            "head": vae.head, "model": os.path.abspath(o.vae), "hierarchical": hierarchical}
    return mu.numpy(), vae, info


def _pose_weights(o: TrainOptions, stats: dict):
    """The pose L1's per-number weights (--pose-loss pixel), or None for the plain L1."""
    if o.pose_loss != "pixel":
        return None
    _, std = tdata.form_stats(stats, o.hierarchical, os.path.join(o.data, "stats.json"))
    return pixel_weights(std, o.hierarchical)


def _build(o: TrainOptions, train_set, stats: dict):
    """(net, model, vae or None, vae config or None): the module this recipe trains."""
    torch.manual_seed(o.seed)  # same initial weights on every rank and every rerun
    if o.recipe in BASELINE_NETS:
        net = BASELINE_NETS[o.recipe](o.preset, train_set)
        return net, net.model, None, None
    if o.recipe == "vae":
        vae = build_template_vae(o.preset, norm=model_norm(o), code_dim=o.template_dim,
                                 head=o.vae_head)
        return VAENet(vae, o.kl_weight, _pose_weights(o, stats)), vae, None, None
    kind = {"regression": None, "s2g": None, "frame-bp": "frame"}.get(o.recipe, "clip")
    gen = build_generator(o.preset, template_dim=o.template_dim, norm=model_norm(o),
                          template=kind, frame_energy=o.frame_energy)
    fixed, vae, vae_cfg = (None, None, None)
    if o.recipe == "sdt-vae":
        fixed, vae, vae_cfg = _vae_templates(o, train_set)
    net_kind = {"regression": "none", "s2g": "none", "sdt-bp": "bp", "frame-bp": "frame-bp",
                "sdt-vae": "vae"}[o.recipe]
    net = GeneratorNet(gen, len(train_set), net_kind, fixed, lambda_motion=o.motion_loss,
                       lambda_mouth=o.mouth_loss, lambda_energy=o.energy_loss,
                       lambda_coupling=o.coupling_loss, template_noise=o.template_noise,
                       lambda_speed=o.speed_loss, lambda_lip_gap=o.lip_gap_loss,
                       lambda_timing=o.timing_loss, weights=_pose_weights(o, stats))
    return net, gen, vae, vae_cfg


def _optimizers(net, o: TrainOptions) -> dict:
    """Adam for the model (its energy conv at ENERGY_LR_SCALE x the LR); a separate Adam with
    LR x scaling for learned templates."""
    energy = [p for name, p in net.model.named_parameters() if name in ENERGY_KEYS]
    rest = [p for name, p in net.model.named_parameters() if name not in ENERGY_KEYS]
    groups = [{"params": rest}] + ([{"params": energy, "lr_scale": ENERGY_LR_SCALE}]
                                   if energy else [])
    opts = {"model": torch.optim.Adam(groups, lr=o.lr)}
    if isinstance(net.templates, torch.nn.Parameter):
        opts["templates"] = torch.optim.Adam([net.templates], lr=o.lr * o.template_lr_scale)
    return opts


def _state(net, optimizers, noise, vae, gan=None) -> dict:
    state = {"model": net.model.state_dict(),
             "optimizers": {k: v.state_dict() for k, v in optimizers.items()},
             "rng": {"noise": noise.get_state(), "torch": torch.get_rng_state()}}
    if gan is not None:
        state["discriminator"] = gan.state_dict()
    if net.templates is not None:
        state["templates"] = net.templates.detach().cpu().clone()
    if vae is not None:
        state["vae"] = vae.state_dict()
    return state


def _init_from(source, model) -> int:
    """Start `model` from another run's last weights, or a model bundle's generator (their
    templates, optimiser state and step are not taken: this is a new run); returns the step
    those weights are from. A --frame-energy model started from one without it keeps its
    zero energy conv, so it starts out as the model it came from."""
    if runs.is_bundle(source):
        weights, step = runs.bundle_generator_state(source)
    else:
        state = runs.load_checkpoint(runs.last_checkpoint(source))
        weights, step = state.get("model"), int(state.get("step", 0))
    try:
        missing, unexpected = model.load_state_dict(weights, strict=False)
        if unexpected or set(missing) - ENERGY_KEYS:
            raise RuntimeError(f"missing {sorted(missing)[:3]}, unexpected "
                               f"{sorted(unexpected)[:3]}")
    except (AttributeError, TypeError, RuntimeError) as e:
        raise ValueError(f"--init {source}: its weights do not fit this run's model (same "
                         f"recipe family, preset, norm and template dim needed; "
                         f"{str(e).splitlines()[0]})") from e
    return step


def _restore(path, net, optimizers, noise, gan=None) -> int:
    state = runs.load_checkpoint(path)
    if gan is not None:
        gan.load_state_dict(state["discriminator"])
    net.model.load_state_dict(state["model"])
    for k, opt in optimizers.items():
        opt.load_state_dict(state["optimizers"][k])
    if net.templates is not None and "templates" in state:
        net.templates.data.copy_(state["templates"].to(net.templates.device))
    noise.set_state(state["rng"]["noise"])
    torch.set_rng_state(state["rng"]["torch"])
    return int(state["step"])


def _prune(run_dir, keep: int) -> None:
    if keep <= 0:
        return
    files = sorted(glob.glob(os.path.join(runs.checkpoint_dir(run_dir), "step_*.pt")))
    for old in files[:-keep]:
        os.remove(old)


@torch.no_grad()
def _validate(net, val_set, o: TrainOptions, device, autocast) -> float | None:
    """Mean L1 on the dev split in eval mode (None without dev clips)."""
    if len(val_set) == 0:
        return None
    net.eval()
    gen = torch.Generator().manual_seed(o.seed)  # same template draws at every validation
    total = 0.0
    for i in range(0, len(val_set), o.batch_size):
        mel = torch.from_numpy(val_set.mel[i:i + o.batch_size]).to(device)
        gt = torch.from_numpy(val_set.poses[i:i + o.batch_size]).to(device)
        with autocast():
            if isinstance(net, VAENet):
                pred = net.predict_poses(gt)
            else:
                pred = net.predict(mel, gt.shape[1], gen)
        total += float((pred.float() - gt).abs().mean()) * gt.shape[0]
    net.train()
    return total / len(val_set)


def _prepare(o: TrainOptions, dist):
    """Check everything and load the data: raises before any file is written."""
    if o.resume:
        o = options_for_resume(o)
    o = recipe_defaults(o)
    for name in ("init", "vae"):  # a model's name, such as the bundled default: its folder
        value = getattr(o, name)
        if value and not o.resume and not os.path.isdir(value) and is_model_name(value):
            try:
                setattr(o, name, str(resolve_model_dir(value)))
            except ValueError as e:
                raise ValueError(f"--{name} {value}: no run or model folder there, and {e}") from e
    check_options(o)
    if o.init:
        o.init = os.path.abspath(o.init)  # the run records where it started from
    if not o.resume:
        check_new_run_dir(o.out)
    check_precision(o.precision, dist.device)
    stats = tdata.load_speaker_stats(o.data)
    train_set = tdata.load_clips(o.data, "train", stats, o.hierarchical)
    val_set = tdata.load_clips(o.data, "dev", stats, o.hierarchical, allow_empty=True)
    if o.resume:
        stored = runs.read_config(o.resume)["data"]["train_fingerprint"]
        if stored != train_set.fingerprint():
            raise ValueError(f"{o.data}: holds other training clips than {o.resume} was "
                             "trained on; resume with the same data")
    per_rank = max(1, o.batch_size // dist.world)
    per_rank = min(per_rank, len(train_set) // dist.world)
    if per_rank < 1 or (per_rank < 2 and o.recipe in ("sdt-bp", "frame-bp")):
        raise ValueError(f"{o.data}: {len(train_set)} training clips are too few for "
                         f"{dist.world} process(es); the batch per process needs 2 or more")
    return o, stats, train_set, val_set, per_rank


class _Trainer:
    """One process's training: the net, its optimisers, the data order and the run folder."""

    def __init__(self, o: TrainOptions, dist):
        self.dist = dist
        self.o, stats, self.train_set, self.val_set, per_rank = _prepare(o, dist)
        if dist.world > 1:  # every rank checked the run folder before rank 0 writes into it
            torch.distributed.barrier()
        o, self.device = self.o, dist.device
        self.net, model, self.vae, vae_cfg = _build(o, self.train_set, stats)
        init_step = _init_from(o.init, model) if o.init and not o.resume else None
        self.net.to(self.device)
        self.optimizers = _optimizers(self.net, o)
        self.gan = (MotionGAN(o.preset, o.motion_gan, o.lr, self.device, o.gan_on, o.gan_audio)
                    if o.motion_gan else None)
        self.noise = torch.Generator().manual_seed(o.seed * 1000 + NOISE_SEED_OFFSET + dist.rank)
        self.order = _Order(len(self.train_set), per_rank, o.seed, dist.rank, dist.world)
        self.total = o.steps or (o.epochs or DEFAULT_EPOCHS) * self.order.per_epoch
        self.every = o.checkpoint_every or self.order.per_epoch
        self.step = 0
        if o.resume:
            self.step = _restore(runs.last_checkpoint(o.resume), self.net, self.optimizers,
                                 self.noise, self.gan)
            if dist.main:  # a later resume without --steps goes on to this total
                runs.record_budget(o.out, o.steps, o.epochs)
        elif dist.main:
            config = run_config(o, stats, self.train_set, self.val_set, model,
                                num_parameters(model), vae_cfg)
            config["processes"] = dist.world
            if init_step is not None:  # the init run may go on; these weights stay this step's
                config["init_step"] = init_step
            os.makedirs(o.out, exist_ok=True)
            runs.write_json(runs.config_path(o.out), config)
        self.wrapped = self.net
        if dist.world > 1:
            from torch.nn.parallel import DistributedDataParallel as DDP  # only under torchrun

            ids = [self.device.index] if self.device.type == "cuda" else None
            self.wrapped = DDP(self.net, device_ids=ids)
        self.log = runs.MetricsLog(o.out, self.step if o.resume else None) if dist.main else None
        self.mel = torch.from_numpy(self.train_set.mel)
        self.poses = torch.from_numpy(self.train_set.poses)

    def autocast(self):
        return torch.autocast(self.device.type, dtype=torch.bfloat16,
                              enabled=self.o.precision == "bf16")

    def train_step(self) -> tuple[dict, float]:
        """One optimisation step on the batch the order assigns to this step."""
        o, idx = self.o, self.order.batch_at(self.step)
        factor = _lr_factor(self.step, self.total, self.order.per_epoch, o)
        factor *= getattr(self.net, "warmup", lambda step, total: 1.0)(self.step, self.total)
        for name, opt in self.optimizers.items():
            base = o.lr * (o.template_lr_scale if name == "templates" else 1.0)
            for group in opt.param_groups:
                group["lr"] = base * factor * group.get("lr_scale", 1.0)
        mel, gt = self.mel[idx].to(self.device), self.poses[idx].to(self.device)
        eps = None
        if o.recipe == "vae" or o.template_noise:
            eps = torch.randn((len(idx), o.template_dim), generator=self.noise)
        with self.autocast():
            out = self.wrapped(mel, gt, idx.to(self.device), eps)
        loss, losses = self.net.losses(out, gt)
        if self.gan is not None:  # S2G: + weight * MSE(D(fake), 1) on the generator
            adv = self.gan.generator_loss(out[0], mel)
            loss = loss + adv
            losses.update(g_gan=adv, loss=loss)
        for opt in self.optimizers.values():
            opt.zero_grad(set_to_none=True)
        loss.backward()
        if hasattr(self.net, "clip_gradients"):  # MoGlow clips, as StyleGestures
            self.net.clip_gradients()
        for opt in self.optimizers.values():
            opt.step()
        if self.gan is not None:  # then one D step on the same batch and the same fake
            losses.update(self.gan.step(gt, out[0], mel, factor))
        self.step += 1
        return _reduce(losses, self.dist), o.lr * factor

    def checkpoint(self) -> None:
        """Validate, then (rank 0) write the checkpoint and the templates."""
        net, o = self.net, self.o
        val_l1 = _validate(net, self.val_set, o, self.device, self.autocast)
        if isinstance(net, VAENet):  # the mu of every training clip is its template
            net.templates = net.encode_all(self.poses, o.batch_size, self.device)
        if not self.dist.main:
            return
        if val_l1 is not None:
            self.log.write(step=self.step, val_l1=val_l1)
        runs.save_checkpoint(o.out, _state(net, self.optimizers, self.noise, self.vae, self.gan),
                             self.step)
        _prune(o.out, o.keep_checkpoints)
        if net.templates is not None:
            runs.save_templates(o.out, net.templates.detach().float().cpu().numpy())

    def run(self) -> dict:
        o, main = self.o, self.dist.main
        stop = min(self.total, o.stop_after) if o.stop_after else self.total
        bar = _progress(self.total, self.step, o.quiet or not main)
        tic, last = time.time(), {}
        elapsed = self.log.elapsed if main else 0.0  # wall clock continues across resumes
        self.net.train()
        try:
            while self.step < stop:
                last, lr = self.train_step()
                if main:
                    self.log.write(step=self.step, epoch=(self.step - 1) // self.order.per_epoch,
                                   lr=lr, time=round(elapsed + time.time() - tic, 3), **last)
                    bar.update(1)
                    bar.set_postfix({k: f"{v:.4f}" for k, v in last.items()})
                if self.step % self.every == 0 or self.step == stop:
                    self.checkpoint()
        except KeyboardInterrupt:
            bar.close()
            if main and not o.quiet:
                print(f"interrupted at step {self.step}; `gesturegen train --resume {o.out}` "
                      "continues from the last checkpoint", file=sys.stderr)
            raise
        bar.close()
        if self.dist.world > 1:
            torch.distributed.barrier()
        return {"run": o.out, "main": main, "step": self.step, "total": self.total,
                "losses": last, "wall_s": time.time() - tic}


def train(o: TrainOptions) -> dict:
    """Run one recipe to its step budget (or `stop_after`); returns rank 0's summary."""
    if o.threads:
        torch.set_num_threads(o.threads)
    return _Trainer(o, init_distributed(o.device)).run()


def _reduce(losses: dict, dist) -> dict:
    values = torch.stack([v.detach().float() for v in losses.values()])
    if dist.world > 1:
        torch.distributed.all_reduce(values)
        values /= dist.world
    return {k: float(v) for k, v in zip(losses, values.cpu())}


def _progress(total: int, initial: int, quiet: bool):
    from tqdm import tqdm  # lazily: only a shown progress bar needs it

    return tqdm(total=total, initial=initial, disable=quiet, file=sys.stderr,
                desc="train", unit="step", dynamic_ncols=True, leave=True)


__all__ = ["train", "TrainOptions"]
