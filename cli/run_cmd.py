"""``frontend-eval run`` (the ablation sweep), ``table`` (rebuild a run's tables and plots) and ``compare``."""

from __future__ import annotations

import logging
from pathlib import Path

import click

from frontend_eval.evaluation.protocols import Method, Protocol
from frontend_eval.frontend.settings import SETTINGS

from .common import command_line, default_predictor, handle_errors, kind_option, terminal_log


@click.command()
@click.option("--config", "config_path", default=None,
              help="YAML config or preset (kitti, scannet, synthetic); default by dataset kind.")
@click.option("--data", "root", type=click.Path(file_okay=False, path_type=str), default=None,
              help="Dataset folder (default: the embedded synthetic street and room sets).")
@kind_option
@click.option("--sequences", default=None, help="Comma-separated sequence names (default: all).")
@click.option("--settings", default=",".join(SETTINGS), show_default=True, help="Comma-separated ablation settings.")
@click.option("--methods", default=None,
              help="frontend and/or orb_short, comma-separated [default: frontend,orb_short; frontend for "
                   "--protocol sequence].")
@click.option("--predictor", "predictor_spec", default=None,
              help="simulated (synthetic ground truth), files:DIR (precomputed), sensor (depth sensor), "
                   "network:CKPT (a trained network: `frontend-eval train` folder / checkpoint, TorchScript module, "
                   "or a shipped network's name: network:kitti-small), constant:METRES (every pixel at one depth: "
                   "the floor a prior must beat), multiview:PREDICTOR (PREDICTOR's prediction with the keyframe's "
                   "plane sweep over its neighbours put in, poses from ORB: multiview:network:kitti-small). "
                   "[default: simulated where the frames have depth ground truth (the embedded and synth sets), "
                   "network:kitti-small on a KITTI folder without it]")
@click.option("--snippet-length", type=click.IntRange(min=2), default=None,
              help="Frames per snippet (default: the config's; 5 = KITTI protocol, 30 = ScanNet protocol).")
@click.option("--protocol", type=click.Choice(Protocol.values()), default=Protocol.SNIPPETS.value, show_default=True,
              help="snippets: every snippet of every sequence; sequence: each sequence end to end.")
@click.option("--workers", type=click.IntRange(min=1), default=1, show_default=True,
              help="Worker processes (units of work are shared out; torch threads are split between them).")
@click.option("--device", default="cpu", show_default=True, help="cpu or cuda (cuda:N).")
@click.option("--executor", default="local", show_default=True,
              help="local (this machine: --workers processes) or ray (each unit a Ray task: pip install -e "
                   "\".[ray]\"); results and --resume are the same under both.")
@click.option("--address", default=None,
              help="With --executor ray: the cluster to join (auto, HOST:PORT or ray://HOST:10001) [default: a "
                   "local Ray instance, started and stopped with the run].")
@click.option("--resume", is_flag=True, help="Finish a killed run in --out: compute only what is missing.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=str), default=None,
              help="Run folder [default: runs/embedded, or runs/<data folder name>].")
