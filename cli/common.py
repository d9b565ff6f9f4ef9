"""What every command shares: one-line errors and exit status 2 on bad input, and the terminal as the place the
library's log records are printed."""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import shlex
import sys
from collections.abc import Iterator

import click

from frontend_eval.errors import FrontendEvalError, RunInterrupted, describe

EXIT_BAD_INPUT = 2
#: Exit status after SIGINT (128 + 2), as a shell reports a process stopped by Ctrl-C.
EXIT_INTERRUPTED = 130


class TerminalHandler(logging.Handler):
    """Prints the package's log records on stderr as the commands print their own lines: a record's message as it
    is, after ``warning: `` for a WARNING or worse (and after ``prefix`` for the others). The stream is click's
    stderr at the time of each record, so a test's CliRunner captures it."""

    NAME = "frontend-eval terminal"

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.set_name(self.NAME)
        self.prefix = ""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            prefix = "warning: " if record.levelno >= logging.WARNING else self.prefix
            click.echo(prefix + self.format(record), err=True)
        except Exception:  # noqa: BLE001 - logging's own rule: a failing handler reports, never raises
            self.handleError(record)


def log_to_terminal() -> TerminalHandler:
    """The one TerminalHandler on the ``frontend_eval`` logger (installed at the first call), at level INFO."""
    logger = logging.getLogger("frontend_eval")
    handler = next((h for h in logger.handlers if h.get_name() == TerminalHandler.NAME), None)
    if handler is None:
        handler = TerminalHandler()
        logger.addHandler(handler)
    handler.setLevel(logging.INFO)
    handler.prefix = ""
    if logger.getEffectiveLevel() > logging.INFO:
        logger.setLevel(logging.INFO)
    return handler


@contextlib.contextmanager
def terminal_log(level: int = logging.INFO, prefix: str = "") -> Iterator[None]:
    """While inside: only records at ``level`` or above reach the terminal, and those below WARNING are printed
    after ``prefix`` (e.g. ``--quiet``'s WARNING around a step whose progress lines it hides)."""
    handler = log_to_terminal()
    handler.setLevel(level)
    handler.prefix = prefix
    try:
        yield
    finally:
        handler.setLevel(logging.INFO)
        handler.prefix = ""


#: ``--kind``: the dataset layout, for every command that opens a dataset folder.
kind_option = click.option("--kind", type=click.Choice(["kitti_odometry", "kitti_raw", "scannet", "tum"]), default=None,
                           help="Dataset layout (auto-detected from the folder when omitted).")


def fail(message: str) -> None:
    """Print one error line to stderr and exit with status 2 (bad input)."""
    click.echo(f"error: {message}", err=True)
    sys.exit(EXIT_BAD_INPUT)


def handle_errors(func):
    """Turn the tool's own errors (bad files, bad config) and the file system's (no space, no permission) into one
    line on stderr and exit status 2; an interrupted run says how to resume it and exits 128 + the signal's number
    (130 for Ctrl-C). FRONTEND_EVAL_DEBUG=1 shows the traceback of a file system error instead."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except FrontendEvalError as exc:
            fail(str(exc))
        except RunInterrupted as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(128 + exc.signum)
        except KeyboardInterrupt:
            click.echo("error: interrupted", err=True)
            sys.exit(EXIT_INTERRUPTED)
        except OSError as exc:
            if os.environ.get("FRONTEND_EVAL_DEBUG"):
                raise
            where = f"{exc.filename}: " if getattr(exc, "filename", None) else ""
            fail(f"{where}{exc.strerror or describe(exc)}")

    return wrapper


def command_line(ctx: click.Context, always: dict[str, object] | None = None) -> str:
    """The command as a user would type it again: the options given on the command line, then ``always`` (option
    name -> value; True for a flag), e.g. to say how a run is resumed."""
    parts = ["frontend-eval", ctx.info_name or ctx.command.name]
    always = dict(always or {})
    for param in ctx.command.params:
        if not isinstance(param, click.Option) or param.name in always:
            continue
        if ctx.get_parameter_source(param.name) not in (click.core.ParameterSource.COMMANDLINE,
                                                        click.core.ParameterSource.ENVIRONMENT):
            continue
        value = ctx.params.get(param.name)
        opt = max(param.opts, key=len)
        if param.is_flag:
            if value:
                parts.append(opt)
        elif value is not None:
            parts += [opt, str(value)]
    for name, value in always.items():
        opt = next((max(p.opts, key=len) for p in ctx.command.params if p.name == name), f"--{name}")
        parts += [opt] if value is True else [opt, str(value)]
    return shlex.join(parts)


def default_predictor(root: str, ds, seq_names=(), announce: bool = True) -> str:
    """The predictor ``run`` and ``track`` use when none is named: ``simulated`` where the (first named) sequence has
    depth ground truth, the shipped KITTI network on a KITTI folder without it (said on stderr with ``announce``),
    ``simulated`` otherwise (which then says what it lacks)."""
    from frontend_eval.models.registry import DEFAULT_KITTI

    names = list(seq_names) or ds.sequence_names
    first = ds.sequence(names[0]) if names else None
    if first is None or first.has_depth or ds.kind not in ("kitti_odometry", "kitti_raw"):
        return "simulated"
    spec = f"network:{DEFAULT_KITTI}"
    if announce:
        click.echo(f"no --predictor given: {root} is a {ds.kind} folder without depth ground truth, so the shipped "
                   f"network {spec} predicts the keyframes' inverse depth and outlier mask (name another with "
                   f"--predictor)", err=True)
    return spec


def open_sequences(root: str, config_path: str | None, kind: str | None, sequences: str | None):
    """(config, the named sequences) of a dataset folder opened at the config's working resolution (the preset of
    the folder's kind when no --config); ConfigError naming an unknown sequence."""
    from frontend_eval.config import default_config_for, load_config
    from frontend_eval.datasets import open_dataset
    from frontend_eval.errors import ConfigError
    from frontend_eval.sweep.plan import parse_sequences

    cfg = load_config(config_path) if config_path else None
    size = None
    if cfg is not None and cfg.dataset.height is not None:
        size = (int(cfg.dataset.height), int(cfg.dataset.width))
    dataset = open_dataset(root, kind=kind or (cfg.dataset.kind if cfg else None), size=size)
    cfg = cfg or default_config_for(dataset.kind)
    names = list(parse_sequences(sequences)) or dataset.sequence_names
    for n in names:
        if n not in dataset.sequence_names:
            raise ConfigError(f"{root}: no sequence {n!r} (found: {', '.join(dataset.sequence_names) or 'none'})")
    return cfg, [dataset.sequence(n) for n in names]
