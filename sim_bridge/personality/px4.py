"""The PX4 v1.17 personality (rules: `sim_bridge.autopilot.px4`)."""

from __future__ import annotations

from typing import ClassVar

from sim_bridge.autopilot.px4 import Px4Autopilot
from sim_bridge.link.ids import (
    ADSB_VEHICLE,
    COLLISION,
    HEARTBEAT,
    HIL_STATE_QUATERNION,
    RADIO_STATUS,
)
from sim_bridge.personality.base import Personality

__all__ = ["Px4"]


class Px4(Personality):
    """PX4 v1.17 multicopter SITL (SIH, no RC), as observed (docs/protocol.md)."""

    name = "px4"
    autopilot_cls = Px4Autopilot
    boot_time_s = 4.5
    dialect = "common"
    flight_sw_version = (1 << 24) | (17 << 16) | (0 << 8) | 255  # v1.17.0 official
    # PX4 SIH v1.17 stamps its ground truth with time_usec = 0 (docs/protocol.md#ground-truth):
    # so does this personality, so a client's clock alignment is exercised here too.
    truth_stamped = False
    events = True
    statustext_needs_peer = True
    statustext_ids_always = True
    unsigned_allow = frozenset({HEARTBEAT, RADIO_STATUS, ADSB_VEHICLE, COLLISION})
    # PX4 SITL's GROUND_TRUTH stream: HIL_STATE_QUATERNION with the simulator's true state.
    optional_streams_hz: ClassVar[dict[int, float | None]] = {HIL_STATE_QUATERNION: None}
