"""Nested dataclass configurations from YAML: every key must exist (unknown keys are rejected by their dotted name),
every value is coerced to the field's type (a name of a closed set, an enum, is passed on for the dataclass to
parse and check), and the fully resolved result can be written back out (enums as their names)."""

from __future__ import annotations

import dataclasses
import enum
import types
import typing
from pathlib import Path
from typing import Any

import yaml

from .errors import ConfigError


def _field_types(cls) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints.get(f.name, Any) for f in dataclasses.fields(cls)}


def _coerce_bool(value: Any, where: str, source: str) -> bool:
    if isinstance(value, bool):
        return value
    raise ConfigError(f"{source}: '{where}' must be true or false, got {value!r}")


def _coerce_int(value: Any, where: str, source: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or float(value) != int(value):
        raise ConfigError(f"{source}: '{where}' must be an integer, got {value!r}")
    return int(value)


def _coerce_float(value: Any, where: str, source: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{source}: '{where}' must be a number, got {value!r}")
    return float(value)


def _coerce_str(value: Any, where: str, source: str) -> str:
    if not isinstance(value, str):
        raise ConfigError(f"{source}: '{where}' must be a string, got {value!r}")
    return value


#: The scalar field types and their coercions, tried in this order (by identity: ``tp is bool``).
_SCALARS = ((bool, _coerce_bool), (int, _coerce_int), (float, _coerce_float), (str, _coerce_str))


def _coerce_dataclass(value: Any, tp: Any, where: str, source: str) -> Any:
    if isinstance(value, tp):
        return value
    if not isinstance(value, dict):
        raise ConfigError(f"{source}: '{where}' must be a mapping, got {value!r}")
    return from_dict(tp, value, source=source, prefix=where + ".")


def _coerce_tuple(value: Any, tp: Any, where: str, source: str) -> tuple:
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{source}: '{where}' must be a list, got {value!r}")
    args = typing.get_args(tp)
    item = args[0] if args else Any
    if item is Any:
        return tuple(value)
    return tuple(_coerce(v, item, f"{where}[{i}]", source) for i, v in enumerate(value))


def _coerce(value: Any, tp: Any, where: str, source: str) -> Any:
    """``value`` as type ``tp`` (int, float, bool, str, tuple, nested dataclass); ConfigError naming the key."""
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return _coerce_dataclass(value, tp, where, source)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _coerce(value, args[0], where, source)
    for scalar, coerce in _SCALARS:
        if tp is scalar:
            return coerce(value, where, source)
    if tp is tuple or origin is tuple:
        return _coerce_tuple(value, tp, where, source)
    return value


def from_dict(cls, data: dict, source: str = "config", prefix: str = "", base=None):
    """Build dataclass ``cls`` from ``data`` over ``base`` (or the defaults); unknown keys -> ConfigError by name."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: '{prefix.rstrip('.') or 'top level'}' must be a mapping")
    types = _field_types(cls)
    unknown = [k for k in data if k not in types]
    if unknown:
        names = ", ".join(f"'{prefix}{k}'" for k in unknown)
        valid = ", ".join(sorted(types))
        raise ConfigError(f"{source}: unknown key {names} (valid keys here: {valid})")
    current = base if base is not None else cls()
    kwargs = {}
    for name, tp in types.items():
        if name not in data:
            continue
        where = prefix + name
        value = data[name]
        if dataclasses.is_dataclass(tp) and isinstance(value, dict):
            kwargs[name] = from_dict(tp, value, source=source, prefix=where + ".", base=getattr(current, name))
        else:
            kwargs[name] = _coerce(value, tp, where, source)
    try:
        return dataclasses.replace(current, **kwargs)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{source}: {prefix.rstrip('.') or 'config'}: {exc}") from None


def load_yaml(path: str | Path) -> dict:
    """Read a YAML mapping; ConfigError naming the file when it is missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f":{mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}{line}: not valid YAML ({getattr(exc, 'problem', exc)})") from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of sections")
    return data


def to_dict(obj) -> dict:
    """A dataclass as plain YAML-friendly data (tuples become lists, enums their values)."""

    def conv(v):
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        if isinstance(v, enum.Enum):
            return v.value
        return v

    return conv(obj)


def dump_yaml(obj) -> str:
    """The fully resolved configuration as YAML text."""
    return yaml.safe_dump(to_dict(obj), sort_keys=False)


def _field_comments(cls) -> dict[str, str]:
    """The trailing '# ...' comment of each field in a dataclass's source (its one-line documentation)."""
    import inspect
    import re

    try:
        src = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    out = {}
    pending: str | None = None
    for line in src.splitlines():
        m = re.match(r"\s+(\w+)\s*:\s*[^=#]+(?:=[^#]*)?#\s*(.*)$", line)
        if m and not line.strip().startswith("#"):
            out[m.group(1)] = m.group(2).strip()
            pending = m.group(1)
            continue
        cont = re.match(r"\s+#\s+(.*)$", line)
        if cont and pending:
            out[pending] += " " + cont.group(1).strip()
        else:
            pending = None
    return out


def annotated_yaml(obj, indent: int = 0) -> str:
    """A dataclass as YAML with each field's source comment (meaning and unit) after its value."""
    lines = []
    comments = _field_comments(type(obj))
    pad = "  " * indent
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        c = comments.get(f.name, "")
        if dataclasses.is_dataclass(v):
            doc = (type(v).__doc__ or "").strip().splitlines()[0] if type(v).__doc__ else ""
            lines.append(f"{pad}{f.name}:" + (f"  # {doc}" if doc else ""))
            lines.append(annotated_yaml(v, indent + 1))
            continue
        plain = list(v) if isinstance(v, tuple) else v.value if isinstance(v, enum.Enum) else v
        text = yaml.safe_dump(plain, default_flow_style=True, width=1000).strip()
        if text.endswith("\n..."):
            text = text[:-4].strip()
        text = text.removesuffix("...").strip()
        lines.append(f"{pad}{f.name}: {text}" + (f"  # {c}" if c else ""))
    return "\n".join(lines)
