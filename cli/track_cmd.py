"""``frontend-eval track``: run the front-end over frames of one sequence."""

from __future__ import annotations

import click

from .common import default_predictor, handle_errors, kind_option


@click.command()
@click.option("--data", "root", type=click.Path(file_okay=False, path_type=str), required=True, help="Dataset folder.")
@click.option("--sequence", "name", default=None, help="Sequence name (default: the only one in the folder).")
@click.option("--setting", default="full", show_default=True,
              help="Ablation: full (O.M.+P.U.+D.W.), om_dw, pu_dw, om_pu or none.")
@click.option("--predictor", "predictor_spec", default=None,
              help="simulated (synthetic ground truth), files:DIR (precomputed), sensor (depth sensor), "
                   "network:CKPT (a trained network: `frontend-eval train` folder / checkpoint, TorchScript module, "
                   "or a shipped network's name: network:kitti-small), constant:METRES (every pixel at one depth: "
                   "the floor a prior must beat), multiview:PREDICTOR (PREDICTOR's prediction with the keyframe's "
                   "plane sweep over its neighbours put in, poses from ORB: multiview:network:kitti-small). "
                   "[default: simulated where the frames have depth ground truth, network:kitti-small on a KITTI "
                   "folder without it, as for run]")
@click.option("--config", "config_path", default=None,
              help="YAML config or preset name (kitti, scannet, synthetic); default by dataset kind.")
@kind_option
@click.option("--start", type=click.IntRange(min=0), default=0, show_default=True, help="First frame.")
@click.option("--frames", type=click.IntRange(min=2), default=None, help="Number of frames (default: to the end).")
@click.option("--device", default="cpu", show_default=True, help="cpu or cuda (cuda:N).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=str), required=True, help="Output folder.")
@handle_errors
def track(root, name, setting, predictor_spec, config_path, kind, start, frames, device, out_dir):
    """Run the dense front-end (the paper's Algorithm 1) over frames START..START+FRAMES-1 of one sequence and
    write poses.txt (KITTI, camera-to-world), status.csv, keyframes/*.npz, pointcloud.ply (+ _semantic) and
    summary.json into OUT.

    \b
    Example:
      frontend-eval synth --scene street --frames 40 --seed 1 /tmp/s
      frontend-eval track --data /tmp/s --setting full --predictor simulated --out /tmp/track
    """
    from frontend_eval.atomic import writable_folder
    from frontend_eval.config import default_config_for, load_config
    from frontend_eval.datasets import open_dataset
    from frontend_eval.frontend.settings import get_setting
    from frontend_eval.predictors import make_predictor, predictor_params
    from frontend_eval.runtime import keep_freed_memory_for_reuse, resolve_device
    from frontend_eval.track_sequence import track_sequence

    setting_obj = get_setting(setting)
    dev = resolve_device(device)
    keep_freed_memory_for_reuse()
    cfg_probe = load_config(config_path) if config_path else None
    size = None
    if cfg_probe is not None and cfg_probe.dataset.height is not None:
        size = (cfg_probe.dataset.height, cfg_probe.dataset.width)
    dataset = open_dataset(root, kind=kind or (cfg_probe.dataset.kind if cfg_probe else None), size=size)
    cfg = cfg_probe or default_config_for(dataset.kind)
    names = dataset.sequence_names
    if name is None:
        if len(names) != 1:
            raise click.UsageError(f"{root} holds {len(names)} sequences ({', '.join(names)}): choose one with "
                                   "--sequence")
        name = names[0]
    seq = dataset.sequence(name)
    predictor_spec = predictor_spec or default_predictor(root, dataset, [name])
    # a network runs on --device unless the config names one
    predictor = make_predictor(predictor_spec, seq, params=predictor_params(predictor_spec, cfg.predictor, str(dev)))
    writable_folder(out_dir)
    click.echo(f"tracking {seq.name} ({len(seq)} frames, {seq.height}x{seq.width}) setting {setting_obj.name} "
               f"({setting_obj.label}), predictor {predictor.name}, device {dev}", err=True)
    out = track_sequence(seq, setting_obj, predictor, cfg, out_dir, start=start, frames=frames, device=dev)
    s = out.summary
    msg = (f"{s['frames']} frames, {s['keyframes']} keyframes, {s['failed_frames']} failed, "
           f"{s['frames_per_second']:.2f} frames/s; ")
    if "sim3_ate_rmse" in s:
        ate = s["sim3_ate_rmse"]
        msg += f"sim(3) ATE RMSE {ate:.4f} m; " if ate is not None else f"sim(3) ATE: {s['sim3_ate_status']}; "
    click.echo(msg + f"wrote {out.out_dir}")
