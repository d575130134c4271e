"""The phases of a flight (`Phase`), shared by the sequence, both backends and the logs.

The numbers are the ``phase`` column of every flight log: never renumber one.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["FLYING", "Phase"]


class Phase(IntEnum):
    SETUP = 0
    WAIT_ESTIMATE = 1
    PRESTREAM = 2
    SET_MODE = 3
    ARM = 4
    TAKEOFF = 5
    MISSION = 6
    LAND = 7
    FAILSAFE = 8
    LINK_LOST = 9
    DONE = 10
    DISARM = 11  # an abort on the ground after an arm command: disarm, confirmed
    REBOOTED = 12  # the autopilot's clock went back: wait for it to say what it is now


FLYING = (Phase.TAKEOFF, Phase.MISSION)
