"""Domain exceptions of the controller package.

`ConfigError` is the bridge's class re-exported, so one ``except ConfigError`` catches a bad
vehicle file whichever package loaded it.
"""

from hmmpc_common.errors import ConfigError

__all__ = ["ConfigError", "DesignError", "LinkError"]


class DesignError(RuntimeError):
    """A controller cannot be designed from the given model and weights
    (no stabilising Riccati solution, gamma below the achievable infimum, ...)."""


class LinkError(RuntimeError):
    """The MAVLink link failed (no heartbeat, refused command, lost peer)."""
