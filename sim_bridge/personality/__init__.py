"""The bridge's personalities: which real autopilot the bundled SITL emulates.

Owns the registry. A personality is a `Personality` subclass (`sim_bridge.personality.base`)
whose class attributes carry everything that differs between autopilots on the bridge's
side: the `Autopilot` class with its rules, the default boot time, the MAVLink dialect, the
AUTOPILOT_VERSION number, how the ground truth is stamped, the STATUSTEXT / event habits,
the unsigned allow-list, the optional streams, the default TCP port and the parameter
table. Its name ("px4", "ardupilot") is the user-facing string (``sim-bridge run
--personality``, a profile's ``personality``, `BridgeConfig.personality`); `resolve` turns
it into the class once, at the edge, with an error naming the allowed values.

Adding one: a module here with the subclass (and, if it needs rules of its own, its
`Autopilot` subclass), plus its line in `_REGISTRY`.

The registry holds module paths, not classes, so that this module stays light: the CLI
reads `NAMES` for ``--help`` without importing numpy, numba or pymavlink.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from hmmpc_common.errors import ConfigError

if TYPE_CHECKING:
    from sim_bridge.personality.base import Personality

__all__ = ["DEFAULT", "NAMES", "check_name", "resolve"]

# name -> "module:class" of its `Personality` subclass.
_REGISTRY: dict[str, str] = {
    "px4": "sim_bridge.personality.px4:Px4",
    "ardupilot": "sim_bridge.personality.ardupilot:ArduCopter",
}
NAMES: tuple[str, ...] = tuple(_REGISTRY)
DEFAULT = "px4"


def check_name(name: object) -> str:
    """``name`` if it names a personality, else a ConfigError listing the allowed ones."""
    if not isinstance(name, str) or name not in _REGISTRY:
        allowed = ", ".join(repr(n) for n in NAMES)
        raise ConfigError(f"personality = {name!r}: allowed {allowed}")
    return name


def resolve(name: object) -> type[Personality]:
    """The `Personality` class of ``name`` (ConfigError if there is none)."""
    module, _, cls_name = _REGISTRY[check_name(name)].partition(":")
    cls: type[Personality] = getattr(importlib.import_module(module), cls_name)
    assert cls.name == name and cls.autopilot_cls.personality == name, (module, cls_name)
    return cls