@click.pass_context
@handle_errors
def run(ctx, config_path, root, kind, sequences, settings, methods, predictor_spec, snippet_length, protocol, workers,
        device, executor, address, resume, quiet, out_dir):
    """Sweep the paper's five settings (and the ORB baseline) over every snippet of a dataset folder, score them
    (Zhou ATE, sim(3) ATE, mIoU) and write the paper's Tables I-IV, plots and per-snippet numbers.

    \b
    With no --data: renders (once, cached) a synthetic street set and a synthetic room set and runs the
    KITTI-style protocol (5-frame snippets, Zhou ATE) on the street and the ScanNet-style protocol (30-frame
    snippets, aligned ATE RMSE, mIoU raw vs fused) on the room, under all five settings.
    \b
    RUN/snippets.csv            one row per sequence x snippet x method/setting
    RUN/segmentation.csv        per snippet and class: tp, fp, fn of the raw and fused labels
    RUN/trajectories/...        per snippet in TUM format (evo_ape reads them), ground truth beside
    RUN/tables/                 Tables I-IV as Markdown, LaTeX (booktabs) and CSV
    RUN/figures/                ATE distributions, the outlier-mask figure, trajectories and point clouds
    RUN/manifest.json           status (complete / partial / failed), checksums; parts/ per unit
    RUN/config.yaml, inputs.json, versions.json

    \b
    Ctrl-C (or SIGTERM) keeps every finished unit, marks the tables partial and exits 130 (143);
    the same command with --resume computes only what is missing, from the same config and inputs.
    """
    from frontend_eval.atomic import writable_folder
    from frontend_eval.config import default_config_for, load_config
    from frontend_eval.datasets import open_dataset
    from frontend_eval.errors import ConfigError
    from frontend_eval.frontend.settings import parse_settings
    from frontend_eval.reporting import tables
    from frontend_eval.runtime import keep_freed_memory_for_reuse, resolve_device
    from frontend_eval.sweep.embedded import ensure_embedded
    from frontend_eval.sweep.executors import make_executor
    from frontend_eval.sweep.plan import Source, parse_methods, parse_sequences
    from frontend_eval.sweep.sweep import SweepOptions, run_sweep

    setting_list = parse_settings(settings)
    protocol = Protocol(protocol)
    method_list = parse_methods(methods or ("frontend" if protocol == Protocol.SEQUENCE else "frontend,orb_short"))
    if protocol == Protocol.SEQUENCE and Method.ORB_SHORT in method_list:
        raise ConfigError("orb_short runs on snippets only (it initialises from a snippet's first two frames): "
                          "drop it from --methods for --protocol sequence")
    resolve_device(device)
    workers_given = ctx.get_parameter_source("workers") == click.core.ParameterSource.COMMANDLINE
    runner = make_executor(executor, workers, address, workers_given)  # bad --executor / --address: before any work
    cfg = load_config(config_path) if config_path else None
    seq_names = parse_sequences(sequences)
    out_dir = out_dir or ("runs/embedded" if root is None else f"runs/{Path(root).resolve().name}")
    writable_folder(out_dir, "run folder")  # before the embedded sets are rendered or any data is read
    if root is None:
        if seq_names:
            raise ConfigError("--sequences needs --data (the embedded default runs its own sequences)")
        with terminal_log(logging.WARNING if quiet else logging.INFO):  # --quiet: not the rendering lines either
            sets = ensure_embedded()
        predictor_spec = predictor_spec or "simulated"
        sources = [Source(str(sets["street"]), "kitti_odometry", cfg or load_config("synthetic"), predictor_spec,
                          label="street"),
                   Source(str(sets["room"]), "scannet", cfg or load_config("scannet"), predictor_spec, label="room")]
    else:
        size = None if cfg is None or cfg.dataset.height is None else (cfg.dataset.height, cfg.dataset.width)
        ds = open_dataset(root, kind=kind or (cfg.dataset.kind if cfg else None), size=size)
        predictor_spec = predictor_spec or default_predictor(root, ds, seq_names)
        sources = [Source(str(root), ds.kind, cfg or default_config_for(ds.kind), predictor_spec, seq_names,
                          label=Path(root).resolve().name)]
    keep_freed_memory_for_reuse()
    opts = SweepOptions(tuple(setting_list), tuple(method_list), protocol, snippet_length, workers, device, quiet,
                        executor, address)
    resume_command = command_line(ctx, {"out_dir": out_dir, "resume": True})
    snip, seg, n_run = run_sweep(sources, opts, out_dir, resume=resume, resume_command=resume_command,
                                 executor=runner)
    click.echo(tables.format_all_markdown(tables.build_tables(snip, seg)))
    click.echo(f"{len(snip)} snippet results ({outcome_counts(snip)}) in {out_dir} ({n_run} batches run now)",
               err=True)


def outcome_counts(snip) -> str:
    """ "N failed" of a run's snippets.csv rows, and ", M not scored: no ground truth" where any are."""
    from frontend_eval.reporting.tables import _normalise, _unscored

    d = _normalise(snip)
    n_failed = int(d["failed"].sum()) if len(d) else 0
    n_unscored = int(_unscored(d).sum()) if len(d) else 0
    return f"{n_failed} failed" + (f", {n_unscored} not scored: no ground truth" if n_unscored else "")


@click.command()
@click.argument("run_dir", type=click.Path(file_okay=False, path_type=str))
@handle_errors
def table(run_dir):
    """Rebuild the tables and plots of RUN_DIR from its snippets.csv (and segmentation.csv) and print them.

    \b
    Every file is checked against the run's manifests first: a part that fails its check is an error naming it
    (`run --resume` computes it again); a snippets.csv that does not match is rebuilt from the verified parts.
    A run that did not finish gets tables headed 'partial: N of M units'."""
    from frontend_eval.reporting import tables
    from frontend_eval.sweep.lock import RunLock
    from frontend_eval.sweep.store import load_run
    from frontend_eval.sweep.sweep import write_reports

    if not Path(run_dir).is_dir():
        raise click.BadParameter(f"{run_dir}: no such folder", param_hint="RUN_DIR")
    with RunLock(run_dir, purpose="table"):
        snip, seg, note = load_run(run_dir, write=True)
        write_reports(Path(run_dir), snip, seg, note)
    if note:
        click.echo(f"{run_dir}: {note}", err=True)
    click.echo(tables.format_all_markdown(tables.build_tables(snip, seg), note))


@click.command()
@click.argument("run_a", type=click.Path(file_okay=False, path_type=str))
@click.argument("run_b", type=click.Path(file_okay=False, path_type=str))
@handle_errors
def compare(run_a, run_b):
    """Per protocol, sequence, method and setting: mean ATEs of RUN_A and RUN_B, their differences (B - A) and the
    failed counts (a regression check)."""
    from frontend_eval.reporting import tables
    from frontend_eval.sweep.store import load_run

    runs = []
    for run_dir in (run_a, run_b):
        with terminal_log(prefix="warning: "):  # what is said about a run compared is a warning here
            snip, _, note = load_run(run_dir)
        if note:
            click.echo(f"warning: {run_dir}: {note}", err=True)
        runs.append(snip)
    diff = tables.compare_runs(*runs, names=(run_a, run_b))
    click.echo(diff.to_string(index=False, float_format=lambda x: f"{x:.4f}"))
