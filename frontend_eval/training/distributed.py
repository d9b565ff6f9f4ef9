"""`frontend-eval train` under ``torchrun`` (DistributedDataParallel): one process per GPU (or CPU share), the same
run as one process with the same config.

``torchrun --nproc_per_node N -m frontend_eval.cli.main train ...`` starts N processes with ``WORLD_SIZE``,
``RANK``, ``LOCAL_RANK``, ``MASTER_ADDR`` and ``MASTER_PORT`` in their environment; ``World.from_env`` reads them
(WORLD_SIZE unset or 1: the plain single-process loop, bit for bit unchanged). Then ``train``:

- joins the process group (``init``: nccl on CUDA, each process on ``cuda:LOCAL_RANK``; gloo on the CPU) with a
  timeout on every collective (``FRONTEND_EVAL_DIST_TIMEOUT`` seconds, default ``DEFAULT_TIMEOUT_S``), so a rank
  that died does not leave the others waiting forever, and destroys it at the end and on error (``teardown``; the
  gloo peers of a failed rank then fail at once). A group that exists already is used and left alone: to train
  several runs in one torchrun process, initialise it once around them (re-creating the default group in one
  torchrun process is not reliable);
- wraps the task's networks in DistributedDataParallel (``wrap_networks``; DDP broadcasts rank 0's weights), used
  only for the training step's forward pass (``stepping``): evaluation, samples and checkpoints use the plain
  modules, so checkpoints hold plain state_dicts (no ``module.`` prefix), load in one process, and ``--resume``
  crosses world sizes both ways. DispNet and PoseNet have no BatchNorm (a network with some gets a warning: its
  batch statistics would be per process);
- keeps ``training.batch_size`` the GLOBAL batch (``check_batch``: divisible by the world size): ``epoch_order``
  keyed by ``training.seed`` gives every rank the single-process order, and rank r takes the contiguous share
  ``share_of`` = positions [r b, (r+1) b) of each global batch, b = batch_size / world size. This explicit,
  deterministic split of the one global order stands in for a DistributedSampler keyed by the seed (whose share
  is strided: which sample of a batch a rank computes does not change the step) and does not depend on
  ``training.workers``;
- makes the DDP average of the ranks' gradients the single-process gradient of the global batch: the tasks' means
  over samples need nothing (equal shares), the losses normalised by a count over the whole batch (valid pixels of
  view synthesis, labelled pixels of cross-entropy) divide by ``shared_denominator`` (the count summed over the
  ranks, over the world size), and photometric augmentation first skips the draws of the samples before the share
  (``share_offset``);
- logs the global values: ``global_parts`` all-reduces each step's logged floats (their mean over ranks is the
  global batch's value), and every rank checks the global loss, so a diverged step stops every rank.

Rank 0 alone evaluates, writes checkpoints, losses.csv and samples, shows progress and logs INFO (``quiet_logs``);
the others wait at a barrier after each epoch. Every rank reads ``--out`` (``last.pt``) and ``--init`` at the start
and ``agree`` makes every rank fail if one does or if they found different starts (multi-node: put ``--out`` on a
file system every node sees); a rank that failed as rank 0 did raises ``SameAsRank0`` (the CLI exits 2 quietly).
"""

from __future__ import annotations

import contextlib
import datetime
import logging
import os
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import torch

from ..errors import ConfigError, FrontendEvalError

__all__ = ["DEFAULT_TIMEOUT_S", "SameAsRank0", "World", "agree", "barrier", "check_batch", "device_for",
           "global_parts", "init", "quiet_logs", "share_of", "share_offset", "shared_denominator", "sharing",
           "stepping", "teardown", "timeout_s", "wrap_networks"]

#: Seconds any collective (and the start-up rendezvous) may wait for the other ranks before failing.
DEFAULT_TIMEOUT_S = 600
TIMEOUT_ENV = "FRONTEND_EVAL_DIST_TIMEOUT"


