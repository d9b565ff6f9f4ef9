"""``frontend-eval run`` as a library call: plan, run (resuming), merge, and write the tables and plots.

The RUN folder is locked for the whole sweep (``lock``). A sweep stopped by SIGINT / SIGTERM merges what finished,
marks the run and its tables ``partial: N of M units`` and raises ``RunInterrupted`` (the CLI exits 130 / 143 with
the command that resumes it); one stopped by an error (bad input found mid-run) marks them ``failed`` with the
error, then re-raises it. Only a run whose every unit finished is ``complete``.
"""

from __future__ import annotations

import logging
import platform
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from ..configio import to_dict
from ..errors import Interrupted, RunInterrupted, describe
from ..evaluation.protocols import Method, Protocol, Scoring
from ..frontend.settings import SETTINGS, Setting
from . import manifest as M
from .executors import make_executor
from .fingerprint import fingerprint_sha256, sweep_fingerprint
from .layout import GROUND_TRUTH, POINT_CLOUD, RunLayout, method_label
from .lock import RunLock
from .plan import Source, plan_units
from .store import RunStore

log = logging.getLogger(__name__)


@dataclass
class SweepOptions:
    """The command-line choices of a sweep (besides the sources)."""

    settings: tuple[Setting, ...]
    methods: tuple[Method, ...]
    protocol: Protocol = Protocol.SNIPPETS
    snippet_length: int | None = None
    workers: int = 1
    device: str = "cpu"
    quiet: bool = False
    executor: str = "local"  # local | ray (executors)
    address: str | None = None  # a Ray cluster to join (None: start a local instance)


def resolved_config(sources: list[Source], opts: SweepOptions) -> str:
    """config.yaml of a run: the options and, per source, its folder, predictor and full configuration."""
    doc = {
        "options": {"settings": [s.name for s in opts.settings], "methods": [m.value for m in opts.methods],
                    "protocol": opts.protocol.value, "snippet_length": opts.snippet_length},
        "sources": [{"root": str(Path(s.root).resolve()), "kind": s.kind, "label": s.label, "predictor": s.predictor,
                     "sequences": list(s.sequences), "config": _identity(s.config)} for s in sources],
    }
    return "# frontend-eval run: the resolved configuration (a --resume must match it)\n" + yaml.safe_dump(
        doc, sort_keys=False)


def _identity(config) -> dict:
    """A source's configuration as a run's identity: all of it but ``execution`` (where units run, never what they
    compute), so a run started by one executor may be resumed by another."""
    doc = to_dict(config)
    doc.pop("execution", None)
    return doc


def versions(device: str, executor: str = "local") -> dict:
    """Package versions, the git commit of the code, the device and the native kernels' status."""
    import cv2
    import evo
    import matplotlib
    import numpy
    import pandas
    import torch

    from .. import __version__, native

    commit = None
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent, text=True,
                                capture_output=True, timeout=10).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        pass
    return {"frontend_eval": __version__, "git_commit": commit, "python": sys.version.split()[0],
            "platform": platform.platform(), "torch": torch.__version__, "numpy": numpy.__version__,
            "opencv": cv2.__version__, "pandas": pandas.__version__, "evo": getattr(evo, "__version__", None),
            "matplotlib": matplotlib.__version__, "device": device, "executor": executor,
            "torch_threads": torch.get_num_threads(),
            "native_kernels": native.status()}


def _raise_interrupted(signum, frame):
    raise Interrupted(signum)


class _Signals:
    """While inside: SIGTERM raises ``Interrupted`` like SIGINT does (main thread only; else nothing changes)."""

    def __enter__(self):
        self.old = None
        try:
            self.old = signal.signal(signal.SIGTERM, _raise_interrupted)
        except ValueError:  # not the main thread
            pass
        return self

    def __exit__(self, *exc):
        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)


