"""The training loop shared by all recipes: data order, optimisers, LR schedule, checkpoints."""

from __future__ import annotations

import glob
import math
import os
import sys
import time

import torch
from torch.utils.data import DistributedSampler

from gesturegen.train import data as tdata
from gesturegen.train import runs
from gesturegen.train.models import num_parameters
from gesturegen.train.recipes import GeneratorNet, VAENet
from gesturegen.train.setup import (DEFAULT_EPOCHS, TrainOptions, check_new_run_dir, check_options,
                                    check_precision, init_distributed, model_norm,
                                    options_for_resume, run_config)

LR_DECAY = 0.1  # reference MultiStepLR gamma
NOISE_SEED_OFFSET = 7919  # keeps the VAE's noise stream apart from the init stream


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


def _build(o: TrainOptions, train_set):
    """(net, model, vae or None, vae config or None): the module this recipe trains."""
    from gesturegen.train.models import build_generator, build_template_vae

    torch.manual_seed(o.seed)  # same initial weights on every rank and every rerun
    if o.recipe == "vae":
        vae = build_template_vae(o.preset, norm=model_norm(o), code_dim=o.template_dim)
        return VAENet(vae), vae, None, None
    kind = {"regression": None, "frame-bp": "frame"}.get(o.recipe, "clip")
    gen = build_generator(o.preset, template_dim=o.template_dim, norm=model_norm(o),
                          template=kind)
    fixed, vae, vae_cfg = (None, None, None)
    if o.recipe == "sdt-vae":
        fixed, vae, vae_cfg = _vae_templates(o, train_set)
    net_kind = {"regression": "none", "sdt-bp": "bp", "frame-bp": "frame-bp",
                "sdt-vae": "vae"}[o.recipe]
    return GeneratorNet(gen, len(train_set), net_kind, fixed), gen, vae, vae_cfg


def _optimizers(net, o: TrainOptions) -> dict:
    """Adam for the model; a separate Adam with LR x scaling for learned templates."""
    opts = {"model": torch.optim.Adam(net.model.parameters(), lr=o.lr)}
    if isinstance(net.templates, torch.nn.Parameter):
        opts["templates"] = torch.optim.Adam([net.templates], lr=o.lr * o.template_lr_scale)
    return opts


def _state(net, optimizers, noise, vae) -> dict:
    state = {"model": net.model.state_dict(),
             "optimizers": {k: v.state_dict() for k, v in optimizers.items()},
             "rng": {"noise": noise.get_state(), "torch": torch.get_rng_state()}}
    if net.templates is not None:
        state["templates"] = net.templates.detach().cpu().clone()
    if vae is not None:
        state["vae"] = vae.state_dict()
    return state


def _restore(path, net, optimizers, noise) -> int:
    state = runs.load_checkpoint(path)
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
    check_options(o)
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


def train(o: TrainOptions) -> dict:
    """Run one recipe to its step budget; returns a summary (rank 0's view)."""
    dist = init_distributed(o.device)
    o, stats, train_set, val_set, per_rank = _prepare(o, dist)
    device = dist.device
    net, model, vae, vae_cfg = _build(o, train_set)
    net.to(device)
    optimizers = _optimizers(net, o)
    noise = torch.Generator().manual_seed(o.seed * 1000 + NOISE_SEED_OFFSET + dist.rank)
    order = _Order(len(train_set), per_rank, o.seed, dist.rank, dist.world)
    total = o.steps or (o.epochs or DEFAULT_EPOCHS) * order.per_epoch
    every = o.checkpoint_every or order.per_epoch
    step = 0
    if o.resume:
        step = _restore(runs.last_checkpoint(o.resume), net, optimizers, noise)
    else:
        config = run_config(o, stats, train_set, val_set, model, num_parameters(model), vae_cfg)
        if dist.main:
            os.makedirs(o.out, exist_ok=True)
            runs.write_json(runs.config_path(o.out), config)
    wrapped = net
    if dist.world > 1:
        from torch.nn.parallel import DistributedDataParallel as DDP

        wrapped = DDP(net, device_ids=[device.index] if device.type == "cuda" else None)
    log = runs.MetricsLog(o.out, resume_step=step if o.resume else None) if dist.main else None
    mel_all, poses_all = torch.from_numpy(train_set.mel), torch.from_numpy(train_set.poses)
    amp = o.precision == "bf16"

    def autocast():
        return torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp)

    bar = _progress(total, step, o.quiet or not dist.main)
    stop = min(total, o.stop_after) if o.stop_after else total
    tic, last = time.time(), {}
    net.train()
    while step < stop:
        idx = order.batch_at(step)
        factor = _lr_factor(step, total, order.per_epoch, o)
        for name, opt in optimizers.items():
            base = o.lr * (o.template_lr_scale if name == "templates" else 1.0)
            for group in opt.param_groups:
                group["lr"] = base * factor
        mel, gt = mel_all[idx].to(device), poses_all[idx].to(device)
        eps = torch.randn((len(idx), o.template_dim), generator=noise) \
            if o.recipe == "vae" else None
        with autocast():
            out = wrapped(mel, gt, idx.to(device), eps)
        loss, losses = net.losses(out, gt)
        for opt in optimizers.values():
            opt.zero_grad(set_to_none=True)
        loss.backward()
        for opt in optimizers.values():
            opt.step()
        step += 1
        last = _reduce(losses, dist)
        if dist.main:
            log.write(step=step, epoch=(step - 1) // order.per_epoch, lr=o.lr * factor,
                      time=round(time.time() - tic, 3), **last)
            bar.update(1)
            bar.set_postfix({k: f"{v:.4f}" for k, v in last.items()})
        if step % every == 0 or step == stop:
            _checkpoint(o, net, optimizers, noise, vae, val_set, train_set, device,
                        autocast, step, log, dist)
    bar.close()
    if dist.world > 1:
        torch.distributed.barrier()
    return {"run": o.out, "main": dist.main, "step": step, "total": total, "losses": last,
            "wall_s": time.time() - tic}


def _reduce(losses: dict, dist) -> dict:
    values = torch.stack([v.detach().float() for v in losses.values()])
    if dist.world > 1:
        torch.distributed.all_reduce(values)
        values /= dist.world
    return {k: float(v) for k, v in zip(losses, values.cpu())}


def _checkpoint(o, net, optimizers, noise, vae, val_set, train_set, device, autocast,
                step, log, dist) -> None:
    """Validate, then (rank 0) write the checkpoint and the templates."""
    val_l1 = _validate(net, val_set, o, device, autocast)
    if isinstance(net, VAENet):  # the mu of every training clip is its template
        net.templates = net.encode_all(torch.from_numpy(train_set.poses), o.batch_size, device)
    if not dist.main:
        return
    if val_l1 is not None:
        log.write(step=step, val_l1=val_l1)
    runs.save_checkpoint(o.out, _state(net, optimizers, noise, vae), step)
    _prune(o.out, o.keep_checkpoints)
    if net.templates is not None:
        runs.save_templates(o.out, net.templates.detach().float().cpu().numpy())


def _progress(total: int, initial: int, quiet: bool):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, disable=quiet, file=sys.stderr,
                desc="train", unit="step", dynamic_ncols=True, leave=True)


__all__ = ["train", "TrainOptions"]
