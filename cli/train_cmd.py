"""``frontend-eval train``: train the depth + outlier-mask network (self-supervised) or the semantic network."""

from __future__ import annotations

import dataclasses

import click

from .common import handle_errors, open_sequences


@click.command()
@click.option("--config", "config_path", default=None,
              help="YAML config or preset name (its training: section and dataset size); default by dataset kind.")
@click.option("--data", "root", type=click.Path(file_okay=False, path_type=str), required=True, help="Dataset folder.")
@click.option("--sequences", default=None, help="Comma-separated sequence names (default: all in the folder).")
@click.option("--kind", type=click.Choice(["kitti_odometry", "kitti_raw", "scannet", "tum"]), default=None,
              help="Dataset layout (auto-detected when omitted).")
@click.option("--model", type=click.Choice(["depth", "semantic"]), default="depth", show_default=True,
              help="depth: inverse depth + outlier mask from monocular video (self-supervised); "
                   "semantic: class logits from labelled frames (supervised).")
@click.option("--epochs", type=click.IntRange(min=1), default=None, help="Epochs (default: training.epochs).")
@click.option("--steps-per-epoch", type=click.IntRange(min=0), default=None,
              help="Optimiser steps per epoch (default: training.steps_per_epoch; 0 = one pass).")
@click.option("--device", default="cpu", show_default=True, help="cpu or cuda (cuda:N).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=str), required=True,
              help="Checkpoint folder: epoch_NNNN.pt, last.pt, losses.csv, samples/epoch_NNNN.png.")
@click.option("--resume", is_flag=True, help="Continue the run in --out from its last.pt.")
@click.option("--init", "init", type=click.Path(path_type=str), default=None,
              help="Start from the weights of this checkpoint (file or training folder) of the same model and width, "
                   "e.g. depth pretrained where nothing moves; a fresh optimiser, epochs counted from 1.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@handle_errors
def train(config_path, root, sequences, kind, model, epochs, steps_per_epoch, device, out_dir, resume, init, quiet):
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
    """
    from frontend_eval.atomic import writable_folder
    from frontend_eval.runtime import resolve_device
    from frontend_eval.training import train as run_training

    resolve_device(device)
    cfg, seqs = open_sequences(root, config_path, kind, sequences)
    writable_folder(out_dir, "training folder")
    params = cfg.training
    overrides = {k: v for k, v in (("epochs", epochs), ("steps_per_epoch", steps_per_epoch)) if v is not None}
    if overrides:
        params = dataclasses.replace(params, **overrides)
    h, w = seqs[0].height, seqs[0].width
    click.echo(f"training the {model} network (width {params.width}) at {h}x{w} on {len(seqs)} sequence(s) of "
               f"{root}: {', '.join(s.name for s in seqs)}; device {device}", err=True)
    info = {"root": str(root), "sequences": [s.name for s in seqs], "frames": int(sum(len(s) for s in seqs))}
    result = run_training(model, seqs, params, out_dir, device=device, resume=resume, init=init, progress=not quiet,
                          data_info=info)
    click.echo(f"{result.epochs} epochs, {result.steps} steps; wrote {result.checkpoint} and "
               f"{result.out_dir}/losses.csv")
