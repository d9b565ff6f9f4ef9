"""Checks of configuration values: ranges of numbers and closed sets of names (``Choice``), each failing with a
ValueError naming the field and what it allows (the config loader turns it into a ConfigError naming the section
and file)."""

from __future__ import annotations

import math
import numbers
import warnings
from enum import Enum

__all__ = ["Choice", "check_number", "check_rules", "unique_names"]


class Choice(str, Enum):
    """A closed set of names. A member is a string, its value: it compares, hashes, prints and serialises as that
    plain string (``Method.FRONTEND == "frontend"``, ``f"{Method.FRONTEND}"`` is ``frontend``), so YAML, CSV and
    command-line values keep working unchanged."""

    __hash__ = str.__hash__  # Enum hashes the member's Python name; equal strings must hash equal

    def __str__(self) -> str:
        return self.value

    def __format__(self, spec: str) -> str:
        return format(self.value, spec)

    @classmethod
    def values(cls) -> tuple[str, ...]:
        """The names, in definition order."""
        return tuple(m.value for m in cls)

    @classmethod
    def allowed(cls) -> str:
        """The names in words: "'a' or 'b'", "'a', 'b' or 'c'"."""
        names = [repr(m.value) for m in cls]
        return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " or " + names[-1]

    @classmethod
    def parse(cls, value, name: str):
        """The member called ``value`` (a member passes through); ValueError naming ``name`` and the allowed names."""
        if isinstance(value, cls):
            return value
        try:
            return cls(value)
        except ValueError:
            raise ValueError(f"{name} must be {cls.allowed()}, got {value!r}") from None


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
    numeric = isinstance(value, numbers.Integral if integer else numbers.Real)  # numpy's scalars included
    ok = numeric and not isinstance(value, bool)  # numpy's bool is no number
    if ok:
        v = float(value)
        ok = not math.isnan(v) and (math.isfinite(v) or not finite)
        ok = ok and (gt is None or v > gt) and (ge is None or v >= ge)
        ok = ok and (lt is None or v < lt) and (le is None or v <= le)
    if not ok:
        raise ValueError(f"{name} must be {rule} ({what}), got {value!r}")


def check_rules(obj, rules, message: str = "{name} must be {rule}, got {value!r}") -> None:
    """ValueError for the first of ``rules``, ``(name, rejects, rule)`` triples checked in order, whose
    ``rejects(value)`` holds for the attribute ``name`` of ``obj``: ``message`` filled in with that name, the
    ``rule`` (what the value must be, in words) and the value. An exception ``rejects`` raises passes through."""
    for name, rejects, rule in rules:
        value = getattr(obj, name)
        if rejects(value):
            raise ValueError(message.format(name=name, rule=rule, value=value))
