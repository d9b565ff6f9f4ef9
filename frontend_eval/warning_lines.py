"""How warnings reach the terminal: one 'warning: MESSAGE' line each, once per command, worker processes included."""

from __future__ import annotations

import sys
import warnings

_WARNED: set[str] | None = None  # the messages show_warnings_once printed in this process (None: not installed)


def show_warnings_once(seen=()) -> None:
    """Print each warning as one 'warning: MESSAGE' line on stderr, once per distinct message (a file is often
    opened more than once in a command, and again in each worker process): installs ``warnings.showwarning``;
    ``seen``: messages printed already (by the process that started this one), not printed again."""
    global _WARNED
    _WARNED = set(seen)

    def show(message, category, filename, lineno, file=None, line=None):
        text = str(message)
        if text not in _WARNED:
            _WARNED.add(text)
            print(f"warning: {text}", file=sys.stderr, flush=True)

    warnings.showwarning = show


def warnings_shown() -> frozenset[str] | None:
    """The messages show_warnings_once printed in this process so far; None where it is not installed."""
    return None if _WARNED is None else frozenset(_WARNED)
