"""The `WindModel` protocol every wind layer implements, and what the layers share.

Shared: the W20 reference height (`H20_M`, MIL-F-8785C / MIL-HDBK-1797), meteorological
directions (``direction_from_deg``: where the wind blows FROM, clockwise from north) turned
into the NED unit vector the air moves along, and read-only output arrays (`WindModel`
says why). Conventions of the whole package: `sim_bridge.wind`.
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np

FT_M = 0.3048
H20_M = 20.0 * FT_M  # 6.096 m: the reference height of W20


def _frozen(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


@runtime_checkable
class WindModel(Protocol):
    """What the simulator needs from a wind layer.

    ``wind_ned`` is called with non-decreasing ``t_s`` at the plant rate (250 Hz-1 kHz). It
    returns the air velocity in NED (m/s) as a length-3 array that the caller must not
    modify (layers here return read-only arrays and may hand back the same object while
    the value is held; a read-only array once returned never changes, so callers may
    reuse what they derived from it while they get the same object back).

    Optionally a layer has a float attribute ``hold_until_s``: after a ``wind_ned(t, ...)``
    call, every call with ``t <= t' < hold_until_s`` (any position and velocity) would
    return the same read-only array without changing the layer, so a caller may skip those
    calls (`WindSum` does). ``-inf`` (or no attribute): no such promise.
    """

    def reset(self, rng: np.random.Generator) -> None:
        """Restart the layer, drawing all its randomness from ``rng``."""
        ...

    def wind_ned(self, t_s: float, pos_ned: np.ndarray, vel_ned: np.ndarray) -> np.ndarray:
        """Air velocity in NED (m/s) at time ``t_s`` for a vehicle at ``pos_ned``."""
        ...


def _from_unit_ned(direction_from_deg: float) -> np.ndarray:
    """Unit vector the wind blows towards, for a meteorological from-direction."""
    psi = math.radians(direction_from_deg)
    return np.array([-math.cos(psi), -math.sin(psi), 0.0])
