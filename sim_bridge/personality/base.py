"""What a personality is: the facts that make the bridge one particular autopilot.

`Personality` is never instantiated: a personality is a subclass whose class attributes
hold its facts (the registry in `sim_bridge.personality` maps its name to it). The autopilot
rules themselves (modes, arming, setpoints, failsafes) live in its `Autopilot` subclass
(`autopilot_cls`); what is here is what the endpoint, the outbound builders, the signing
layer, the profile loader and ``sim-bridge run`` need to know about the autopilot's side of
the wire.

Units: seconds, Hz; message ids are common.xml's.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, ClassVar, cast

from hmmpc_common.errors import ConfigError

if TYPE_CHECKING:
    from hmmpc_common.vehicle import VehicleParams
    from sim_bridge.autopilot.base import Autopilot
    from sim_bridge.autopilot.loops import RateController
    from sim_bridge.autopilot.params import ParamSpec
    from sim_bridge.dynamics import Mixer

__all__ = ["Personality"]


class Personality:
    """One emulated autopilot (a subclass per autopilot; never instantiated)."""

    # The user-facing name (CLI, profile, BridgeConfig); the registry's key.
    name: ClassVar[str]
    # The rules: modes, arming, offboard / guided setpoints, failsafes, inner loops.
    autopilot_cls: ClassVar[type[Autopilot]]
    # Simulated seconds until the estimator is "converged" when the config gives none.
    boot_time_s: ClassVar[float]
    # The pymavlink dialect module (``pymavlink.dialects.v20.<dialect>``) its links speak.
    dialect: ClassVar[str]
    # AUTOPILOT_VERSION.flight_sw_version: major << 24 | minor << 16 | patch << 8 | type.
    flight_sw_version: ClassVar[int]
    # HIL_STATE_QUATERNION.time_usec carries the simulated time (False: 0, as PX4 SIH).
    truth_stamped: ClassVar[bool] = True
    # PX4 habits: libevents (EVENT, CURRENT_EVENT_SEQUENCE with each heartbeat), STATUSTEXT
    # only to links with a GCS / onboard-controller heartbeat, and every STATUSTEXT numbered
    # (otherwise ArduPilot's: only chunked texts get an id).
    events: ClassVar[bool] = False
    statustext_needs_peer: ClassVar[bool] = False
    statustext_ids_always: ClassVar[bool] = False
    # Unsigned message ids accepted once signing is on.
    unsigned_allow: ClassVar[frozenset[int]] = frozenset()
    # Streams that exist but are off until requested, with the rate a "default" interval
    # request (param2 = 0) selects (None: stays off).
    optional_streams_hz: ClassVar[dict[int, float | None]] = {}
    # ``sim-bridge run``'s TCP server when --tcp-port is not given (None: no TCP link).
    default_tcp_port: ClassVar[int | None] = None

    @classmethod
    def param_specs(cls) -> list[ParamSpec]:
        """The parameter table (names, defaults, ranges) for a profile's check. The tables
        read the vehicle only for the hover-thrust defaults, which that check does not use."""
        return cls.autopilot_cls.param_specs(cast("VehicleParams", None), 0.5)

    @classmethod
    def build(
        cls,
        vehicle: VehicleParams,
        mixer: Mixer,
        *,
        boot_time_s: float | None = None,
        rate_controller: str | RateController = "pid",
    ) -> Autopilot:
        """The autopilot. ``rate_controller``: "pid" (PX4 / ArduPilot style) or an object
        with `RateController`'s methods (the paper's rate MPC lives in hmmpc_offboard, which
        this package never imports; inject it from outside)."""
        rc: RateController | None
        if isinstance(rate_controller, str):
            if rate_controller != "pid":
                raise ConfigError(
                    f"rate_controller = {rate_controller!r}: allowed 'pid' or an injected "
                    "controller object (sim_bridge cannot import hmmpc_offboard's MPC itself)"
                )
            rc = None
        else:
            rc = rate_controller
        return cls.autopilot_cls(
            vehicle,
            mixer,
            boot_time_s=cls.boot_time_s if boot_time_s is None else boot_time_s,
            rate_controller=rc,
        )