@dataclass(frozen=True)
class World:
    """This process's place among the training processes (torchrun's environment); size 1 = not distributed."""

    rank: int = 0
    local_rank: int = 0
    size: int = 1

    @classmethod
    def from_env(cls, env=None) -> World:
        """The world torchrun describes in ``env`` (default os.environ): WORLD_SIZE, RANK, LOCAL_RANK."""
        env = os.environ if env is None else env
        if env.get("WORLD_SIZE", "1").strip() in ("", "1"):
            return cls()
        try:
            size = int(env["WORLD_SIZE"])
            rank = int(env.get("RANK", "0") or 0)
            local = int(env.get("LOCAL_RANK", str(rank)) or 0)
        except ValueError:
            raise ConfigError(f"bad torchrun environment: WORLD_SIZE={env.get('WORLD_SIZE')!r} "
                              f"RANK={env.get('RANK')!r} LOCAL_RANK={env.get('LOCAL_RANK')!r} "
                              "(integers expected)") from None
        if size < 1 or not 0 <= rank < size or local < 0:
            raise ConfigError(f"bad torchrun environment: RANK={rank} LOCAL_RANK={local} WORLD_SIZE={size}")
        return cls(rank, local, size)

    @property
    def distributed(self) -> bool:
        """More than one training process."""
        return self.size > 1

    @property
    def is_rank0(self) -> bool:
        """The process that evaluates, writes the files and prints."""
        return self.rank == 0


def check_batch(batch_size: int, world: World) -> None:
    """ConfigError unless the global batch splits evenly over the world's processes."""
    if batch_size % world.size:
        raise ConfigError(f"training.batch_size {batch_size} is not divisible by the {world.size} torchrun processes "
                          "(WORLD_SIZE): it is the global batch, split evenly over them")


def share_of(order: np.ndarray, flips: np.ndarray, world: World) -> tuple[np.ndarray, np.ndarray]:
    """This rank's contiguous share (steps, batch / size) of an epoch's global (steps, batch) order and flips."""
    b = order.shape[1] // world.size
    cols = slice(world.rank * b, (world.rank + 1) * b)
    return order[:, cols], flips[:, cols]


def device_for(device: torch.device, world: World) -> torch.device:
    """The device of this rank: cuda:LOCAL_RANK for a CUDA run (one GPU per process), else ``device``."""
    if not world.distributed or device.type != "cuda":
        return device
    if world.local_rank >= torch.cuda.device_count():
        raise ConfigError(f"LOCAL_RANK {world.local_rank} but this node has {torch.cuda.device_count()} CUDA "
                          "device(s): start at most one process per GPU (torchrun --nproc_per_node)")
    return torch.device("cuda", world.local_rank)


def timeout_s(env=None) -> float:
    """The collectives' timeout in seconds: FRONTEND_EVAL_DIST_TIMEOUT, else DEFAULT_TIMEOUT_S."""
    env = os.environ if env is None else env
    raw = env.get(TIMEOUT_ENV, "")
    try:
        value = float(raw) if raw else float(DEFAULT_TIMEOUT_S)
    except ValueError:
        value = float("nan")
    if not value > 0:
        raise ConfigError(f"{TIMEOUT_ENV}={raw!r}: expected a number of seconds > 0")
    return value


def init(world: World, device: torch.device) -> bool:
    """Join the process group (nccl on CUDA, gloo on the CPU) unless one exists: -> whether this call created it."""
    import torch.distributed as dist

    if not dist.is_available():
        raise ConfigError(f"WORLD_SIZE={world.size} but this torch ({torch.__version__}) has no torch.distributed")
    if dist.is_initialized():
        if dist.get_world_size() != world.size or dist.get_rank() != world.rank:
            raise ConfigError(f"a process group of rank {dist.get_rank()}/{dist.get_world_size()} exists, but the "
                              f"environment says rank {world.rank}/{world.size}")
        return False
    backend = "nccl" if device.type == "cuda" else "gloo"
    if backend == "gloo" and not dist.is_gloo_available():
        raise ConfigError(f"torch {torch.__version__} has no gloo backend for distributed training on the CPU")
    if device.type == "cuda":
        torch.cuda.set_device(device)
    kwargs = {"device_id": device} if device.type == "cuda" else {}
    dist.init_process_group(backend, init_method="env://", rank=world.rank, world_size=world.size,
                            timeout=datetime.timedelta(seconds=timeout_s()), **kwargs)
    return True


def teardown(created: bool) -> None:
    """Destroy the process group ``init`` created (nothing when it found one, or none exists)."""
    import torch.distributed as dist

    if created and dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def barrier(world: World, device: torch.device) -> None:
    """Wait until every rank gets here (a no-op in one process)."""
    if not world.distributed:
        return
    import torch.distributed as dist

    if device.type == "cuda":
        dist.barrier(device_ids=[device.index])
    else:
        dist.barrier()


