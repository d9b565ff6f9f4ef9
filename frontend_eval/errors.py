"""Named errors for bad input: each one says which file (and line) is wrong and what is wrong with it."""

from __future__ import annotations

import signal
from pathlib import Path


class FrontendEvalError(Exception):
    """Base class of every error the tool raises on purpose (the CLI turns these into one line, exit 2)."""


class DataError(FrontendEvalError):
    """A dataset, trajectory or calibration file is missing, unreadable or malformed.

    ``path`` names the file (or folder), ``line`` the 1-based line where there is one.
    """

    def __init__(self, path: str | Path | None, message: str, line: int | None = None):
        self.path = None if path is None else Path(path)
        self.line = line
        self.message = message
        super().__init__(str(self))

    def __reduce__(self):
        """Pickle by the constructor's arguments (a worker process's error reaches the driver intact)."""
        return (type(self), (self.path, self.message, self.line))

    def __str__(self) -> str:
        where = ""
        if self.path is not None:
            where = f"{self.path}"
            if self.line is not None:
                where += f":{self.line}"
            where += ": "
        return f"{where}{self.message}"


class ConfigError(FrontendEvalError):
    """A configuration value or key is invalid (unknown keys are named)."""


class DegenerateTrajectoryError(FrontendEvalError):
    """An alignment is undefined for this input (stationary or collinear positions: rank-deficient covariance)."""


def describe(exc: BaseException) -> str:
    """'ExcType: first line of its message' (or just the type), for one-line errors that wrap another."""
    text = str(exc).strip()
    return f"{exc.__class__.__name__}: {text.splitlines()[0]}" if text else exc.__class__.__name__


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM arrived (``signum`` says which)."""

    def __init__(self, signum: int = signal.SIGINT):
        super().__init__(signum)
        self.signum = int(signum)


class RunInterrupted(Exception):
    """A sweep stopped by a signal after saving what finished: ``done`` of ``total`` units, ``resume_command``."""

    def __init__(self, run: Path, done: int, total: int, resume_command: str, signum: int = signal.SIGINT):
        self.run, self.done, self.total = Path(run), int(done), int(total)
        self.resume_command, self.signum = resume_command, int(signum)
        name = signal.Signals(self.signum).name
        super().__init__(f"interrupted ({name}): {done} of {total} units of work are saved in {run} and its tables "
                         f"are marked partial; finish the run with: {resume_command}")
