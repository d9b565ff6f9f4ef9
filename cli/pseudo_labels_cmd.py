"""``frontend-eval pseudo-labels``: depth pseudo-labels for unlabelled video by multi-view plane sweep with ORB poses,
in the ``files`` layout ``frontend-eval train --labels DIR`` reads."""

from __future__ import annotations

import click

from .common import handle_errors, kind_option, open_sequences


@click.command("pseudo-labels")
@click.option("--data", "root", type=click.Path(file_okay=False, path_type=str), required=True, help="Dataset folder.")
@click.option("--sequences", default=None, help="Comma-separated sequence names (default: all).")
@click.option("--frames", "frame_spec", default=None,
              help="START:STOP: label only these frames (their windows may reach outside).")
@click.option("--config", "config_path", default=None,
              help="YAML config or preset name; its dataset.height/width is the labels' resolution (the network's "
                   "training resolution), its predictor.multiview.sweep the plane sweep's knobs. Default: the preset "
                   "of the folder's kind.")
@kind_option
@click.option("--poses", type=click.Choice(["orb", "ground-truth"]), default="orb", show_default=True,
              help="The windows' poses: ORB features (no ground truth), or the sequence's ground truth (to measure "
                   "what the ORB poses cost).")
@click.option("--radius", type=click.IntRange(min=1), default=1, show_default=True,
              help="Neighbours on each side of a frame. 1 for video whose frames are far apart (the city street); "
                   "2-3 for 10 Hz KITTI.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=str), required=True,
              help="Labels folder (DIR of --labels DIR).")
@click.option("--overwrite", is_flag=True, help="Relabel every frame (default: keep frames already labelled).")
@click.option("--device", default="cpu", show_default=True,
              help="cpu or cuda (cuda:N): where the plane sweeps run (ORB stays on the CPU).")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@handle_errors
def pseudo_labels(root, sequences, frame_spec, config_path, kind, poses, radius, out_dir, overwrite, device, quiet):
    """Label every frame's inverse depth by plane sweep over its neighbours (7x7 ZNCC, 128 planes, the two sides'
    choices must agree) with poses from ORB features, for training a depth network on video without ground truth:

    \b
    OUT/<sequence>/NNNNNN_invdepth.npy   float32 (H, W): measured where confident, inpainted elsewhere
    OUT/<sequence>/NNNNNN_conf.npy       float32 (H, W): 1 measured, 0 inpainted
    OUT/<sequence>/pseudo_labels.json    parameters, and each frame that got no label and why

    With ORB poses a frame's inverse depth is in units of 1 / (its frame step): train with the scale-invariant
    label loss (training.supervision: labels). ORB runs on the images at their own resolution, the sweep at the
    labels', with the config's predictor.multiview.sweep (planes, their inverse-depth range in 1 / frame step,
    the ZNCC window and the confidence checks; the defaults are set for KITTI streets). Frames whose poses fail get
    no label and training skips them. A re-run keeps the frames already made.

    \b
    Example:
      frontend-eval pseudo-labels --data ../shared/data/kitti_unlabelled_city --out /tmp/city_labels
      frontend-eval train --model depth --data ../shared/data/kitti_unlabelled_city --labels /tmp/city_labels ...
    """
    from tqdm import tqdm

    from frontend_eval.atomic import writable_folder
    from frontend_eval.datasets import open_dataset
    from frontend_eval.mvs.pseudo_labels import PseudoLabelParams, label_sequence, orb_resolution
    from frontend_eval.runtime import resolve_device
    from frontend_eval.training.labels import frame_range, restrict_frames

    dev = resolve_device(device)
    cfg, seqs = open_sequences(root, config_path, kind, sequences)
    params = PseudoLabelParams(radius=radius, poses=poses, sweep=cfg.predictor.multiview.sweep)
    span = frame_range(frame_spec) if frame_spec else None
    out = writable_folder(out_dir, "labels folder")
    for seq in seqs:
        if poses == "ground-truth" and seq.poses is None:
            from frontend_eval.errors import DataError

            raise DataError(seq.root, f"sequence {seq.name!r} has no ground-truth poses (use --poses orb)")
        orb_seq = None
        own = orb_resolution(seq)
        if poses == "orb" and own != (seq.height, seq.width):
            orb_seq = open_dataset(root, kind=seq.kind, size=own).sequence(seq.name)
        if span is not None:
            seq = restrict_frames(seq, *span)  # the other frames still serve as neighbours
        bar = tqdm(total=int(seq.valid.sum()), unit="frame", desc=seq.name,
                   disable=quiet, dynamic_ncols=True, leave=False)
        try:
            manifest = label_sequence(seq, orb_seq, out / seq.name, params, overwrite,
                                      progress=lambda _lab: bar.update(1), device=dev)
        finally:
            bar.close()
        done = manifest["frames"]
        labelled = [v for v in done.values() if not v["reason"]]
        share = sum(v["confident"] for v in labelled) / max(len(labelled), 1)
        click.echo(f"{seq.name}: {len(labelled)} of {len(done)} frames labelled ({share:.0%} of their pixels "
                   f"confident), in {out / seq.name}")