def agree(world: World, failure: Exception | None, key) -> None:
    """Raise on every rank if any rank's setup failed or the ranks' ``key`` (where they start) differ."""
    if not world.distributed:
        if failure is not None:
            raise failure
        return
    import torch.distributed as dist

    mine = (None if failure is None else f"{type(failure).__name__}: {failure}", key)
    every: list = [None] * world.size
    dist.all_gather_object(every, mine)
    if failure is not None and not world.is_rank0 and every[0][0] == mine[0]:
        raise SameAsRank0(str(failure)) from failure
    if failure is not None:
        raise failure
    failed = [(r, msg) for r, (msg, _) in enumerate(every) if msg is not None]
    if failed:
        r, msg = failed[0]
        raise ConfigError(f"rank {r} of {world.size} failed at the start: {msg}")
    keys = [k for _, k in every]
    if any(k != keys[0] for k in keys):
        raise ConfigError("the torchrun processes found different runs to continue (epoch, step by rank: "
                          + ", ".join(f"{r}: {k}" for r, k in enumerate(keys))
                          + "): put --out (and --init) on a file system every node sees")


class SameAsRank0(FrontendEvalError):
    """This rank failed as rank 0 did, which reports it (the CLI exits 2 without a second error line)."""


def _networks(task) -> dict[str, torch.nn.Module]:
    """The task's networks: its nn.Module attributes with parameters the optimiser trains, by attribute name."""
    trained = {id(p) for p in task.parameters()}
    return {name: m for name, m in vars(task).items()
            if isinstance(m, torch.nn.Module) and any(id(p) in trained for p in m.parameters())}


def wrap_networks(task, device: torch.device, world: World) -> dict[str, torch.nn.Module]:
    """DistributedDataParallel wrappers of the task's networks by attribute name (they broadcast rank 0's weights)."""
    from torch.nn.parallel import DistributedDataParallel as DDP

    nets = _networks(task)
    for name, m in nets.items():
        if any(isinstance(x, torch.nn.modules.batchnorm._BatchNorm) for x in m.modules()):
            logging.getLogger(__name__).warning(
                "%s has BatchNorm layers: under torchrun their batch statistics are per process (batch_size / %s "
                "samples), so the run differs from a single-process one", name, world.size)
    ids = [device.index] if device.type == "cuda" else None
    return {name: DDP(m, device_ids=ids) for name, m in nets.items()}


@dataclass
class _Share:
    """The training step in progress under DDP: the world and where this rank's share starts in the global batch."""

    world: World
    offset: int


_ACTIVE: _Share | None = None


@contextlib.contextmanager
def stepping(task, wrapped: dict[str, torch.nn.Module], world: World, offset: int) -> Iterator[None]:
    """Inside (a step's loss_on): the task's networks are their DDP wrappers and the share is active."""
    global _ACTIVE
    if not wrapped:
        yield
        return
    plain = {name: getattr(task, name) for name in wrapped}
    for name, m in wrapped.items():
        setattr(task, name, m)
    _ACTIVE = _Share(world, int(offset))
    try:
        yield
    finally:
        _ACTIVE = None
        for name, m in plain.items():
            setattr(task, name, m)


def sharing() -> bool:
    """Whether a DDP training step is in progress in this process (inside ``stepping``)."""
    return _ACTIVE is not None


def share_offset() -> int:
    """Position of this rank's first sample in the global batch of the step in progress (0 outside a DDP step)."""
    return 0 if _ACTIVE is None else _ACTIVE.offset


def shared_denominator(count: torch.Tensor, minimum: float | None = None) -> torch.Tensor:
    """Divisor for a batch-count-normalised loss: clamp(sum of count over ranks, minimum) / world size."""
    if _ACTIVE is None:
        return count if minimum is None else count.clamp_min(minimum)
    import torch.distributed as dist

    total = count.detach().to(torch.float64).clone()  # exact for any pixel count
    dist.all_reduce(total)
    if minimum is not None:
        total = total.clamp_min(minimum)
    return (total / _ACTIVE.world.size).to(count.dtype if count.is_floating_point() else torch.float32)


def global_parts(parts: dict[str, float], world: World, device: torch.device) -> dict[str, float]:
    """The means over the ranks of a step's logged floats (every rank gets them): the global batch's values."""
    if not world.distributed:
        return parts
    import torch.distributed as dist

    keys = list(parts)
    t = torch.tensor([float(parts[k]) for k in keys], dtype=torch.float64, device=device)
    dist.all_reduce(t)
    values = (t / world.size).tolist()
    return dict(zip(keys, values))


@contextlib.contextmanager
def quiet_logs(world: World) -> Iterator[None]:
    """While inside, on ranks other than 0: the package's INFO records are dropped (warnings still show)."""
    if world.is_rank0:
        yield
        return
    logger = logging.getLogger("frontend_eval")
    before = logger.level
    logger.setLevel(logging.WARNING)
    try:
        yield
    finally:
        logger.setLevel(before)

