"""``run --executor ray``: each unit of a sweep as one Ray task, on a local Ray instance started for the run (no
``--address``) or on a running cluster (``--address auto``, ``HOST:PORT``, ``ray://HOST:10001``).

- A task asks for ``execution.cpus_per_task`` CPUs (and sets torch to that many threads) and, with ``--device cuda``,
  ``execution.gpus_per_task`` GPUs: Ray then gives it its own GPU (CUDA_VISIBLE_DEVICES), which it uses as ``cuda``.
- A task whose worker process dies (killed, out of memory, node lost) is run again by Ray, up to
  ``execution.max_retries`` times. Tasks return their results; the driver alone writes the RUN folder
  (``executors``), so a dead task never leaves half a part. A whole-sequence unit's maps and point cloud are
  written by the task to a temporary folder on its node and sent back with the result.
- Workers read the datasets at the driver's paths (a shared filesystem): a task first checks they are there and
  names the path and the node where one is not. The frontend_eval package must be installed on every node.
- A task that fails with the tool's own error (bad input: DataError, ConfigError) raises that error in the driver,
  as the local executor does, not Ray's wrapped traceback; the tasks still queued end with the driver's job
  (``close``).
"""

from __future__ import annotations

import dataclasses
import logging
import shutil
import signal
import socket
import tempfile
from pathlib import Path
from urllib.parse import urlsplit

from ..config import ExecutionConfig
from ..errors import ConfigError, DataError, FrontendEvalError
from ..evaluation.protocols import Scoring
from .execute import Context, UnitResult, run_unit
from .plan import Source, Unit

log = logging.getLogger(__name__)

INSTALL_HINT = 'pip install -e ".[ray]" (or pip install "ray>=2.9")'
POLL_S = 0.5  # how often the driver wakes while waiting for tasks (a Ctrl-C is seen within this), s


class ExecutorError(FrontendEvalError):
    """A unit could not be run by the executor (its worker died more often than retries allow)."""


