"""``frontend-eval train``: train the depth + outlier-mask network (self-supervised) or the semantic network."""

from __future__ import annotations

import dataclasses
import sys

import click

from frontend_eval.errors import ConfigError

from .common import EXIT_BAD_INPUT, handle_errors, kind_option, open_sequences


@click.command()
@click.option("--config", "config_path", default=None,
              help="YAML config or preset name (its training: section and dataset size); default by dataset kind.")
@click.option("--data", "roots", type=click.Path(file_okay=False, path_type=str), required=True, multiple=True,
              help="Dataset folder; repeat it to train on several (they must share the working resolution).")
@click.option("--sequences", default=None, help="Comma-separated sequence names (default: all in the folder).")
@kind_option
@click.option("--model", type=click.Choice(["depth", "semantic"]), default="depth", show_default=True,
              help="depth: inverse depth + outlier mask from monocular video (self-supervised); "
                   "semantic: class logits from labelled frames (supervised).")
@click.option("--epochs", type=click.IntRange(min=1), default=None, help="Epochs (default: training.epochs).")
@click.option("--steps-per-epoch", type=click.IntRange(min=0), default=None,
              help="Optimiser steps per epoch (default: training.steps_per_epoch; 0 = one pass).")
@click.option("--device", default="cpu", show_default=True, help="cpu or cuda (cuda:N).")
@click.option("--workers", type=click.IntRange(min=0), default=None,
              help="DataLoader worker processes building the batches (default: training.workers; 0 = in this "
                   "process). The results do not depend on it.")
@click.option("--no-amp", "no_amp", is_flag=True,
              help="Train in float32 on CUDA too (default: training.amp, mixed precision on CUDA; the CPU always "
                   "trains in float32).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=str), required=True,
              help="Checkpoint folder: epoch_NNNN.pt, last.pt, losses.csv, samples/epoch_NNNN.png.")
@click.option("--resume", is_flag=True, help="Continue the run in --out from its last.pt.")
@click.option("--init", "init", type=click.Path(path_type=str), default=None,
              help="Start from the weights of this checkpoint (file or training folder) of the same model and width, "
                   "e.g. depth pretrained where nothing moves; a fresh optimiser, epochs counted from 1.")
@click.option("--labels", "labels", multiple=True,
              help="Learn depth from per-frame inverse-depth labels instead of view synthesis (sets "
                   "training.supervision: labels): a folder in the files predictor layout (<frame>_invdepth.npy, "
                   "optional <frame>_conf.npy confidence), or 'ground-truth' for the dataset's own depth. One per "
                   "--data, in the same order, or one for all.")
@click.option("--frames", "frames", multiple=True,
              help="Train on frames START:STOP only (e.g. 0:100), to hold the rest out: of every sequence, or of one "
                   "with SEQ=START:STOP (repeatable).")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@handle_errors
