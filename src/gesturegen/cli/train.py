"""`gesturegen train`: train a recipe (SDT's, or a baseline of the paper) into a run folder."""

from __future__ import annotations

import click

from gesturegen.cli.options import is_quiet, verbosity
from gesturegen.train.options import (GAN_INPUTS, NORMS, PRESET_NAMES, RECIPES, VAE_HEADS,
                                      POSE_LOSSES, TrainOptions)


@click.command()
@click.option("--recipe", type=click.Choice(RECIPES), default=None,
              help="What to train (required unless --resume).")
@click.option("--data", type=click.Path(file_okay=False), default=None,
              help="Speaker folder in the SDT layout (processed_137.csv, stats.json).")
@click.option("-o", "--output", "--out", "out", type=click.Path(), default=None, help="Run folder to create.")
@click.option("--preset", type=click.Choice(PRESET_NAMES), default="sdt", show_default=True,
              help="Model size: sdt (paper), small (CPU), tiny (tests).")
@click.option("--epochs", type=int, default=None, help="Epochs to train [default: 100].")
@click.option("--steps", type=int, default=None, help="Steps to train (instead of --epochs).")
@click.option("--batch-size", type=int, default=32, show_default=True,
              help="Global batch size, split over processes.")
@click.option("--lr", type=float, default=None,
              help="Adam learning rate [default: 1e-4; audio2body 1e-3, moglow 1.5e-3].")
@click.option("--template-lr-scale", type=float, default=1.0, show_default=True,
              help="Learning-rate multiplier of the learned templates' own optimiser.")
@click.option("--lr-schedule", type=click.Choice(["multistep", "none"]), default="multistep",
              show_default=True, help="x0.1 at epochs E-10 and E-2 (90%/98% of --steps).")
@click.option("--device", type=click.Choice(["auto", "cpu", "cuda"]), default="auto",
              show_default=True, help="Where to train; auto picks CUDA when torch sees a GPU.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the weights, templates and data order: same seed, same run.")
@click.option("--norm", type=click.Choice(NORMS), default=None,
              help="Normalisation [default: IN* for generators, BN for the VAE].")
@click.option("--global-pose", is_flag=True,
              help="Global neck-relative poses instead of the hierarchical form.")
@click.option("--template-dim", type=int, default=32, show_default=True,
              help="Size of the template vector (the paper's 32).")
@click.option("--vae", type=click.Path(file_okay=False), default=None,
              help="A `--recipe vae` run whose mu are the fixed templates (sdt-vae), or a "
                   "model with a template VAE (a bundle folder or a name such as default).")
@click.option("--motion-gan", type=click.FloatRange(min=0), default=None,
              help="Weight of the Speech2Gesture motion discriminator (LSGAN) on an SDT "
                   "generator recipe; 0 is off [default: 0.1 for s2g, else off].")
@click.option("--gan-on", type=click.Choice(GAN_INPUTS), default="motion",
              show_default=True, help="What the discriminator judges: frame differences "
                                      "(the reference's MOTION on) or the poses themselves.")
@click.option("--gan-audio", is_flag=True,
              help="Let the discriminator hear each frame's loudness and onsets beside the "
                   "arms and hands, and score real motion on its own audio shifted by 0.5 s "
                   "or more as fake (a gesturegen addition): it judges where the gestures "
                   "fall against the speech.")
@click.option("--resume", type=click.Path(file_okay=False), default=None,
              help="Continue this run folder from its last checkpoint.")
@click.option("--precision", type=click.Choice(["fp32", "bf16"]), default="fp32",
              show_default=True, help="bf16 autocast where the device supports it.")
@click.option("--checkpoint-every", type=int, default=None,
              help="Checkpoint (and validate) every N steps [default: every epoch].")
@click.option("--keep-checkpoints", type=int, default=5, show_default=True,
              help="Step checkpoints kept besides last.pt (0 keeps all).")
@click.option("--threads", type=click.IntRange(min=1), default=None,
              help="torch CPU threads per process [default: torch's choice].")
@click.option("--motion-loss", type=float, default=0.0, show_default=True,
              help="Weight of an L1 on frame velocities and accelerations added to the "
                   "paper's loss (keeps the motion's speed; 0 = the paper's loss).")
@click.option("--mouth-loss", type=float, default=0.0, show_default=True,
              help="Weight of an extra L1 on the 20 lip points (shuts the mouth in pauses; "
                   "0 = the paper's loss).")
@click.option("--energy-loss", type=float, default=0.0, show_default=True,
              help="Weight of an L1 on each clip's motion spread and mean speed, blind to "
                   "timing (asks for the ground truth's amount of motion; 0 = the paper's "
                   "loss).")
