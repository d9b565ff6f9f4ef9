"""``frontend-eval predict``: run a predictor (a trained network) over sequences and store its predictions in the
``files:DIR`` layout, so sweeps can read them back with ``--predictor files:DIR``."""

from __future__ import annotations

import json
from pathlib import Path

import click

from .common import handle_errors, kind_option, open_sequences

PREDICTION_JSON = "prediction.json"


def _source_of(predictor, params) -> dict:
    """What decides the predictions' content (compared on a resumed run): predictor, networks, parameters."""
    import dataclasses

    if hasattr(predictor, "provenance"):  # a network: the files (resolved) and, for checkpoints, epoch and step
        prov = predictor.provenance()
        keep = ("path", "epoch", "step")
        return {"predictor": "network", "depth": {k: v for k, v in prov["depth"].items() if k in keep},
                "semantic": None if prov["semantic"] is None else
                {k: v for k, v in prov["semantic"].items() if k in keep}}
    src = {"predictor": predictor.name}
    if isinstance(params, dict) and "multiview" in params:  # multiview:PREDICTOR: its options and the inner source
        return {**src, "params": json.loads(json.dumps(dataclasses.asdict(params["multiview"]))),
                "inner": _source_of(predictor.inner, params["inner"])}
    if params is not None and dataclasses.is_dataclass(params):
        src["params"] = json.loads(json.dumps(dataclasses.asdict(params), default=list))
    return src


