"""`BridgeConfig`: how the bundled SITL runs (personality, rates, ports, links, key, seed).

Its own module so that both the bridge (`sim_bridge.bridge`, which runs a config) and the
profile loader (`sim_bridge.profile`, which builds one from a file) import it without
importing each other. The personality stays its user-facing name here; `validate` checks it
against the registry (`sim_bridge.personality`), which resolves it to its class.

Units: Hz, seconds, radians.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from hmmpc_common.errors import ConfigError
from sim_bridge.autopilot.loops import RateController
from sim_bridge.personality import DEFAULT as DEFAULT_PERSONALITY
from sim_bridge.personality import check_name
from sim_bridge.sensors import SensorConfig

__all__ = ["BridgeConfig"]


@dataclass(frozen=True, kw_only=True)
class BridgeConfig:
    """How the bridge runs. Ports default to PX4 SITL's layout, bound to loopback.

    ``links``: connection strings (either grammar) for extra links; ``tcp_port`` adds a TCP
    server (ArduPilot SITL's 5760). A port of None disables that link, 0 picks a free one
    (see `Bridge.ports`).
    """

    personality: str = DEFAULT_PERSONALITY
    seed: int = 0
    plant_rate_hz: float = 1000.0
    control_rate_hz: float = 250.0
    boot_time_s: float | None = None
    sensors: SensorConfig = field(default_factory=SensorConfig)
    host: str = "127.0.0.1"
    onboard_port: int | None = 14580
    onboard_remote: tuple[str, int] | None = ("127.0.0.1", 14540)
    gcs_port: int | None = 18570
    gcs_remote: tuple[str, int] | None = ("127.0.0.1", 14550)
    tcp_port: int | None = None
    links: tuple[str, ...] = ()
    signing_key: bytes | None = None
    rate_controller: str | RateController = "pid"
    # The heading the vehicle boots with (real autopilots start wherever the airframe
    # points: ArduCopter SITL's home heading was -88 deg when a take-off flipped).
    initial_yaw_rad: float = 0.0
    # Autopilot parameters set at boot (name, value), as a real SITL's parameter file would.
    params: tuple[tuple[str, float], ...] = ()

    def validate(self) -> None:
        check_name(self.personality)
        if not (math.isfinite(self.initial_yaw_rad) and abs(self.initial_yaw_rad) <= math.pi):
            raise ConfigError(f"initial_yaw_rad = {self.initial_yaw_rad!r}: allowed [-pi, pi] rad")
        ratio = self.plant_rate_hz / self.control_rate_hz
        if not (self.control_rate_hz > 0 and abs(ratio - round(ratio)) < 1e-9 and ratio >= 1):
            raise ConfigError(
                f"plant_rate_hz / control_rate_hz = {ratio!r}: must be a whole number >= 1"
            )
