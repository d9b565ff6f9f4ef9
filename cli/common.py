"""What every command shares: one-line errors and exit status 2 on bad input."""

from __future__ import annotations

import functools
import sys

import click

from frontend_eval.errors import FrontendEvalError

EXIT_BAD_INPUT = 2


def fail(message: str) -> None:
    """Print one error line to stderr and exit with status 2 (bad input)."""
    click.echo(f"error: {message}", err=True)
    sys.exit(EXIT_BAD_INPUT)


def handle_errors(func):
    """Turn the tool's own errors (bad files, bad config) into one line on stderr and exit status 2."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except FrontendEvalError as exc:
            fail(str(exc))

    return wrapper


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
