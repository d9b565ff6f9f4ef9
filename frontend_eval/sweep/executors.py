"""Where a sweep's units run: in this process, in local worker processes (``--workers N``), or as Ray tasks
(``--executor ray``, see ``ray_executor``). Every executor hands each finished unit to ``save`` in the driver, which
alone writes the RUN folder (parts/ through ``RunStore.save``), so the folder, ``--resume`` and the tables are the
same whichever ran the units.

The interface: ``open(sources, device, key)`` before the RUN folder is touched (connects, checks what it can, raises
ConfigError / DataError on bad input; ``key`` names the sweep, for caches), ``run(units, save, progress,
figure_unit, run_dir)`` and ``close()``.
"""

from __future__ import annotations

import multiprocessing
import signal
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor, as_completed

from ..errors import ConfigError
from .execute import Context, UnitResult, run_unit
from .plan import Source, Unit

EXECUTORS = ("local", "ray")

Save = Callable[[UnitResult], None]
Progress = Callable[[Unit], None]


class LocalExecutor:
    """Units in this process (``workers`` = 1) or in ``workers`` spawned processes, each with its share of torch's
    threads and its own opened datasets."""

    name = "local"

    def __init__(self, workers: int = 1):
        self.workers = int(workers)

    def open(self, sources: list[Source], device: str, key: str = "") -> None:
        self.sources, self.device = sources, device

    def run(self, units: list[Unit], save: Save, progress: Progress, figure_unit: Unit | None, run_dir) -> None:
        import torch

        if self.workers <= 1 or len(units) <= 1:
            ctx = Context(self.sources, self.device, run_dir)
            for u in units:
                save(run_unit(ctx, u, want_figure=u is figure_unit))
                progress(u)
            return
        from ..warning_lines import warnings_shown

        threads = max(1, torch.get_num_threads() // self.workers)
        pool = ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_init_worker,
                                   initargs=(self.sources, self.device, run_dir, threads, warnings_shown()))
        try:
            futures = {pool.submit(_work, u, u is figure_unit): u for u in units}
            for f in as_completed(futures):
                save(f.result())
                progress(futures[f])
        except BaseException:
            for proc in list((getattr(pool, "_processes", None) or {}).values()):  # stop the units in flight now
                proc.terminate()
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown(wait=True)

    def close(self) -> None:
        pass


_CTX: Context | None = None


def _init_worker(sources, device, run_dir, threads, warned=None):
    """A worker process: its own torch thread share and its own opened datasets; SIGINT is the driver's to handle
    (a Ctrl-C reaches the whole process group). ``warned``: where the driver prints its warnings once
    (runtime.show_warnings_once), the messages it printed, so the worker prints only new ones, the same way."""
    import torch

    from ..runtime import keep_freed_memory_for_reuse
    from ..warning_lines import show_warnings_once

    if warned is not None:
        show_warnings_once(warned)
    global _CTX
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    torch.set_num_threads(max(1, threads))
    keep_freed_memory_for_reuse()
    _CTX = Context(sources, device, run_dir)


def _work(unit: Unit, want_figure: bool):
    return run_unit(_CTX, unit, want_figure)


def make_executor(name: str, workers: int = 1, address: str | None = None, workers_given: bool = False):
    """The executor called ``name`` (ConfigError on an unknown one, on --address without Ray, and on --workers
    with Ray: the cluster's resources decide how many Ray units run at once)."""
    if name not in EXECUTORS:
        raise ConfigError(f"unknown executor {name!r} (valid: {', '.join(EXECUTORS)})")
    if name == "local":
        if address is not None:
            raise ConfigError(f"--address {address} needs --executor ray (the local executor runs on this machine)")
        return LocalExecutor(workers)
    if workers_given:
        raise ConfigError(f"--workers {workers} and --executor ray: under Ray the cluster's CPUs and GPUs decide how "
                          "many units run at once (execution.cpus_per_task / gpus_per_task in the config), so Ray "
                          "wins; drop --workers")
    from .ray_executor import RayExecutor

    return RayExecutor(address)


__all__ = ["EXECUTORS", "LocalExecutor", "make_executor"]