def train(config_path, roots, sequences, kind, model, epochs, steps_per_epoch, device, out_dir, resume, init, labels,
          frames, quiet, workers, no_amp):
    """Train a network at the config's working resolution on the frames of DATA and write a checkpoint per epoch
    into OUT. Use the result with --predictor network:OUT (its last.pt) in track / run / predict.

    \b
    Example:
      frontend-eval synth --scene street --frames 60 --seed 3 /tmp/s
      frontend-eval train --config synthetic --data /tmp/s --epochs 5 --out /tmp/ckpt
      frontend-eval predict --data /tmp/s --predictor network:/tmp/ckpt --out /tmp/pred

    \b
    Pretrain depth where nothing moves, then learn the mask on traffic (as the paper starts from pretrained depth):
      frontend-eval synth --scene street --no-traffic --frames 60 --seed 5 /tmp/static
      frontend-eval train --config synthetic --data /tmp/static --epochs 3 --out /tmp/pre
      frontend-eval train --config synthetic --data /tmp/s --epochs 2 --init /tmp/pre --out /tmp/ckpt

    \b
    Learn depth from pseudo-labels (the shared MVS priors), holding frames 100- of KITTI 07 out:
      frontend-eval train --data ../shared/data/kitti_odometry_07 --frames 0:100 \\
          --labels ../shared/data/kitti_odometry_07/predictions/mvs_gt_poses --out /tmp/kitti_labels

    \b
    On N GPUs (or N CPU processes) with DistributedDataParallel, the same run as one process (training.batch_size
    is the global batch, divisible by N; rank 0 writes OUT):
      torchrun --standalone --nproc_per_node N -m frontend_eval.cli.main train --device cuda ... --out /tmp/ckpt
    """
    from frontend_eval.atomic import writable_folder
    from frontend_eval.runtime import resolve_device
    from frontend_eval.training import train as run_training
    from frontend_eval.training.distributed import World

    from frontend_eval.training.labels import make_depth_labels, restrict_sequences

    resolve_device(device)
    world = World.from_env()
    rank0 = world.is_rank0  # under torchrun only rank 0 writes and prints
    if sequences and len(roots) > 1:
        raise ConfigError("--sequences selects within one --data folder; with several, give each folder only what "
                          "it should train on")
    cfg, seqs, owner = None, [], []
    for k, root in enumerate(roots):
        c, found = open_sequences(root, config_path, kind, sequences)
        cfg = cfg or c
        seqs += found
        owner += [k] * len(found)  # which --data (and so which --labels) each sequence came from
    seqs = restrict_sequences(seqs, frames)
    depth_labels = None
    if labels:
        if model != "depth":
            raise ConfigError("--labels trains the depth network (--model depth)")
        if len(labels) not in (1, len(roots)):
            raise ConfigError(f"{len(labels)} --labels for {len(roots)} --data folders: give one per --data (same "
                              "order) or one for all")
        made = [make_depth_labels(spec) for spec in labels]
        depth_labels = made[0] if len(made) == 1 else [made[i] for i in owner]
    if rank0:
        writable_folder(out_dir, "training folder")
    params = cfg.training
    overrides = {k: v for k, v in (("epochs", epochs), ("steps_per_epoch", steps_per_epoch), ("workers", workers))
                 if v is not None}
    if no_amp:
        overrides["amp"] = False
    if depth_labels is not None:
        overrides["supervision"] = "labels"
    if overrides:
        params = dataclasses.replace(params, **overrides)
    _check_world(params, world)
    h, w = seqs[0].height, seqs[0].width
    if rank0:
        arch = (f"width {params.width}" if model != "depth" or params.backbone == "dispnet"
                else f"{params.backbone} encoder, learning at {params.pretrained_lr_scale:g} x the rate")
        click.echo(f"training the {model} network ({arch}) at {h}x{w} on {len(seqs)} sequence(s) of "
                   f"{', '.join(roots)}: {', '.join(s.name for s in seqs)}; device {device}"
                   + (f", {world.size} torchrun processes" if world.distributed else ""), err=True)
    info = {"root": roots[0] if len(roots) == 1 else list(roots), "sequences": [s.name for s in seqs],
            "frames": int(sum(int(s.valid.sum()) for s in seqs)),
            "frame_range": None if not frames else ",".join(frames),
            "labels": None if not labels else ",".join(labels)}
    result = _run(run_training, model, seqs, params, out_dir, device=device, resume=resume, init=init,
                  progress=not quiet, data_info=info, labels=depth_labels)
    if rank0:
        click.echo(f"{result.epochs} epochs, {result.steps} steps; wrote {result.checkpoint} and "
                   f"{result.out_dir}/losses.csv")


def _check_world(params, world) -> None:
    """Under torchrun the global batch must split evenly over the processes: rank 0 says so, the others exit 2
    quietly (the same error on every rank)."""
    from frontend_eval.training.distributed import check_batch

    try:
        check_batch(params.batch_size, world)
    except ConfigError:
        if not world.is_rank0:
            sys.exit(EXIT_BAD_INPUT)
        raise


def _run(run_training, *args, **kwargs):
    """``run_training(*args, **kwargs)``; a torchrun rank that failed as rank 0 did exits 2 quietly."""
    from frontend_eval.training.distributed import SameAsRank0

    try:
        return run_training(*args, **kwargs)
    except SameAsRank0:
        sys.exit(EXIT_BAD_INPUT)
