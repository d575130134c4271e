"""Reading a relay case from TOML: `relay_config_from_table`, `load_relay_config`.

The table layout is ``docs/links.md``'s: bounds at the top, ``[both]`` / ``[up]`` /
``[down]`` faults, ``cuts``, ``[[windows]]``, ``[[injections]]``, ``[[rewrites]]``. Every
error names the key.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hmmpc_common.configschema import from_table, load_toml
from hmmpc_common.errors import ConfigError
from sim_bridge.relay.case import (
    _FOREVER_S,
    DIRECTIONS,
    DOWN,
    UP,
    Faults,
    Injection,
    RelayConfig,
    Rewrite,
    Window,
)

_FAULT_KEYS = {f.name for f in dataclasses.fields(Faults)}
_TOP_KEYS = {"seed", "time_scale", "max_duration_s", "max_packets", "peer_timeout_s"}


def _directions(value: Any, key: str) -> tuple[str, ...]:
    if value == "both":
        return DIRECTIONS
    if value in DIRECTIONS:
        return (value,)
    raise ConfigError(f"{key} = {value!r}: allowed 'up', 'down', 'both'")


def _faults(table: Mapping[str, Any], base: Faults | None, prefix: str) -> Faults:
    merged = dataclasses.asdict(base) if base is not None else {}
    merged.update(table)
    return from_table(Faults, merged, prefix=prefix)


def _cuts(value: Any, key: str) -> list[tuple[float, float]]:
    out = []
    if not isinstance(value, list | tuple):
        raise ConfigError(f"{key} = {value!r}: expected [[from_s, to_s], ...]")
    for i, w in enumerate(value):
        ok = isinstance(w, list | tuple) and len(w) == 2
        ok = ok and all(isinstance(x, int | float) and not isinstance(x, bool) for x in w)
        if not ok or not (0 <= w[0] < w[1] and math.isfinite(w[1])):
            raise ConfigError(f"{key}[{i}] = {w!r}: expected [from_s, to_s], 0 <= from < to")
        out.append((float(w[0]), float(w[1])))
    return out


def relay_config_from_table(table: Mapping[str, Any]) -> RelayConfig:
    """A `RelayConfig` from a TOML table (layout: ``docs/links.md``).

    Keys: the bounds (``seed``, ``time_scale``, ``max_duration_s``, ``max_packets``,
    ``peer_timeout_s``); ``[both]`` (faults for both directions), ``[up]`` / ``[down]``
    (per direction, over ``[both]``); ``cuts = [[from_s, to_s], ...]`` at the top (both
    directions) or in a direction table; ``[[windows]]`` (``start_s``, ``end_s``,
    ``direction``, and any fault key, applied over that direction's base faults);
    ``[[injections]]`` and ``[[rewrites]]`` (`Injection`, `Rewrite`).
    """
    table = dict(table)
    allowed = _TOP_KEYS | {"both", "up", "down", "cuts", "windows", "injections", "rewrites"}
    unknown = sorted(set(table) - allowed)
    if unknown:
        raise ConfigError(f"unknown key {unknown[0]!r}; allowed keys: {', '.join(sorted(allowed))}")
    both = dict(table.get("both", {}))
    both_cuts = _cuts(both.pop("cuts", []), "both.cuts") + _cuts(table.get("cuts", []), "cuts")
    _faults(both, None, prefix="both.")  # its errors name [both], not the first direction
    base: dict[str, Faults] = {}
    windows: dict[str, list[Window]] = {UP: [], DOWN: []}
    for d in DIRECTIONS:
        own = dict(table.get(d, {}))
        own_cuts = _cuts(own.pop("cuts", []), f"{d}.cuts")
        base[d] = _faults({**both, **own}, None, prefix=f"{d}.")
        for a, b in both_cuts + own_cuts:
            windows[d].append(Window(a, b, dataclasses.replace(base[d], cut=True)))
    for i, w in enumerate(table.get("windows", [])):
        key = f"windows[{i}]"
        if not isinstance(w, Mapping):
            raise ConfigError(f"{key}: expected a table")
        w = dict(w)
        bad = sorted(set(w) - _FAULT_KEYS - {"start_s", "end_s", "direction"})
        if bad:
            keys = ", ".join(sorted(_FAULT_KEYS))
            raise ConfigError(
                f"unknown key {key}.{bad[0]!r}; allowed: start_s, end_s, direction, {keys}"
            )
        start, end = w.pop("start_s", None), w.pop("end_s", _FOREVER_S)
        ok = all(isinstance(x, int | float) and not isinstance(x, bool) for x in (start, end))
        if not ok or not 0 <= start < end:  # type: ignore[operator]
            raise ConfigError(f"{key}: start_s = {start!r}, end_s = {end!r}: need 0 <= start < end")
        for d in _directions(w.pop("direction", "both"), f"{key}.direction"):
            windows[d].append(Window(float(start), float(end), _faults(w, base[d], f"{key}.")))  # type: ignore[arg-type]
    injections = tuple(
        from_table(Injection, dict(x), prefix=f"injections[{i}].")
        for i, x in enumerate(table.get("injections", []))
    )
    rewrites = tuple(
        from_table(Rewrite, dict(x), prefix=f"rewrites[{i}].")
        for i, x in enumerate(table.get("rewrites", []))
    )
    top: dict[str, Any] = {}
    for k in _TOP_KEYS & set(table):
        v = table[k]
        want_int = k in ("seed", "max_packets")
        if isinstance(v, bool) or not isinstance(v, int if want_int else int | float):
            raise ConfigError(f"{k} = {v!r}: expected {'an integer' if want_int else 'a number'}")
        top[k] = int(v) if want_int else float(v)
    if top.get("seed", 0) < 0:
        raise ConfigError(f"seed = {top['seed']!r}: must be >= 0")
    cfg = RelayConfig(
        **top,
        up=base[UP],
        down=base[DOWN],
        windows={d: tuple(windows[d]) for d in DIRECTIONS},
        injections=injections,
        rewrites=rewrites,
    )
    cfg.validate()
    return cfg


def load_relay_config(path: str | Path) -> RelayConfig:
    """`relay_config_from_table` of a TOML file; errors name the file."""
    table = load_toml(path)
    try:
        return relay_config_from_table(table)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None
