"""Typed, validated configuration from TOML tables into frozen dataclasses.

Every field declares its unit and allowed range as data (``param(...)``), the way PX4's
``*_params.yaml`` does; `from_table` rejects unknown keys, wrong types and out-of-range
values with a `ConfigError` that names the key, the value and what is allowed.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, TypeVar

from hmmpc_common.errors import ConfigError

T = TypeVar("T")

__all__ = ["from_table", "load_toml", "param"]

MAX_TOML_BYTES = 1 << 20


def param(
    default: Any = dataclasses.MISSING,
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    choices: tuple[Any, ...] | None = None,
    unit: str = "",
    doc: str = "",
    length: int | None = None,
) -> Any:
    """A dataclass field with its validation rules attached as metadata."""
    meta = {
        "lo": lo,
        "hi": hi,
        "lo_open": lo_open,
        "choices": choices,
        "unit": unit,
        "doc": doc,
        "length": length,
    }
    if isinstance(default, list | tuple):
        value = tuple(default)
        return dataclasses.field(default_factory=lambda: value, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, turning syntax errors into `ConfigError` with the file name."""
    p = Path(path)
    try:
        if not p.exists():
            raise ConfigError(f"{p}: file not found")
        if not p.is_file():  # a directory, /dev/full (endless zeros), a FIFO
            raise ConfigError(f"{p}: not a regular file")
        with p.open("rb") as fh:
            raw = fh.read(MAX_TOML_BYTES + 1)
    except OSError as exc:
        raise ConfigError(f"{p}: {exc.strerror or exc}") from None
    if len(raw) > MAX_TOML_BYTES:
        raise ConfigError(f"{p}: larger than {MAX_TOML_BYTES // 1024} KiB: not a config file")
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: not UTF-8 text ({exc.reason})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML: {exc}") from exc


def _range_text(meta: dict[str, Any]) -> str:
    if meta.get("choices") is not None:
        return "one of " + ", ".join(repr(c) for c in meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    left = "(" if meta.get("lo_open") else "["
    lo_s = "-inf" if lo is None else f"{lo:g}"
    hi_s = "inf" if hi is None else f"{hi:g}"
    unit = f" {meta['unit']}" if meta.get("unit") else ""
    return f"{left}{lo_s}, {hi_s}]{unit}"


def _check_number(key: str, value: Any, meta: dict[str, Any], want_int: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        kind = "an integer" if want_int else "a number"
        raise ConfigError(f"{key} = {value!r}: expected {kind} in {_range_text(meta)}")
    if want_int and not isinstance(value, int):
        raise ConfigError(f"{key} = {value!r}: expected an integer in {_range_text(meta)}")
    if not math.isfinite(value):
        raise ConfigError(f"{key} = {value!r}: must be finite, allowed {_range_text(meta)}")
    lo, hi = meta.get("lo"), meta.get("hi")
    bad_lo = lo is not None and (value <= lo if meta.get("lo_open") else value < lo)
    bad_hi = hi is not None and value > hi
    if bad_lo or bad_hi:
        raise ConfigError(f"{key} = {value!r}: out of range, allowed {_range_text(meta)}")
    return value


def _convert(key: str, value: Any, tp: Any, meta: dict[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if value is None:
            return None
        return _convert(key, value, args[0], meta)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{key} = {value!r}: expected a table")
        return from_table(tp, value, prefix=f"{key}.")
    if tp is float:
        return float(_check_number(key, value, meta, want_int=False))
    if tp is int:
        return int(_check_number(key, value, meta, want_int=True))
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{key} = {value!r}: expected true or false")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{key} = {value!r}: expected a string")
        if meta.get("choices") is not None and value not in meta["choices"]:
            raise ConfigError(f"{key} = {value!r}: allowed {_range_text(meta)}")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{key} = {value!r}: expected an array")
        n = meta.get("length")
        if n is not None and len(value) != n:
            raise ConfigError(f"{key} = {value!r}: expected {n} elements, got {len(value)}")
        elem = args[0]
        items = tuple(_convert(f"{key}[{i}]", v, elem, meta) for i, v in enumerate(value))
        if meta.get("choices") is not None and elem is not str:
            for i, v in enumerate(items):
                if v not in meta["choices"]:
                    raise ConfigError(f"{key}[{i}] = {v!r}: allowed {_range_text(meta)}")
        return items
    raise TypeError(f"configschema: unsupported field type {tp!r} for {key}")  # pragma: no cover


def from_table(cls: type[T], table: dict[str, Any], prefix: str = "") -> T:
    """Build the frozen dataclass ``cls`` from a TOML table, validating every value."""
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(
            f"unknown key {prefix + unknown[0]!r}; allowed keys: {', '.join(sorted(fields))}"
        )
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        key = prefix + name
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"missing required key {key!r} ({_range_text(dict(f.metadata))})")
            continue
        kwargs[name] = _convert(key, table[name], hints[name], dict(f.metadata))
    obj = cls(**kwargs)
    check = getattr(obj, "validate", None)
    if callable(check):
        check()
    return obj
