"""The ArduCopter 4.7 personality (rules: `sim_bridge.autopilot.ardupilot`)."""

from __future__ import annotations

from sim_bridge.autopilot.ardupilot import ArduCopterAutopilot
from sim_bridge.link.ids import RADIO, RADIO_STATUS
from sim_bridge.personality.base import Personality

__all__ = ["ArduCopter"]


class ArduCopter(Personality):
    """ArduCopter 4.7 SITL (GUIDED / GUIDED_NOGPS offboard). It has no ground-truth stream
    (its truth is SIMSTATE): none is emulated."""

    name = "ardupilot"
    autopilot_cls = ArduCopterAutopilot
    boot_time_s = 10.0
    dialect = "ardupilotmega"
    flight_sw_version = (4 << 24) | (7 << 16) | (0 << 8) | 255  # ArduCopter 4.7.0
    unsigned_allow = frozenset({RADIO_STATUS, RADIO})
    default_tcp_port = 5760  # ArduPilot SITL's default endpoint
