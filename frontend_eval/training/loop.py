"""The training loop of `frontend-eval train`: epochs of Adam steps over shuffled samples, a progress bar, a
checkpoint per epoch (``epoch_NNNN.pt`` weights, ``last.pt`` weights + optimiser for ``--resume``), a CSV log of the
losses (``losses.csv``) and a PNG of a sample frame's predictions per epoch (``samples/epoch_NNNN.png``).

Deterministic: the initial weights come from ``seed``, and epoch e's sample order and flips from
``numpy.random.default_rng([seed, e])``, so a run resumed after epoch k continues exactly as an uninterrupted one.
On the CPU the numbers do not depend on ``training.workers`` or ``training.amp``.

The task interface (DepthTask, SemanticTask, LabelledDepthTask; ``_make_task`` picks one) splits a step in two:

- ``task.make_batch(indices, flips) -> tuple`` of CPU tensors for the samples ``indices`` (mirrored where
  ``flips``): a pure function of its arguments and ``task.data`` (no randomness, no device, no network), because
  with ``training.workers > 0`` DataLoader worker processes call it (forked on Linux; ``task.data`` pickles for a
  spawned worker) and only the order of the batches may matter;
- ``task.loss_on(batch, step: int) -> (loss, parts)``: moves ``batch`` to ``task.device`` (``precision.to_device``:
  non-blocking from the pinned memory DataLoader gives on CUDA), runs the networks and returns the scalar loss tensor
  and a dict of floats for losses.csv (``parts["total"]`` is the progress bar's). ``step`` is the optimiser step
  about to be taken (0-based over the whole run): seed anything random in the step from it (and
  ``params.seed``), never from a global generator. With AMP (``training.amp`` on CUDA) the loop calls it under
  ``torch.autocast``: compute the loss in float32 inside ``precision.full_precision(self.device)`` on the network
  outputs cast by ``precision.as_float32`` (see ``precision``);
- ``task.loss(indices, flips, step=0)`` is ``loss_on(make_batch(indices, flips), step)``.

With AMP the backward pass and the Adam step go through a ``torch.amp.GradScaler`` when the autocast type is float16
(``precision.precision_for``; its state is saved in ``last.pt``). losses.csv records each epoch's ``seconds`` and
``steps_per_second`` (steps over the wall time of the epoch's steps, batches included, evaluation not).

Under ``torchrun`` (WORLD_SIZE > 1) the processes train one run with DistributedDataParallel, ``batch_size`` the
global batch split over them, as one process would (``distributed``); rank 0 writes the files.
"""

from __future__ import annotations

import io
import logging
import math
import multiprocessing
import os
import time
from collections.abc import Sequence as Seq
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from .. import __version__
from ..atomic import atomic_write_text
from ..datasets.base import Sequence
from ..errors import ConfigError, DataError, FrontendEvalError
from ..networks.checkpoint import LAST, load_checkpoint, save_checkpoint
from ..runtime import resolve_device
from . import distributed as dist
from .depth import DepthTask
from .params import TrainingParams
from .precision import precision_for
from .labels import DepthLabelFrames
from .semantic import SemanticTask
from .supervised import LabelledDepthTask
from .windows import LabelledFrames, TrainingWindows

log = logging.getLogger(__name__)

__all__ = ["LOG_NAME", "TrainingDiverged", "TrainResult", "epoch_order", "train"]

LOG_NAME = "losses.csv"
MODELS = ("depth", "semantic")
#: Parameters that may differ between a run and its --resume (everything else must match).
RESUMABLE = ("epochs", "sample_frame", "workers", "amp")
_LOSS = "__loss__"  # the loss among a DDP step's all-reduced parts


class TrainingDiverged(FrontendEvalError):
    """The loss became NaN or infinite; the last good checkpoint is kept."""


@dataclass(frozen=True)
class TrainResult:
    """What a training run left in ``out_dir``."""

    out_dir: Path
    epochs: int  # epochs completed in total
    steps: int  # optimiser steps in total
    checkpoint: Path  # last.pt
    log: pd.DataFrame  # losses.csv, one row per epoch


def epoch_order(n: int, steps: int, batch: int, seed: int, epoch: int, flip: bool) -> tuple[np.ndarray, np.ndarray]:
    """Sample indices (steps, batch) of epoch ``epoch`` (successive permutations of range(n)) and their flips."""
    rng = np.random.default_rng([int(seed), int(epoch)])
    need = steps * batch
    order = np.concatenate([rng.permutation(n) for _ in range(math.ceil(need / n))])[:need]
    flips = rng.random(need) < 0.5 if flip else np.zeros(need, bool)
    return order.reshape(steps, batch), flips.reshape(steps, batch)