def run_sweep(sources: list[Source], opts: SweepOptions, out: str | Path, resume: bool = False,
              resume_command: str | None = None, executor=None):
    """Run every unit not done yet in ``out``, saving each as it finishes; merge; write tables and plots (see the
    module docstring for interruptions and errors). ``executor`` (``executors``; default: the one ``opts`` names)
    is opened before the RUN folder is touched, so a cluster that cannot be reached leaves nothing there.
    -> (snippets DataFrame, segmentation DataFrame, units run now)."""
    from tqdm import tqdm

    units = plan_units(sources, list(opts.settings), list(opts.methods), opts.protocol, opts.snippet_length)
    inputs = sweep_fingerprint(sources, units)
    config_text = resolved_config(sources, opts)
    resume_command = resume_command or f"frontend-eval run ... --resume --out {out}"
    executor = executor or make_executor(opts.executor, opts.workers, opts.address)
    with RunLock(out), _Signals():
        try:
            executor.open(sources, opts.device, key=M.sha256_text(config_text) + fingerprint_sha256(inputs))
            store = RunStore(out, config_text, versions(opts.device, executor.name), resume, units, inputs,
                             resume_command=resume_command)
            todo = [u for u in units if not store.done(u)]
            figure_unit = None if store.layout.outlier_mask_maps.is_file() else next(
                (u for u in todo if u.method == Method.FRONTEND and u.setting == SETTINGS["full"]
                 and u.protocol != Scoring.SEQUENCE), None)
            if len(todo) < len(units):
                log.info("resuming: %s of %s batches already done", len(units) - len(todo), len(units))
            bar = tqdm(total=sum(len(u.starts) for u in todo), unit="snippet", disable=opts.quiet, desc="sweep",
                       dynamic_ncols=True, file=sys.stderr)
            try:
                executor.run(todo, store.save, lambda u: bar.update(len(u.starts)), figure_unit, store.out)
            except KeyboardInterrupt as exc:
                bar.close()
                _close_incomplete(store, "partial", None)
                raise RunInterrupted(store.out, len(store.done_keys), len(units), resume_command,
                                     getattr(exc, "signum", signal.SIGINT)) from None
            except BaseException as exc:
                bar.close()
                _close_incomplete(store, "failed", str(exc) or describe(exc))
                log.info("%s: stopped after %s of %s units, which are kept; the run and its tables are marked "
                         "failed (fix what the next line names, then: %s)", store.out, len(store.done_keys),
                         len(units), resume_command)
                raise
        finally:
            executor.close()
        bar.close()
        snip, seg = store.merge("complete")
        write_reports(store.out, snip, seg, _note(store.layout))
    return snip, seg, len(todo)


def _note(layout: RunLayout) -> str:
    """The run manifest's status line ('' when complete)."""
    doc, _ = M.read_run_manifest(layout)
    return M.status_line(doc) if doc else ""


def _close_incomplete(store: RunStore, status: str, error: str | None) -> None:
    """Merge what finished and write the tables marked ``status``; a second failure here never hides the first."""
    try:
        snip, seg = store.merge(status, error)
        write_reports(store.out, snip, seg, _note(store.layout))
    except Exception as exc:  # noqa: BLE001 - reported, the original error goes on
        log.warning("%s: could not write the partial tables (%s)", store.out, describe(exc))


def write_reports(run: str | Path, snip, seg, note: str = "") -> dict:
    """Tables (Markdown, LaTeX, CSV) and plots of a run, from its rows (each table headed by ``note``, e.g.
    'partial: 3 of 10 units', where the run is not complete): -> the tables' paths."""
    from ..reporting import plots, tables

    lay = RunLayout(run)
    paths = tables.write_tables(snip, seg, lay.tables, note=note)
    lay.figures.mkdir(parents=True, exist_ok=True)
    for proto, metric in (("kitti_snippets", "zhou_ate"), ("scannet_snippets", "sim3_ate")):
        if (snip["protocol"] == proto).any():
            plots.plot_ate_distribution(snip, lay.ate_figure(proto), protocol=proto, metric=metric, log=True)
    if lay.outlier_mask_maps.is_file():
        with np.load(lay.outlier_mask_maps) as z:
            d = {k: z[k] for k in z.files}
        plots.plot_outlier_mask(d["image"], d["prior_mask"], d["inlier_prob"], lay.outlier_mask_figure,
                                title=f"{d['sequence']} frame {int(d['frame'])}")
    _sequence_plots(lay, snip)
    return paths


def _sequence_plots(lay: RunLayout, snip) -> None:
    """Trajectory plot per whole-sequence run (all settings against the ground truth, or alone where the sequence
    has none) and the point cloud image."""
    from ..reporting import plots
    from ..reporting.pointcloud import read_ply
    from ..trajectory_io import read_tum_trajectory

    seq_rows = snip[snip["protocol"] == "sequence"]
    for (dataset, sequence), grp in seq_rows.groupby(["dataset", "sequence"]):
        gt_file = lay.trajectory("sequence", dataset, sequence, GROUND_TRUTH, 0)
        gt = read_tum_trajectory(gt_file)[1] if gt_file.is_file() else None
        est = {}
        for _, r in grp.iterrows():
            f = lay.trajectory("sequence", dataset, sequence, method_label(Method.FRONTEND, r["setting"]), 0)
            if f.is_file():
                est[r["setting"]] = read_tum_trajectory(f)[1]
        if gt is None and not est:
            continue
        title = str(sequence) if gt is not None else f"{sequence} (no ground truth; the estimates' own scale)"
        plots.plot_trajectories(gt, est, lay.trajectory_figure(sequence), title=title)
        for setting in ("full", *grp["setting"]):
            ply = lay.sequence_output(dataset, sequence, setting) / POINT_CLOUD
            if ply.is_file():
                cloud = read_ply(ply)
                plots.render_point_cloud(cloud["points"], cloud["colors"], lay.point_cloud_figure(sequence, setting))
                break