def require_ray():
    """The ray module, or ConfigError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ConfigError(f"--executor ray needs Ray, which is not installed here: {INSTALL_HINT}") from None
    return ray


def address_endpoint(address: str) -> tuple[str, int] | None:
    """(host, port) a cluster address names (``ray://host:port``, ``host:port``), None for ``auto`` / ``local``;
    ConfigError on one that names no port."""
    if address in ("auto", "local"):
        return None
    parts = urlsplit(address if "://" in address else f"gcs://{address}")
    try:
        port = parts.port
    except ValueError:
        port = None
    if not parts.hostname or port is None:
        raise ConfigError(f"--address {address}: expected auto, HOST:PORT or ray://HOST:PORT")
    return parts.hostname, int(port)


def check_reachable(address: str, timeout_s: float) -> None:
    """ConfigError naming ``address`` and ``timeout_s`` when its host and port do not accept a TCP connection."""
    endpoint = address_endpoint(address)
    if endpoint is None:
        return
    try:
        with socket.create_connection(endpoint, timeout=timeout_s):
            pass
    except OSError as exc:
        reason = "timed out" if isinstance(exc, TimeoutError) else (exc.strerror or type(exc).__name__)
        raise ConfigError(f"--address {address}: cannot reach {endpoint[0]}:{endpoint[1]} within {timeout_s:g} s "
                          f"({reason}); is the Ray head running there (ray start --head)?") from None


def node_name() -> str:
    """This process's host name and IP address, for messages."""
    try:
        import ray

        ip = ray.util.get_node_ip_address()
    except Exception:  # noqa: BLE001 - a name for a message only
        ip = "?"
    return f"{socket.gethostname()} ({ip})"


def check_datasets_visible(roots: list[str]) -> None:
    """DataError naming the first dataset folder this node cannot see, and the node."""
    for root in roots:
        if not Path(root).is_dir():
            raise DataError(root, f"not found on Ray node {node_name()}: Ray workers read the datasets at the "
                                  "driver's paths, so put them on a filesystem every node mounts at that path")


def _probe(roots: list[str]) -> str:
    """A task: the datasets are visible here (DataError otherwise): -> the node's name."""
    check_datasets_visible(roots)
    return node_name()


#: Per worker process: the opened datasets and predictors of the last sweep it ran units of.
_CONTEXTS: dict[str, Context] = {}


def _run_task(key: str, sources: list[Source], device: str, unit: Unit, want_figure: bool, threads: int):
    """A task: run one unit in this worker (its Context kept for the next unit of the same sweep); a whole-sequence
    unit's files come back in ``result.files``."""
    import torch

    check_datasets_visible(sorted({s.root for s in sources}))
    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
    ctx = _CONTEXTS.get(key)
    if ctx is None:
        for old in _CONTEXTS.values():
            shutil.rmtree(old.run_dir, ignore_errors=True)
        _CONTEXTS.clear()
        ctx = _CONTEXTS[key] = Context(sources, device, tempfile.mkdtemp(prefix="frontend-eval-ray-"))
    result = run_unit(ctx, unit, want_figure)
    if unit.protocol == Scoring.SEQUENCE:
        result.files = _collect(Path(ctx.run_dir))
    return result


def _collect(folder: Path) -> dict[str, bytes]:
    """{path relative to ``folder``: content} of every file under it, which are then removed."""
    files = {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}
    for child in folder.iterdir():
        shutil.rmtree(child) if child.is_dir() else child.unlink()
    return files


class RayExecutor:
    """Units as Ray tasks (see the module docstring)."""

    name = "ray"

    def __init__(self, address: str | None = None):
        self.address = address
        if address is not None:
            address_endpoint(address)  # a malformed address: before any work
        self.ray = require_ray()
        self._connected = False

    def open(self, sources: list[Source], device: str, key: str = "") -> None:
        """Connect (or start a local instance), then check on a worker that the datasets are visible."""
        ray = self.ray
        sources = [dataclasses.replace(s, root=str(Path(s.root).resolve())) for s in sources]  # as every node sees it
        self.sources, self.key = sources, key
        self.device = "cuda" if str(device).startswith("cuda") else str(device)  # a task's own GPU is its cuda:0
        self.execution = sources[0].config.execution if sources else ExecutionConfig()
        timeout = self.execution.connect_timeout_s
        kwargs = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
        if self.address is not None:
            check_reachable(self.address, timeout)
        handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            ray.init(address=self.address or "local", **kwargs)
        except (ConnectionError, TimeoutError, RuntimeError, ValueError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            where = f"--address {self.address}: cannot join the Ray cluster" if self.address else \
                "--executor ray: cannot start a local Ray instance"
            raise ConfigError(f"{where} ({first})") from None
        finally:
            _restore(handlers)
        self._connected = True
        self._sources_ref = ray.put(sources)
        roots = sorted({s.root for s in sources})
        wait = max(10 * timeout, 60.0)  # a worker process starting on a loaded node can take minutes
        try:
            where = ray.get(ray.remote(_probe).options(num_cpus=0, max_retries=0).remote(roots), timeout=wait)
        except ray.exceptions.RayTaskError as exc:
            raise _unwrap(exc) from None
        except ray.exceptions.GetTimeoutError:
            raise ConfigError(f"--address {self.address or 'local'}: no Ray worker started within {wait:g} s "
                              "(10 x execution.connect_timeout_s)") from None
        log.info("Ray: %s CPUs, %s GPUs; datasets visible on %s", ray.cluster_resources().get("CPU", 0),
                 ray.cluster_resources().get("GPU", 0), where)

    def _options(self, unit: Unit) -> dict:
        ex = self.sources[unit.source].config.execution
        gpus = float(ex.gpus_per_task) if self.device.startswith("cuda") else 0.0
        return dict(num_cpus=int(ex.cpus_per_task), num_gpus=gpus, max_retries=int(ex.max_retries),
                    retry_exceptions=False)

    def run(self, units: list[Unit], save, progress, figure_unit: Unit | None, run_dir) -> None:
        ray = self.ray
        task = ray.remote(_run_task)
        pending = {}
        for u in units:
            opts = self._options(u)
            ref = task.options(**opts).remote(self.key, self._sources_ref, self.device, u, u is figure_unit,
                                              opts["num_cpus"])
            pending[ref] = u
        # On an error or a signal the tasks still pending are left to ``close``: ray.shutdown ends them with the
        # driver's job. (ray.cancel(force=True) racing a task's reply crashed Ray 2.61's core worker here.)
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_S)
            for ref in done:
                unit = pending.pop(ref)
                save(self._result(ref, unit))
                progress(unit)

    def _result(self, ref, unit: Unit) -> UnitResult:
        """The task's result; the tool's own error raised as itself; a worker that died too often: ExecutorError."""
        ray = self.ray
        try:
            return ray.get(ref)
        except ray.exceptions.RayTaskError as exc:
            raise _unwrap(exc) from None
        except (ray.exceptions.WorkerCrashedError, ray.exceptions.NodeDiedError, ray.exceptions.ObjectLostError,
                ray.exceptions.TaskCancelledError) as exc:
            retries = self._options(unit)["max_retries"]
            raise ExecutorError(f"unit {unit.key}: its Ray worker died {retries + 1} times "
                                f"({type(exc).__name__}; execution.max_retries = {retries}); the finished units "
                                "are kept: resume with --resume") from None

    def close(self) -> None:
        if self._connected:
            self.ray.shutdown()
            self._connected = False


def _restore(handlers: dict) -> None:
    """Put back the signal handlers Ray's core worker replaced (its own SIGTERM handler aborts the process, where
    the sweep's keeps the finished units and says how to resume); main thread only."""
    for signum, handler in handlers.items():
        if handler is not None:  # set again even if Python's record is unchanged: the C handler may differ
            try:
                signal.signal(signum, handler)
            except ValueError:  # not the main thread
                pass


def _unwrap(exc) -> BaseException:
    """The exception a Ray task raised, without Ray's wrapper (its own traceback is then the driver's)."""
    cause = getattr(exc, "cause", None)
    return cause if isinstance(cause, BaseException) else exc


__all__ = ["ExecutorError", "RayExecutor", "address_endpoint", "check_datasets_visible", "check_reachable",
           "require_ray"]

