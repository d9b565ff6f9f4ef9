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
