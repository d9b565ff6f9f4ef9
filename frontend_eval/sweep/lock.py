"""An exclusive lock on a RUN folder, so that two ``frontend-eval run`` (or a run and a ``table``) never write into
the same folder at once.

``RUN/.lock`` holds who has the folder (pid, host, start time, command) as JSON, and is kept locked with
``flock`` for as long as the holder runs: the kernel releases that lock when the process dies, however it dies, so
a lock file left behind by a dead process is recognised as stale and taken over (with a message). A lock file left
by a process on another host is refused instead: whether that process still runs cannot be checked from here.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
import shlex
import socket
import sys
from pathlib import Path

from ..errors import ConfigError
from .layout import RunLayout

log = logging.getLogger(__name__)

try:  # POSIX; elsewhere only the pid / host record protects the folder
    import fcntl
except ImportError:  # pragma: no cover - not on Linux / macOS
    fcntl = None


class RunLocked(ConfigError):
    """The RUN folder is held by another live process (or by one on another host)."""


def _pid_alive(pid: int) -> bool:
    """True when a process with this pid exists on this host."""
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True
    return True


def _describe(holder: dict) -> str:
    return (f"pid {holder.get('pid', '?')} on host {holder.get('host', '?')} since {holder.get('started', '?')}"
            f" ({holder.get('command', '?')})")


class RunLock:
    """``with RunLock(run_dir):`` holds ``run_dir/.lock`` exclusively (RunLocked if another process does)."""

    def __init__(self, run_dir: str | Path, purpose: str = "run"):
        layout = RunLayout(run_dir)
        self.run = layout.root
        self.path = layout.lock
        self.purpose = purpose
        self._fd: int | None = None

    def __enter__(self) -> RunLock:
        self.acquire()
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def _read(self, fd: int) -> dict:
        try:
            os.lseek(fd, 0, os.SEEK_SET)
            text = os.read(fd, 65536).decode("utf-8", "replace").strip()
            return json.loads(text) if text else {}
        except (OSError, ValueError):
            return {"pid": "?", "host": "?", "started": "?", "command": "unreadable lock file"}

    def acquire(self) -> None:
        """Take the lock (see the module docstring); RunLocked naming the holder when it is taken."""
        self.run.mkdir(parents=True, exist_ok=True)
        me = {"pid": os.getpid(), "host": socket.gethostname(), "purpose": self.purpose,
              "started": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
              "command": shlex.join(["frontend-eval", *sys.argv[1:]]) if sys.argv else "frontend-eval"}
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            if fcntl is not None:
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:
                    holder = self._read(fd)
                    os.close(fd)
                    raise RunLocked(f"{self.path}: {self.run} is in use by {_describe(holder)}: wait for it to "
                                    "finish, or choose another --out") from None
            try:  # a holder that releases unlinks the file: lock the file that is at the path now
                same = os.stat(self.path).st_ino == os.fstat(fd).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        old = self._read(fd)
        if old:
            if old.get("host") != me["host"]:
                os.close(fd)
                raise RunLocked(f"{self.path}: {self.run} is held by {_describe(old)}; whether that process still "
                                "runs cannot be checked from this host: if no run is active there, delete the file")
            if fcntl is None and _pid_alive(old.get("pid", -1)):  # pragma: no cover - no flock: trust the pid
                os.close(fd)
                raise RunLocked(f"{self.path}: {self.run} is in use by {_describe(old)}")
            log.info("%s: taking over the stale lock of %s: that process is no longer running", self.path,
                     _describe(old))
        os.ftruncate(fd, 0)
        os.lseek(fd, 0, os.SEEK_SET)
        os.write(fd, (json.dumps(me) + "\n").encode("utf-8"))
        os.fsync(fd)
        self._fd = fd

    def release(self) -> None:
        """Remove the lock file and let go of the lock (the file first, while still holding it)."""
        if self._fd is None:
            return
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass
        finally:
            os.close(self._fd)
            self._fd = None
