"""Dataclass-driven TOML loading: the one loader behind flight plans (``src/swingdamp/plan/flight_plan.py``) and
plant scenarios (``src/swingdamp/sim/scenario.py``).

A frozen dataclass is the schema: its type hints say what each key holds, its defaults are the
only place a default is stated, and :func:`spec` adds bounds and choices. :func:`build` turns a
parsed table into the dataclass, refusing unknown keys and wrong values with a
:class:`SchemaError` that names the dotted key; :func:`load_toml` reads a file and puts the
``file:line`` in front of that message.

Supported field types: float (finite), int, bool, str, enums (by name, case-insensitive),
nested dataclasses, fixed tuples ``tuple[float, float]``, variable tuples ``tuple[X, ...]``.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import re
import tomllib
import typing
from pathlib import Path
from typing import Any, Callable

__all__ = ["SchemaError", "build", "check_number", "line_of", "load_toml", "spec"]


class SchemaError(ValueError):
    """A value does not fit the schema; ``key`` is the dotted key, ``message`` the reason."""

    def __init__(self, key: str, message: str):
        super().__init__(f"{key}: {message}" if key else message)
        self.key, self.message = key, message


def spec(default: Any = dataclasses.MISSING, *, gt: float | None = None, ge: float | None = None,
         le: float | None = None, choices: tuple | None = None, default_factory: Any = dataclasses.MISSING):
    """A dataclass field with bounds (``gt``/``ge``/``le``, also applied to each number of a
    tuple) or ``choices`` checked by :func:`build`."""
    meta = {k: v for k, v in (("gt", gt), ("ge", ge), ("le", le), ("choices", choices)) if v is not None}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def check_number(value: Any, key: str, *, gt: float | None = None, ge: float | None = None,
                 le: float | None = None) -> float:
    """A finite number within the bounds, as float."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SchemaError(key, f"must be a number, got {value!r}")
    f = float(value)
    if not math.isfinite(f):
        raise SchemaError(key, f"must be finite, got {value!r}")
    if gt is not None and not f > gt:
        raise SchemaError(key, f"must be > {gt:g}, got {value!r}")
    if ge is not None and f < ge:
        raise SchemaError(key, f"must be >= {ge:g}, got {value!r}")
    if le is not None and f > le:
        raise SchemaError(key, f"must be <= {le:g}, got {value!r}")
    return f


def _check_int(value: Any, key: str, meta: dict) -> int:
    lo = meta.get("ge", meta["gt"] + 1 if "gt" in meta else None)
    hi = meta.get("le")
    span = f" in {lo:g}..{hi:g}" if lo is not None and hi is not None else ""
    if isinstance(value, bool) or not isinstance(value, int):
        raise SchemaError(key, f"must be an integer{span}, got {value!r}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        bound = f"an integer{span}" if span else f">= {lo:g}" if lo is not None else f"<= {hi:g}"
        raise SchemaError(key, f"must be {bound}, got {value!r}")
    return value


def build(cls, table: Any, prefix: str = ""):
    """``cls(**table)`` with every value converted and checked against the field's type hint and
    :func:`spec` metadata; missing keys keep the dataclass defaults."""
    if not isinstance(table, dict):
        raise SchemaError(prefix, "must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    kwargs = {}
    for key, value in table.items():
        full = f"{prefix}.{key}" if prefix else key
        if key not in fields:
            raise SchemaError(full, f"unknown key (expected one of {', '.join(fields)})")
        kwargs[key] = convert(hints[key], value, full, dict(fields[key].metadata))
    return cls(**kwargs)


def convert(hint, value: Any, key: str, meta: dict | None = None):
    """One value to ``hint`` (see the module docstring for the types)."""
    meta = meta or {}
    origin = typing.get_origin(hint)
    if hint is float:
        return check_number(value, key, gt=meta.get("gt"), ge=meta.get("ge"), le=meta.get("le"))
    if hint is bool:
        if not isinstance(value, bool):
            raise SchemaError(key, f"must be true or false, got {value!r}")
        return value
    if hint is int:
        return _check_int(value, key, meta)
    if hint is str:
        if not isinstance(value, str):
            raise SchemaError(key, f"must be a string, got {value!r}")
        choices = meta.get("choices")
        if choices is not None and value not in choices:
            raise SchemaError(key, f"must be {_one_of(choices)}, got {value!r}")
        return value
    if isinstance(hint, type) and issubclass(hint, enum.Enum):
        names = [m.name.lower() for m in hint]
        if not isinstance(value, str) or value.lower() not in names:
            raise SchemaError(key, f"must be one of {', '.join(names)}, got {value!r}")
        return hint[value.upper()]
    if dataclasses.is_dataclass(hint):
        return build(hint, value, key)
    if origin is tuple:
        args = typing.get_args(hint)
        if not isinstance(value, list):
            raise SchemaError(key, f"must be an array, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(convert(args[0], v, f"{key}[{i}]", meta) for i, v in enumerate(value))
        if len(value) != len(args):
            raise SchemaError(key, f"must have {len(args)} entries, got {len(value)}")
        return tuple(convert(a, v, f"{key}[{i}]", meta) for i, (a, v) in enumerate(zip(args, value)))
    raise TypeError(f"the schema has no converter for {hint!r} ({key})")


def _one_of(choices) -> str:
    quoted = [repr(c) for c in choices]
    return quoted[0] if len(quoted) == 1 else ", ".join(quoted[:-1]) + " or " + quoted[-1]


def line_of(text: str, dotted: str) -> int | None:
    """Line number of the key (or else of its section) in TOML text, best effort."""
    parts = re.sub(r"\[\d+\]", "", dotted).split(".")
    section, key = ".".join(parts[:-1]), parts[-1]
    current = ""
    header_line = None
    for i, line in enumerate(text.splitlines(), 1):
        s = line.strip()
        m = re.match(r"^\[+\s*([^\]]+?)\s*\]+", s)
        if m:
            current = m.group(1)
            if current == dotted or current == section:
                header_line = header_line or i
            continue
        if current == section and re.match(rf"^\s*{re.escape(key)}\s*=", line):
            return i
    return header_line


def load_toml(path: str | Path, builder: Callable[[dict], Any], error: type[ValueError], what: str):
    """Read ``path`` (a ``what``: "plan", "scenario file"), parse it and ``builder(data)``; every
    problem becomes one ``error`` whose message starts with the file (and line, for a key)."""
    path = Path(path)
    if path.is_dir():
        raise error(f"{path}: is a directory, not a {what}")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(f"{path}: cannot read {what}: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a text file (a {what} is TOML)") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{path}: not valid TOML: {exc}") from None
    try:
        return builder(data)
    except SchemaError as exc:
        line = line_of(text, exc.key) if exc.key else None
        where = f"{path}:{line}" if line else str(path)
        raise error(f"{where}: {exc}") from None