class _Raised:
    """A FrontendEvalError a DataLoader worker met in ``make_batch``, re-raised as itself in the training process
    (DataLoader would turn a DataError into a RuntimeError)."""

    def __init__(self, error: Exception):
        self.error = error


class _EpochBatches(torch.utils.data.Dataset):
    """Map-style dataset of one epoch: item k is ``make_batch(order[k], flips[k])``."""

    def __init__(self, make_batch, order: np.ndarray, flips: np.ndarray):
        self.make_batch, self.order, self.flips = make_batch, order, flips

    def __len__(self) -> int:
        return len(self.order)

    def __getitem__(self, k: int):
        try:
            return self.make_batch(self.order[k], self.flips[k])
        except FrontendEvalError as e:
            return _Raised(e)


def _as_is(batch):
    """DataLoader's collate_fn with batch_size=None: the task's batch as it built it (a tuple stays a tuple)."""
    return batch


def _seed_worker(worker_id: int) -> None:
    """Seed numpy's and random's global generators in a worker from its torch seed (set by DataLoader from the
    loader's own generator): batches are pure, but a stray draw would then still repeat from run to run."""
    import random

    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    random.seed(seed)


#: How workers start: fork where the OS has it (no pickling of the task, no re-import of torch per epoch; the
#: workers only build CPU tensors from numpy arrays, so neither CUDA nor the parent's OpenMP threads are used in
#: them, and DataLoader sets their torch threads to 1), else the platform's default (spawn: task.data pickles).
_WORKER_CONTEXT = "fork" if "fork" in multiprocessing.get_all_start_methods() else None


def _epoch_batches(task, order: np.ndarray, flips: np.ndarray, params: TrainingParams, device: torch.device,
                   epoch: int):
    """The epoch's batches, in order: built here (workers = 0) or by a DataLoader's worker processes, pinned on
    CUDA. The loader draws its workers' seeds from a generator of its own, not torch's global one."""
    if params.workers == 0:
        for k in range(len(order)):
            yield task.make_batch(order[k], flips[k])
        return
    loader = torch.utils.data.DataLoader(
        _EpochBatches(task.make_batch, order, flips), batch_size=None, shuffle=False, num_workers=params.workers,
        collate_fn=_as_is, pin_memory=device.type == "cuda", worker_init_fn=_seed_worker,
        generator=torch.Generator().manual_seed(int(params.seed) * 1_000_003 + int(epoch)),
        multiprocessing_context=_WORKER_CONTEXT)
    it = iter(loader)
    try:
        for batch in it:
            if isinstance(batch, _Raised):
                raise batch.error
            yield tuple(batch)
    finally:
        it._shutdown_workers()  # now, not when the iterator is collected (an error, a diverged loss)


def _make_task(model: str, sequences: Seq[Sequence], params: TrainingParams, device: torch.device, labels=None):
    """The data (windows / labelled frames, DataError when unusable) and the task, weights seeded by params.seed."""
    if model == "depth" and params.supervision == "labels":
        if labels is None:
            raise ConfigError("training.supervision is 'labels' but no depth labels were given (train --labels DIR "
                              "or --labels ground-truth)")
        data = DepthLabelFrames(sequences, labels)
        task_cls = LabelledDepthTask
    elif model == "depth":
        data = TrainingWindows(sequences, params.window, params.window_stride)
        task_cls = DepthTask
    elif model == "semantic":
        if params.backbone != "dispnet":
            raise ConfigError(f"training.backbone {params.backbone!r} is for the depth network; the semantic network "
                              "is a DispNet (set training.backbone: dispnet, or use the shipped ESPNet as the semantic "
                              "part of the predictor)")
        data = LabelledFrames(sequences)
        task_cls = SemanticTask
    else:
        raise ConfigError(f"unknown model {model!r} (use one of: {', '.join(MODELS)})")
    torch.manual_seed(params.seed)
    return task_cls(data, params, device)


def _check_resumable(saved: dict, model: str, params: TrainingParams, size: tuple[int, int], path: Path) -> None:
    """ConfigError naming every setting where the run to resume differs from this one."""
    diffs = []
    if saved["model"] != model:
        diffs.append(f"model {saved['model']} vs {model}")
    if tuple(saved["resolution"]) != tuple(size):
        diffs.append(f"resolution {saved['resolution'][0]}x{saved['resolution'][1]} vs {size[0]}x{size[1]}")
    old = dict(saved.get("training", {}))
    for k, v in asdict(params).items():
        if k not in RESUMABLE and k in old and old[k] != v:
            diffs.append(f"training.{k} {old[k]!r} vs {v!r}")
    if diffs:
        raise ConfigError(f"{path}: cannot resume: the saved run differs in " + "; ".join(diffs)
                          + " (use the same config, or another --out)")


