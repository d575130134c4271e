"""Flight modes of both personalities: PX4's custom_mode encoding and ArduCopter's mode numbers."""

from __future__ import annotations

from enum import Enum

# --- PX4 custom modes -------------------------------------------------------------------------
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO = 1, 2, 3, 4
PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD, PX4_MAIN_STABILIZED = 5, 6, 7
PX4_SUB_READY, PX4_SUB_TAKEOFF, PX4_SUB_LOITER, PX4_SUB_MISSION = 1, 2, 3, 4
PX4_SUB_RTL, PX4_SUB_LAND = 5, 6


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's custom_mode word: main mode in byte 2, sub mode in byte 3."""
    return (main << 16) | (sub << 24)


class Px4Mode(Enum):
    HOLD = (PX4_MAIN_AUTO, PX4_SUB_LOITER)
    TAKEOFF = (PX4_MAIN_AUTO, PX4_SUB_TAKEOFF)
    LAND = (PX4_MAIN_AUTO, PX4_SUB_LAND)
    RTL = (PX4_MAIN_AUTO, PX4_SUB_RTL)
    OFFBOARD = (PX4_MAIN_OFFBOARD, 0)

    @property
    def custom_mode(self) -> int:
        return px4_custom_mode(*self.value)


class CopterMode(Enum):
    STABILIZE = 0
    GUIDED = 4
    LOITER = 5
    RTL = 6
    LAND = 9
    BRAKE = 17
    GUIDED_NOGPS = 20