def _check_same_source(meta_path: Path, src: dict) -> None:
    """DataError unless the folder's prediction.json records predictions of source ``src`` (a resumable folder)."""
    from frontend_eval.errors import DataError

    try:
        old = json.loads(meta_path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise DataError(meta_path, f"cannot read ({exc.__class__.__name__}: {exc}); pass --overwrite to "
                                   f"replace this folder's predictions") from None
    if old.get("source") != src:
        raise DataError(meta_path, f"holds predictions of another source ({old.get('source')}), not "
                                   f"{src}: pass --overwrite to replace them, or choose another --out")


def _write_frames(predictor, seq, todo: list[int], chunk: int, has_probs: bool, folder: Path, quiet: bool) -> None:
    """Predict frames ``todo`` of ``seq``, ``chunk`` at a time, and write their files into ``folder`` (a progress
    bar over the whole sequence unless ``quiet``); DataError when class probabilities come for some frames only."""
    from tqdm import tqdm

    from frontend_eval.errors import DataError
    from frontend_eval.predictors.files import write_frame

    bar = tqdm(total=len(seq), initial=len(seq) - len(todo), unit="frame", desc=seq.name, disable=quiet,
               dynamic_ncols=True, leave=False)
    try:
        for s in range(0, len(todo), chunk):
            idx = todo[s : s + chunk]
            pred = predictor.predict(seq, idx)
            if (pred.class_probs is not None) != has_probs:
                raise DataError(folder, f"predictor {predictor.name} gave class probabilities for some frames "
                                        f"but not others (frame {idx[0]})")
            for k, i in enumerate(idx):
                write_frame(folder, i, pred.inv_depth[k].numpy(), pred.inlier_prob[k].numpy(),
                            None if pred.class_probs is None else pred.class_probs[k].numpy(),
                            None if pred.sigma_ratio is None else pred.sigma_ratio[k].numpy())
            bar.update(len(idx))
    finally:
        bar.close()


@click.command()
@click.option("--data", "root", type=click.Path(file_okay=False, path_type=str), required=True, help="Dataset folder.")
@click.option("--sequences", default=None, help="Comma-separated sequence names (default: all).")
@click.option("--predictor", "predictor_spec", required=True,
              help="network:CKPT (a checkpoint, a `frontend-eval train` folder or a TorchScript module); any other "
                   "spec (simulated, sensor, files:DIR) works too.")
@click.option("--semantic", default=None,
              help="Semantic network (checkpoint or TorchScript module) for class probabilities (network:CKPT only).")
@click.option("--config", "config_path", default=None,
              help="YAML config or preset name (kitti, scannet, synthetic); default by dataset kind. Its "
                   "dataset.height/width must be the network's training resolution.")
@kind_option
@click.option("--device", default="cpu", show_default=True, help="cpu or cuda (cuda:N).")
@click.option("--batch-size", type=click.IntRange(min=1), default=None,
              help="Frames per batched forward pass [default: the network predictor's, 8]. Batched outputs agree "
                   "with frame-by-frame ones (what a sweep with network:CKPT computes) to float rounding (~1e-6); "
                   "1 makes them bitwise equal.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=str), required=True,
              help="Predictions folder (DIR of files:DIR).")
@click.option("--overwrite", is_flag=True, help="Rewrite every frame (default: keep frames already written).")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@handle_errors
def predict(root, sequences, predictor_spec, semantic, config_path, kind, device, batch_size, out_dir, overwrite,
            quiet):
    """Predict inverse depth, the outlier mask (and class probabilities with --semantic) for every frame of the
    chosen sequences and write them where --predictor files:OUT reads them:

    \b
    OUT/<sequence>/NNNNNN_invdepth.npy   float32 (H, W) inverse depth, 1/m
    OUT/<sequence>/NNNNNN_mask.npy       float32 (H, W) outlier mask (expected inlier probability), [0, 1]
    OUT/<sequence>/NNNNNN_probs.npy      float32 (C, H, W) class probabilities (with a semantic network)
    OUT/<sequence>/NNNNNN_sigma.npy      float32 (H, W) the prior's own width sigma0/mu0 (multiview:PREDICTOR)
    OUT/<sequence>/prediction.json       provenance: predictor, network files, resolution, frames, version

    NNNNNN is the frame's position in the sequence. Files are written atomically; a re-run skips the frames already
    written (unless --overwrite), so an interrupted run resumes.

    \b
    Example:
      frontend-eval predict --data /tmp/s --predictor network:runs/train_depth --out /tmp/pred
      frontend-eval run --data /tmp/s --predictor files:/tmp/pred
      frontend-eval predict --data KITTI --predictor multiview:network:kitti-small --out /tmp/mv  (~2 s a frame)
    """
    from frontend_eval import __version__
    from frontend_eval.atomic import atomic_write_text, writable_folder
    from frontend_eval.errors import ConfigError
    from frontend_eval.predictors import make_predictor, predictor_params
    from frontend_eval.predictors.files import frame_files
    from frontend_eval.runtime import resolve_device

    dev = resolve_device(device)
    spec = predictor_spec.strip()
    is_network = spec.startswith("network:")
    if semantic is not None and not is_network:
        raise ConfigError(f"--semantic applies to a network:CKPT predictor only, not {spec!r}")
    cfg, seqs = open_sequences(root, config_path, kind, sequences)

    changes = {"device": device}  # --device wins over the config's network device
    if semantic is not None:
        changes["semantic"] = semantic
    if batch_size is not None:
        changes["batch_size"] = int(batch_size)
    params = predictor_params(spec, cfg.predictor, device, network=changes)  # multiview: its sweep on --device
    chunk = params.batch_size if is_network else int(batch_size or 8)
    predictor = make_predictor(spec, None, params=params)
    source = _source_of(predictor, params)
    out = writable_folder(out_dir, "predictions folder")
    summary = []
    for seq in seqs:
        predictor.check(seq)
        folder = out / seq.name
        folder.mkdir(parents=True, exist_ok=True)
        meta_path = folder / PREDICTION_JSON
        if len(seq) == 0:
            summary.append((seq.name, 0, 0, folder))
            continue
        has_probs = predictor.predict_frame(seq, 0).class_probs is not None  # decides the files a frame gets
        src = {**source, "resolution": [int(seq.height), int(seq.width)], "class_probs": has_probs}
        if meta_path.is_file() and not overwrite:
            _check_same_source(meta_path, src)
        todo = [i for i in range(len(seq))
                if overwrite or not all(p.is_file() for p in frame_files(folder, i, has_probs))]
        n_written = len(todo)
        meta = {"frontend_eval_version": __version__, "predictor": predictor.name, "sequence": seq.name,
                "dataset": str(Path(root).resolve()), "kind": seq.kind,
                "resolution": [int(seq.height), int(seq.width)], "frames": len(seq), "class_probs": has_probs,
                "class_names": list(seq.class_names) if has_probs and seq.class_names else None, "source": src,
                "device": str(dev), "batch_size": chunk, "complete": False}
        if hasattr(predictor, "provenance"):
            meta["networks"] = {k: v for k, v in predictor.provenance().items() if k in ("depth", "semantic")}
        atomic_write_text(meta_path, json.dumps(meta, indent=2) + "\n")
        _write_frames(predictor, seq, todo, chunk, has_probs, folder, quiet)
        meta.update(complete=True, frames_written=n_written)
        atomic_write_text(meta_path, json.dumps(meta, indent=2) + "\n")
        summary.append((seq.name, n_written, len(seq) - n_written, folder))
    for name, n_written, n_skipped, folder in summary:
        click.echo(f"{name}: {n_written} frames written, {n_skipped} already there, in {folder}")
