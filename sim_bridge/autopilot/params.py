"""The autopilots' parameter tables (name, default, range) and the store the PARAM protocol
reads and writes.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

from hmmpc_common.vehicle import VehicleParams

# --- parameters ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class ParamSpec:
    """One autopilot parameter: default, allowed range, integer or float, unit, meaning."""

    name: str
    default: float
    lo: float
    hi: float
    is_int: bool = False
    unit: str = ""
    doc: str = ""


class ParamStore:
    """A small, real, ordered parameter table with range checking.

    ``encoding`` is how int parameters travel in PARAM_VALUE.param_value (a float field):
    ``"bytewise"`` (PX4: the int32's bytes reinterpreted as a float) or ``"c_cast"``
    (ArduPilot: the number converted to float).
    """

    def __init__(self, specs: list[ParamSpec], encoding: str) -> None:
        self.specs = {s.name: s for s in specs}
        self.names = [s.name for s in specs]
        self.values = {s.name: float(s.default) for s in specs}
        self.encoding = encoding
        self.listeners: list[Callable[[str, float], None]] = []

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def __contains__(self, name: str) -> bool:
        return name in self.values

    def __len__(self) -> int:
        return len(self.names)

    def set(self, name: str, value: float) -> bool:
        """Set a parameter; False (unchanged) if unknown, non-finite or out of range."""
        spec = self.specs.get(name)
        if spec is None or not math.isfinite(value):
            return False
        if spec.is_int:
            if value != int(value):
                return False
            value = float(int(value))
        if not (spec.lo <= value <= spec.hi):
            return False
        self.values[name] = float(value)
        for cb in self.listeners:
            cb(name, float(value))
        return True

    def wire_type(self, name: str) -> int:
        """MAV_PARAM_TYPE: INT32 (6) or REAL32 (9)."""
        return 6 if self.specs[name].is_int else 9

    def encode(self, name: str) -> float:
        """The float that goes into PARAM_VALUE.param_value."""
        v = self.values[name]
        if self.specs[name].is_int and self.encoding == "bytewise":
            return struct.unpack("<f", struct.pack("<i", int(v)))[0]
        return v

    def decode(self, name: str, wire_value: float, wire_type: int) -> float:
        """Inverse of `encode` for a PARAM_SET (int params may arrive bytewise or as float)."""
        spec = self.specs[name]
        if spec.is_int and self.encoding == "bytewise" and wire_type in (1, 2, 3, 4, 5, 6):
            return float(struct.unpack("<i", struct.pack("<f", wire_value))[0])
        return float(wire_value)


def _px4_params(vehicle: VehicleParams, hover: float) -> list[ParamSpec]:
    return [
        ParamSpec("COM_OF_LOSS_T", 1.0, 0.0, 60.0, unit="s", doc="offboard loss timeout"),
        ParamSpec(
            "COM_OBL_RC_ACT",
            0,
            0,
            7,
            True,
            doc="offboard loss action: 0 Position 1 Altitude 2 Stabilized 3 Return 4 Land "
            "5 Hold 6 Terminate 7 Disarm (0-2 need RC: Return without it)",
        ),
        ParamSpec("NAV_DLL_ACT", 0, 0, 6, True, doc="GCS link loss action (>0: GCS needed)"),
        ParamSpec("COM_DISARM_LAND", 2.0, -1.0, 20.0, unit="s", doc="disarm after landing"),
        ParamSpec("COM_DISARM_PRFLT", 10.0, -1.0, 20.0, unit="s", doc="preflight auto-disarm"),
        ParamSpec("MPC_THR_HOVER", round(hover, 4), 0.1, 0.8, unit="norm", doc="hover thrust"),
        ParamSpec("THR_MDL_FAC", 0.0, 0.0, 1.0, doc="thrust curve: rel = (1-f) u + f u^2"),
        ParamSpec("MIS_TAKEOFF_ALT", 2.5, 0.0, 80.0, unit="m"),
        ParamSpec("MPC_LAND_SPEED", 0.7, 0.6, 3.0, unit="m/s"),
        ParamSpec("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, unit="m/s"),
        ParamSpec("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, unit="m/s"),
        ParamSpec("MPC_XY_VEL_MAX", 12.0, 0.0, 20.0, unit="m/s"),
        ParamSpec("MPC_TILTMAX_AIR", 45.0, 20.0, 89.0, unit="deg"),
        ParamSpec("RTL_RETURN_ALT", 60.0, 0.0, 150.0, unit="m"),
        ParamSpec("RTL_MIN_DIST", 10.0, 0.5, 100.0, unit="m", doc="closer: land in place"),
        ParamSpec("MC_ROLL_P", 6.5, 0.0, 12.0, unit="1/s"),
        ParamSpec("MC_PITCH_P", 6.5, 0.0, 12.0, unit="1/s"),
        ParamSpec("MC_YAW_P", 2.8, 0.0, 5.0, unit="1/s"),
        ParamSpec("MC_YAW_WEIGHT", 0.4, 0.0, 1.0),
        ParamSpec("MC_ROLLRATE_P", 0.15, 0.01, 0.5),
        ParamSpec("MC_ROLLRATE_I", 0.2, 0.0, 10.0),
        ParamSpec("MC_ROLLRATE_D", 0.003, 0.0, 0.01),
        ParamSpec("MC_RR_INT_LIM", 0.3, 0.0, 1.0),
        ParamSpec("MC_PITCHRATE_P", 0.15, 0.01, 0.6),
        ParamSpec("MC_PITCHRATE_I", 0.2, 0.0, 10.0),
        ParamSpec("MC_PITCHRATE_D", 0.003, 0.0, 0.01),
        ParamSpec("MC_PR_INT_LIM", 0.3, 0.0, 1.0),
        ParamSpec("MC_YAWRATE_P", 0.2, 0.0, 0.6),
        ParamSpec("MC_YAWRATE_I", 0.1, 0.0, 10.0),
        ParamSpec("MC_YAWRATE_D", 0.0, 0.0, 0.01),
        ParamSpec("MC_YR_INT_LIM", 0.3, 0.0, 1.0),
        ParamSpec("MC_YAW_TQ_CUTOFF", 2.0, 0.0, 10.0, unit="Hz", doc="yaw torque low-pass"),
        ParamSpec("IMU_DGYRO_CUTOFF", 20.0, 0.0, 1000.0, unit="Hz", doc="D-term low-pass"),
        ParamSpec("MC_ROLLRATE_MAX", 220.0, 0.0, 1800.0, unit="deg/s"),
        ParamSpec("MC_PITCHRATE_MAX", 220.0, 0.0, 1800.0, unit="deg/s"),
        ParamSpec("MC_YAWRATE_MAX", 200.0, 0.0, 1800.0, unit="deg/s"),
        ParamSpec("SYS_AUTOSTART", 10040, 0, 9999999, True, doc="airframe (SIH quadx)"),
    ]


def _ardupilot_params(vehicle: VehicleParams, hover: float) -> list[ParamSpec]:
    return [
        ParamSpec("GUID_OPTIONS", 0, 0, 1023, True, doc="bit 3 (8): thrust is thrust"),
        ParamSpec("GUID_TIMEOUT", 3.0, 0.1, 5.0, unit="s"),
        ParamSpec("MOT_THST_HOVER", round(hover, 4), 0.125, 0.6875, doc="hover thrust"),
        ParamSpec("MOT_THST_EXPO", 0.0, -1.0, 1.0, doc="thrust curve expo (as THR_MDL_FAC)"),
        ParamSpec("WPNAV_SPEED_UP", 250.0, 10.0, 1000.0, unit="cm/s"),
        ParamSpec("WPNAV_SPEED_DN", 150.0, 10.0, 500.0, unit="cm/s"),
        ParamSpec("LAND_SPEED", 50.0, 30.0, 200.0, unit="cm/s"),
        ParamSpec("PILOT_TKOFF_ALT", 0.0, 0.0, 1000.0, unit="cm"),
        ParamSpec("RTL_ALT", 1500.0, 30.0, 300000.0, unit="cm"),
        ParamSpec("DISARM_DELAY", 10, 0, 127, True, unit="s"),
        ParamSpec("ANGLE_MAX", 3000.0, 1000.0, 8000.0, unit="cdeg"),
        ParamSpec("ATC_ANG_RLL_P", 4.5, 3.0, 12.0),
        ParamSpec("ATC_ANG_PIT_P", 4.5, 3.0, 12.0),
        ParamSpec("ATC_ANG_YAW_P", 4.5, 3.0, 12.0),
        ParamSpec("ATC_RAT_RLL_P", 0.135, 0.01, 0.5),
        ParamSpec("ATC_RAT_RLL_I", 0.135, 0.0, 2.0),
        ParamSpec("ATC_RAT_RLL_D", 0.0036, 0.0, 0.05),
        ParamSpec("ATC_RAT_RLL_IMAX", 0.5, 0.0, 1.0),
        ParamSpec("ATC_RAT_PIT_P", 0.135, 0.01, 0.5),
        ParamSpec("ATC_RAT_PIT_I", 0.135, 0.0, 2.0),
        ParamSpec("ATC_RAT_PIT_D", 0.0036, 0.0, 0.05),
        ParamSpec("ATC_RAT_PIT_IMAX", 0.5, 0.0, 1.0),
        ParamSpec("ATC_RAT_YAW_P", 0.18, 0.01, 2.5),
        ParamSpec("ATC_RAT_YAW_I", 0.018, 0.0, 1.0),
        ParamSpec("ATC_RAT_YAW_D", 0.0, 0.0, 0.02),
        ParamSpec("ATC_RAT_YAW_IMAX", 0.5, 0.0, 1.0),
        ParamSpec("SYSID_THISMAV", 1, 1, 255, True),
    ]
