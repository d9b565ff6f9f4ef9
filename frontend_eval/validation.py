"""Range checks of configuration values: a ValueError naming the field and the allowed range (the config loader
turns it into a ConfigError naming the section and file)."""

from __future__ import annotations

import math
import warnings

import numpy as np

__all__ = ["check_number", "unique_names"]


def unique_names(names: list[str], what: str, spec: str) -> list[str]:
    """``names`` without repeats, in order, with a UserWarning naming each name ``spec`` gives more than once."""
    unique = list(dict.fromkeys(names))
    for n in unique:
        if names.count(n) > 1:
            warnings.warn(f"{what} {n!r} is given {names.count(n)} times in {spec!r}: it runs once", UserWarning,
                          stacklevel=3)
    return unique


def _bounds_text(gt, ge, lt, le) -> str:
    """The allowed range in words: '> 0', '>= 1', 'in [0, 1]', 'in (0, 0.5)'."""
    lo = f"[{ge:g}" if ge is not None else (f"({gt:g}" if gt is not None else None)
    hi = f"{le:g}]" if le is not None else (f"{lt:g})" if lt is not None else None)
    if lo is not None and hi is not None:
        return f"in {lo}, {hi}"
    if lo is not None:
        return (">= " if ge is not None else "> ") + lo[1:]
    if hi is not None:
        return ("<= " if le is not None else "< ") + hi[:-1]
    return "any value"


def check_number(name: str, value, *, gt=None, ge=None, lt=None, le=None, integer: bool = False,
                 finite: bool = True) -> None:
    """ValueError naming ``name`` unless ``value`` is a real number (an integer if asked; NaN never, inf only when
    not ``finite``) within the given bounds."""
    rule = _bounds_text(gt, ge, lt, le)
    what = "an integer" if integer else ("a finite number" if finite else "a number")
    numeric = isinstance(value, (int, np.integer)) if integer else isinstance(value, (int, float, np.integer, np.floating))
    ok = numeric and not isinstance(value, (bool, np.bool_))
    if ok:
        v = float(value)
        ok = not math.isnan(v) and (math.isfinite(v) or not finite)
        ok = ok and (gt is None or v > gt) and (ge is None or v >= ge) and (lt is None or v < lt) and (le is None or v <= le)
    if not ok:
        raise ValueError(f"{name} must be {rule} ({what}), got {value!r}")