@click.option("--coupling-loss", type=float, default=0.0, show_default=True,
              help="Weight of an L1 on each clip's left/right wrist velocity correlation "
                   "(hands as independent as the ground truth's; 0 = the paper's loss).")
@click.option("--speed-loss", type=float, default=0.0, show_default=True,
              help="Weight of an L1 between each clip's sorted speeds and the ground truth's, "
                   "blind to timing (asks for its fast frames too, not only the mean; 0 = "
                   "the paper's loss).")
@click.option("--lip-gap-loss", type=float, default=0.0, show_default=True,
              help="Weight of an L1 on the inner lips' opening (shuts the mouth in the short "
                   "gaps between words; 0 = the paper's loss).")
@click.option("--timing-loss", type=float, default=0.0, show_default=True,
              help="Weight of 1 - r between the wrists' speed curves and the ground truth's: "
                   "when the hands move, blind to how much (0 = the paper's loss).")
@click.option("--kl-weight", type=click.FloatRange(min=0), default=None,
              help="Weight of the template VAE's KL term (--recipe vae) [default: 0.1, "
                   "the reference's].")
@click.option("--vae-head", type=click.Choice(VAE_HEADS), default="reference", show_default=True,
              help="The template VAE's mu/logvar layer (--recipe vae): the reference's conv + "
                   "norm + LeakyReLU, or a plain conv (a code the decoder can use sooner).")
@click.option("--pose-loss", type=click.Choice(POSE_LOSSES), default="l1", show_default=True,
              help="The pose L1 (VAE and SDT recipes): the reference's, every number of the "
                   "model's pose alike, or 'pixel', each weighed by the pixels it moves (a "
                   "wrist moves its hand), so the arms' stance counts as a viewer sees it.")
@click.option("--template-noise", type=click.FloatRange(min=0), default=0.0, show_default=True,
              help="sdt-vae: add Gaussian noise of this many template std to each clip's "
                   "template while training (the generator leans less on the template).")
@click.option("--init", type=click.Path(file_okay=False), default=None,
              help="Start the model from this run's last weights, or from a model's "
                   "generator (a bundle folder or a name such as default; fine-tuning, a "
                   "new run).")
@click.option("--frame-energy", is_flag=True,
              help="SDT generators: give the UNet the mel's loudness at the frame rate "
                   "beside the audio encoder's features (a gesturegen addition; --init "
                   "from a model without it starts with zero weights there).")
@verbosity
@click.pass_context
def train(ctx, recipe, data, out, preset, epochs, steps, batch_size, lr, template_lr_scale,
          lr_schedule, device, seed, norm, global_pose, template_dim, vae, motion_gan, gan_on,
          gan_audio, resume, precision, checkpoint_every, keep_checkpoints, threads, motion_loss,
          mouth_loss, energy_loss, coupling_loss, speed_loss, lip_gap_loss, timing_loss,
          kl_weight, vae_head, pose_loss, template_noise, init, frame_energy):
    """Train a gesture generator or the template VAE on one speaker.

    \b
    gesturegen train --recipe sdt-bp --data DATA/speaker -o runs/bp --preset small --steps 2000
    torchrun --nproc_per_node 2 -m gesturegen train --recipe regression ...
    """
    if recipe is None and resume is None:
        raise click.UsageError("give --recipe NAME (or --resume RUN)")
    from gesturegen.train.loop import train as run_training  # torch loads only here

    quiet = is_quiet(ctx)
    options = TrainOptions(
        recipe=recipe, data=data, out=out, preset=preset, epochs=epochs, steps=steps,
        batch_size=batch_size, lr=lr, template_lr_scale=template_lr_scale,
        lr_schedule=lr_schedule, device=device, seed=seed, norm=norm,
        hierarchical=not global_pose, template_dim=template_dim, vae=vae,
        motion_gan=motion_gan, gan_on=gan_on, gan_audio=gan_audio, resume=resume,
        precision=precision, checkpoint_every=checkpoint_every,
        keep_checkpoints=keep_checkpoints, threads=threads, motion_loss=motion_loss,
        mouth_loss=mouth_loss, energy_loss=energy_loss, coupling_loss=coupling_loss,
        speed_loss=speed_loss, lip_gap_loss=lip_gap_loss, timing_loss=timing_loss,
        kl_weight=kl_weight, vae_head=vae_head, pose_loss=pose_loss,
        template_noise=template_noise, init=init, frame_energy=frame_energy,
        quiet=quiet)
    summary = run_training(options)
    if summary.get("main", True) and not quiet:
        losses = "  ".join(f"{k} {v:.4f}" for k, v in summary["losses"].items())
        click.echo(f"{summary['run']}: step {summary['step']}/{summary['total']}  {losses}  "
                   f"({summary['wall_s']:.1f} s)", err=True)