def _check_initialisable(saved: dict, task, path: str) -> None:
    """DataError naming the checkpoint when its networks differ from the ones this run trains (a network the
    checkpoint lacks and the task lists in ``optional_at_init`` starts from random weights instead)."""
    diffs = [f"{key} {saved.get(key)!r} vs {v!r}" for key, v in task.architecture().items()
             if saved.get(key) != v and not (saved.get(key) is None and key in task.optional_at_init)]
    if diffs:
        raise DataError(path, "cannot initialise this run from it: its networks differ in " + "; ".join(diffs)
                              + " (set training.width and training.backbone to the checkpoint's, or train from "
                                "scratch)")


def _init_record(saved: dict) -> dict:
    """What a run initialised from ``saved`` records about it (``init`` entry of its checkpoints)."""
    return {"path": os.path.abspath(saved["path"]), "epoch": int(saved["epoch"]), "step": int(saved["step"]),
            "data": dict(saved.get("data", {})), "resolution": list(saved["resolution"])}


def _read_log(out_dir: Path, upto_epoch: int) -> list[dict]:
    """The rows of an existing losses.csv up to epoch ``upto_epoch`` (a resumed run rewrites what came later)."""
    path = out_dir / LOG_NAME
    if not path.is_file():
        return []
    df = pd.read_csv(path)
    return df[df["epoch"] <= upto_epoch].to_dict("records")


