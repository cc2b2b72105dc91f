"""Typed, fully validated settings tables read from TOML (``tomllib``).

Each stage has one frozen dataclass (:class:`morph.settings.FitSettings`, later the animate, render and
farm settings). Its fields carry their documentation and limits in ``metadata``::

    rows: int = field(default=64, metadata={"doc": "latitude rings", "range": (2, 4096)})

:func:`parse` turns a TOML table into such a dataclass and reports the first problem as one line that
names the file, the dotted key and what was wrong: an unknown key, a wrong type, an out-of-range value,
a value not among the choices.
"""

from __future__ import annotations

import dataclasses
import tomllib
import typing
from pathlib import Path

from .errors import MorphInputError


def load_toml(path: str | Path) -> dict:
    """Read a TOML file; one clear error if it is missing or malformed."""
    p = Path(path)
    if not p.is_file():
        raise MorphInputError(f"{p}: no such file")
    try:
        with open(p, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise MorphInputError(f"{p}: invalid TOML ({exc})") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise MorphInputError(f"{p}: cannot read ({exc})") from exc


def _type_name(tp) -> str:
    origin = typing.get_origin(tp)
    if origin in (list, tuple):
        return "a list"
    if dataclasses.is_dataclass(tp):
        return "a table"
    return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}.get(tp, str(tp))


def _convert(value, tp, where: str, meta: dict):
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is typing.Union or (origin is not None and str(origin) == "<class 'types.UnionType'>"):
        inner = [a for a in args if a is not type(None)]
        return _convert(value, inner[0], where, meta)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise MorphInputError(f"{where}: expected a table, got {value!r}")
        return parse(value, tp, where)
    if origin is list:
        if not isinstance(value, list):
            raise MorphInputError(f"{where}: expected a list, got {value!r}")
        return tuple(_convert(v, args[0], f"{where}[{i}]", meta) for i, v in enumerate(value))
    if origin is tuple:
        n = meta.get("length", len(args))
        if not isinstance(value, list) or len(value) != n:
            raise MorphInputError(f"{where}: expected a list of {n} numbers, got {value!r}")
        return tuple(_convert(v, args[0], f"{where}[{i}]", {k: v2 for k, v2 in meta.items() if k != "length"})
                     for i, v in enumerate(value))
    if tp is typing.Any:
        return value
    if tp is dict:
        if not isinstance(value, dict):
            raise MorphInputError(f"{where}: expected a table, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise MorphInputError(f"{where}: expected a number, got {value!r}")
        value = float(value)
        if value != value or value in (float("inf"), float("-inf")):
            raise MorphInputError(f"{where}: expected a finite number, got {value!r}")
    elif tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise MorphInputError(f"{where}: expected an integer, got {value!r}")
    elif tp is bool:
        if not isinstance(value, bool):
            raise MorphInputError(f"{where}: expected true or false, got {value!r}")
    elif tp is str:
        if not isinstance(value, str):
            raise MorphInputError(f"{where}: expected a string, got {value!r}")
    if "range" in meta and isinstance(value, (int, float)):
        lo, hi = meta["range"]
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise MorphInputError(f"{where}: {value} is out of range ({lo if lo is not None else '-inf'}.."
                                  f"{hi if hi is not None else 'inf'})")
    if "choices" in meta and value not in meta["choices"]:
        raise MorphInputError(f"{where}: {value!r} is not one of {', '.join(map(repr, meta['choices']))}")
    return value


def parse(table: dict, cls, where: str):
    """A ``cls`` instance from TOML ``table``; ``where`` prefixes every message (``file.toml: fit``)."""
    if not isinstance(table, dict):
        raise MorphInputError(f"{where}: expected a table, got {table!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for key in table:
        if key not in fields:
            known = ", ".join(sorted(fields))
            raise MorphInputError(f"{where}.{key}: unknown key (expected one of: {known})")
    values = {}
    for name, f in fields.items():
        if name in table:
            values[name] = _convert(table[name], hints[name], f"{where}.{name}", dict(f.metadata))
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise MorphInputError(f"{where}.{name}: required key is missing")
    obj = cls(**values)
    check = getattr(obj, "validate", None)
    if check is not None:
        check(where)
    return obj


def to_dict(obj) -> dict:
    """A settings dataclass as plain data (lists, dicts) for JSON/TOML provenance."""
    def plain(v):
        if dataclasses.is_dataclass(v):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        return v
    return plain(obj)
