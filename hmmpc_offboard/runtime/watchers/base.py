"""The watcher contract (see the package docstring): what a watcher sees of a tick and what
it returns. Units SI; attitudes NED -> FRD (``q_ned_frd``), body rates FRD."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from hmmpc_offboard.mavlink.encode import AttitudeTarget
from hmmpc_offboard.types import VehicleState

__all__ = ["TickView", "Verdict", "Watcher"]


@dataclass(frozen=True)
class TickView:
    """What a watcher sees of one control tick."""

    t_s: float  # autopilot time of the tick's state
    state: VehicleState
    target: AttitudeTarget  # the setpoint this tick sends
    pos_rel_ned: np.ndarray  # position relative to the take-off point, m


@dataclass(frozen=True)
class Verdict:
    """A broken rule. ``stream``: what flows until the safe mode is confirmed (``level``
    hover attitude, or ``control``: the controller, where it is not the problem);
    ``hold``: the reference becomes a hover where the vehicle is."""

    reason: str
    stream: str = "level"
    hold: bool = False


class Watcher(Protocol):
    def check(self, view: TickView) -> Verdict | None:
        """This tick's verdict (None: the rule holds)."""
        ...