def _sample_index(task, params: TrainingParams) -> int:
    """The sample's window / frame index: the one whose target is params.sample_frame of the first sequence,
    else the middle one of the first sequence."""
    if hasattr(task.data, "windows"):
        items = [(w.sequence, w.target) for w in task.data.windows]
    else:
        items = list(task.data.frames)
    first = [i for i, (si, _) in enumerate(items) if si == 0] or list(range(len(items)))
    if params.sample_frame >= 0:
        hit = [i for i in first if items[i][1] == params.sample_frame]
        if hit:
            return hit[0]
    return first[len(first) // 2]


def _write_sample(task, index: int, path: Path, title: str) -> None:
    """The per-epoch PNG: image, inverse depth and mask (depth) or predicted and true labels (semantic)."""
    from ..reporting.plots import plot_training_sample
    from ..reporting.pointcloud import class_palette

    s = task.sample(index)
    if task.model == "depth":
        panels = [("image", s["image"], None),
                  ("predicted inverse depth (1/m, network scale)", s["inv_depth"], "magma"),
                  ("outlier mask W(p) (expected inlier probability)", s["mask"], "viridis")]
    else:
        pal = class_palette(task.data.class_names)

        def color(lab):
            out = np.zeros(lab.shape + (3,), np.uint8)
            ok = lab < len(pal)
            out[ok] = pal[lab[ok]]
            return out

        panels = [("image", s["image"], None), ("predicted classes", color(s["labels"]), None),
                  ("ground truth (black: ignored)", color(s["ground_truth"]), None)]
    plot_training_sample(panels, path, title)


def _start(model: str, task, params: TrainingParams, optimizer, out_dir: Path, resume: bool,
           init: str | Path | None, scaler=None) -> tuple[int, int, list[dict], dict | None]:
    """Where ``train`` starts: (epochs done, steps done, losses.csv rows so far, the ``init`` record); loads the
    weights (and optimiser and GradScaler state) of the run to resume from ``last.pt`` or the ``init`` checkpoint
    into ``task``."""
    size = task.data.size
    last = out_dir / LAST
    start_epoch, step, rows = 0, 0, []
    if init is not None and not Path(init).exists():
        raise DataError(init, "the --init checkpoint does not exist (give a `frontend-eval train` checkpoint file "
                              "or output folder)")
    init_saved = load_checkpoint(init, model) if init is not None else None
    init_info = None
    if last.is_file():
        if not resume:
            raise ConfigError(f"{out_dir}: holds a training run already ({LAST}); pass --resume to continue it, "
                              "or choose another --out")
        saved = load_checkpoint(last)
        _check_resumable(saved, model, params, size, last)
        init_info, started = saved.get("init"), (saved.get("init") or {}).get("path")
        if init_saved is not None and started != os.path.abspath(init_saved["path"]):
            raise ConfigError(f"{last}: cannot resume with --init {init_saved['path']}: the saved run started from "
                              f"{started or 'random weights'}")
        task.load(saved)
        if "optimizer" in saved:
            optimizer.load_state_dict(saved["optimizer"])
        if scaler is not None and scaler.is_enabled() and saved.get("scaler"):
            scaler.load_state_dict(saved["scaler"])
        start_epoch, step = int(saved["epoch"]), int(saved["step"])
        rows = _read_log(out_dir, start_epoch)
        log.info("resuming %s after epoch %s (step %s)", last, start_epoch, step)
    else:
        if resume:
            log.info("nothing to resume in %s: starting a new run", out_dir)
        if init_saved is not None:
            _check_initialisable(init_saved, task, init_saved["path"])
            task.load(init_saved)
            for key in task.optional_at_init:
                if init_saved.get(key) is None:
                    log.info("%s has no %s: that network starts from random weights", init_saved["path"],
                             key.replace("_architecture", "").replace("_", " ") + " network")
            init_info = _init_record(init_saved)
            log.info("initialised from %s (epoch %s, step %s)", init_saved["path"], init_saved["epoch"],
                     init_saved["step"])
    return start_epoch, step, rows, init_info


def train(
    model: str,
    sequences: Seq[Sequence],
    params: TrainingParams,
    out_dir: str | Path,
    *,
    device: str = "cpu",
    resume: bool = False,
    init: str | Path | None = None,
    progress: bool = True,
    data_info: dict | None = None,
    labels=None,
) -> TrainResult:
    """Train the ``model`` ("depth": self-supervised DispNet + mask with PoseNet; "semantic": supervised DispNet)
    on ``sequences`` for ``params.epochs`` epochs into ``out_dir`` (module doc: files, determinism).

    ``init``: a checkpoint (file or training folder) of the same model and architecture whose weights a new run
    starts from, as the paper fine-tunes from pretrained depth weights; the optimiser starts afresh and epochs count
    from 1. A resumed run takes its weights from ``last.pt`` and only checks that ``init`` names the same start.
    ``labels``: where a ``training.supervision: labels`` depth run takes its inverse-depth labels (one
    ``training.labels`` source for every sequence, or a list of them, one per sequence).

    Started by torchrun (WORLD_SIZE > 1), every process runs this: DistributedDataParallel over the processes with
    ``params.batch_size`` the global batch, the same run as one process, rank 0 writing the files (``distributed``:
    the process group is created and destroyed here unless the caller made one)."""
    world = dist.World.from_env()
    dist.check_batch(params.batch_size, world)
    dev = dist.device_for(resolve_device(device), world)
    created = dist.init(world, dev) if world.distributed else False
    try:
        with dist.quiet_logs(world):
            return _train(model, sequences, params, Path(out_dir), dev, world, resume, init,
                          progress and world.is_rank0, data_info, labels)
    finally:
        dist.teardown(created)


def _setup(model, sequences, params, out_dir, dev, resume, init, labels):
    """(task, optimiser, precision, GradScaler, (epochs done, steps done, losses.csv rows, init record))."""
    task = _make_task(model, sequences, params, dev, labels)
    optimizer = torch.optim.Adam(task.param_groups(), lr=params.learning_rate, betas=(params.adam_beta1, 0.999))
    precision = precision_for(dev, params.amp)
    scaler = precision.scaler()
    if precision.dtype is not None:
        log.info("mixed precision on %s: %s", dev, precision.name)
    started = _start(model, task, params, optimizer, out_dir, resume, init, scaler)
    return task, optimizer, precision, scaler, started


def _setup_everywhere(world: dist.World, *args):
    """``_setup`` on every rank; under DDP every rank fails if one does (alone in a collective, the others would
    wait for the timeout) or if they found different runs to continue."""
    if not world.distributed:
        return _setup(*args)
    try:
        setup, failure = _setup(*args), None
    except Exception as e:  # noqa: BLE001 - re-raised by agree, on every rank
        setup, failure = None, e
    dist.agree(world, failure, None if setup is None else tuple(setup[4][:2]))
    return setup


def _forward(task, batch, step: int, precision, world: dist.World, wrapped: dict, offset: int,
             dev: torch.device) -> tuple[torch.Tensor, dict[str, float], float]:
    """(loss, logged parts, loss value) of ``task.loss_on``; under DDP the parts and the value are the global
    batch's (all-reduced: every rank gets them)."""
    with dist.stepping(task, wrapped, world, offset), precision.autocast():
        loss, parts = task.loss_on(batch, step)
    if not world.distributed:
        return loss, parts, float(loss.detach())
    parts = dist.global_parts({**parts, _LOSS: float(loss.detach())}, world, dev)
    value = parts.pop(_LOSS)
    return loss, parts, value


def _save_epoch(task, model: str, row: dict, rows: list[dict], out_dir: Path, content: dict, optimizer, scaler,
                sample: int, epochs: int) -> None:
    """Rank 0's end of an epoch: evaluate into ``row``, write epoch_NNNN.pt, last.pt, losses.csv and the sample
    PNG, log the epoch's line."""
    epoch = row["epoch"]
    row.update(task.evaluate())
    rows.append(row)
    save_checkpoint(out_dir / f"epoch_{epoch:04d}.pt", content)
    extra = {"scaler": scaler.state_dict()} if scaler.is_enabled() else {}
    save_checkpoint(out_dir / LAST, {**content, "optimizer": optimizer.state_dict(), **extra})
    buf = io.StringIO()
    pd.DataFrame(rows).to_csv(buf, index=False)
    atomic_write_text(out_dir / LOG_NAME, buf.getvalue())
    _write_sample(task, sample, out_dir / "samples" / f"epoch_{epoch:04d}.png", f"{model} network, epoch {epoch}")
    shown = {k: v for k, v in row.items() if k not in ("epoch", "step", "learning_rate")}
    log.info("epoch %s/%s: %s", epoch, epochs, ", ".join(
        f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in shown.items()))


def _train(model, sequences, params, out_dir: Path, dev: torch.device, world: dist.World, resume, init, progress,
           data_info, labels) -> TrainResult:
    """``train`` in this process (one of ``world``'s), on ``dev``."""
    from tqdm import tqdm

    task, optimizer, precision, scaler, (start_epoch, step, rows, init_info) = _setup_everywhere(
        world, model, sequences, params, out_dir, dev, resume, init, labels)
    size = task.data.size
    last = out_dir / LAST
    if world.is_rank0:
        out_dir.mkdir(parents=True, exist_ok=True)
    wrapped = dist.wrap_networks(task, dev, world) if world.distributed else {}
    offset = world.rank * (params.batch_size // world.size)  # this rank's first sample in each global batch

    n = len(task.data)
    steps = params.steps_per_epoch or math.ceil(n / params.batch_size)
    sample = _sample_index(task, params)
    kind = "windows" if hasattr(task.data, "windows") else "labelled frames"
    info = {"samples": n, "kind": kind, **(data_info or {})}
    task.train(True)
    for epoch in range(start_epoch, params.epochs):
        t0 = time.perf_counter()
        order, flips = epoch_order(n, steps, params.batch_size, params.seed, epoch, params.flip)
        if world.distributed:
            order, flips = dist.share_of(order, flips, world)
        sums: dict[str, float] = {}
        bar = tqdm(range(steps), desc=f"{model} epoch {epoch + 1}/{params.epochs}", unit="step", disable=not progress,
                   dynamic_ncols=True, leave=False)
        batches = _epoch_batches(task, order, flips, params, dev, epoch)
        try:
            for k, batch in zip(bar, batches):
                loss, parts, value = _forward(task, batch, step, precision, world, wrapped, offset, dev)
                if not math.isfinite(value):
                    raise TrainingDiverged(f"{out_dir}: the {model} loss became {value} at epoch {epoch + 1}, "
                                           f"step {k + 1}; the last good checkpoint is "
                                           f"{last if last.is_file() else 'none'} (lower training.learning_rate)")
                optimizer.zero_grad(set_to_none=True)
                scaler.scale(loss).backward()
                scaler.step(optimizer)
                scaler.update()
                step += 1
                for key, v in parts.items():
                    sums[key] = sums.get(key, 0.0) + v
                bar.set_postfix(loss=f"{parts['total']:.4f}")
        finally:
            batches.close()
            bar.close()
        if dev.type == "cuda":
            torch.cuda.synchronize(dev)
        seconds = time.perf_counter() - t0
        row = {"epoch": epoch + 1, "step": step, "seconds": round(seconds, 3),
               "steps_per_second": round(steps / seconds, 3), "learning_rate": params.learning_rate}
        row.update({key: v / steps for key, v in sums.items()})
        if world.is_rank0:  # rank 0 evaluates and writes; the others wait for it
            content = {"model": model, **task.checkpoint_content(), "resolution": [int(size[0]), int(size[1])],
                       "epoch": epoch + 1, "step": step, "training": asdict(params), "precision": precision.name,
                       "data": info, "init": init_info, "frontend_eval_version": __version__}
            _save_epoch(task, model, row, rows, out_dir, content, optimizer, scaler, sample, params.epochs)
        else:
            rows.append(row)
        dist.barrier(world, dev)
    return TrainResult(out_dir, max(params.epochs, start_epoch), step, last, pd.DataFrame(rows))
