"""Autopilot profiles: what PX4 and ArduPilot Copter mean by the same MAVLink messages.

Owns, per autopilot (``docs/protocol.md``):

- flight modes: names <-> HEARTBEAT ``custom_mode``, and the MAV_CMD_DO_SET_MODE parameters
  (PX4: ``custom_mode = main << 16 | sub << 24``, param2 = main as a plain float, param3 =
  sub; ArduCopter: param2 = mode number);
- the offboard mode (PX4 OFFBOARD; ArduCopter GUIDED, or GUIDED_NOGPS without GPS) and the
  safe modes the runner falls back to (hold / land / rtl);
- SET_ATTITUDE_TARGET type masks (rates + thrust: 128 = attitude ignored, all three rates
  given, which both autopilots accept; attitude + thrust: 7 = rates ignored, or with the
  feed-forward each autopilot reads: PX4 3, the yaw rate; ArduCopter 0, all three) and thrust
  semantics (ArduCopter reads the scalar thrust as a climb-rate command unless GUID_OPTIONS
  bit 3 is set);
- parameters: the hover-thrust parameter, PARAM_VALUE decoding (PX4 sends integers
  bytewise in the float field, ArduPilot casts them), the force-arm magic.

Pure data and arithmetic; nothing here touches a link.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Literal

from hmmpc_offboard.errors import ConfigError

__all__ = [
    "MASK_ATTITUDE_RATES_FF",
    "MASK_ATTITUDE_THRUST",
    "MASK_ATTITUDE_YAW_FF",
    "MASK_RATES_THRUST",
    "ArduCopterProfile",
    "AutopilotProfile",
    "Px4Profile",
    "SafeMode",
    "make_profile",
]

CUSTOM_MODE_ENABLED = 1
SAFETY_ARMED = 128
# SET_ATTITUDE_TARGET type_mask bits (common.xml ATTITUDE_TARGET_TYPEMASK)
ROLL_RATE_IGNORE, PITCH_RATE_IGNORE, YAW_RATE_IGNORE = 1, 2, 4
THRUST_BODY_SET, THROTTLE_IGNORE, ATTITUDE_IGNORE = 32, 64, 128
MASK_RATES_THRUST = ATTITUDE_IGNORE  # 128
MASK_ATTITUDE_THRUST = ROLL_RATE_IGNORE | PITCH_RATE_IGNORE | YAW_RATE_IGNORE  # 7
# Attitude + thrust with the body rates it moves at as feed-forward, as each autopilot reads
# rates given beside an attitude (docs/protocol.md): PX4 the yaw rate alone (it ignores roll
# / pitch rates there, and with all three given publishes a rate setpoint too), ArduCopter
# all three (it rejects a partial rate mask).
MASK_ATTITUDE_YAW_FF = ROLL_RATE_IGNORE | PITCH_RATE_IGNORE  # 3
MASK_ATTITUDE_RATES_FF = 0

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12

SafeMode = Literal["hold", "land", "rtl"]
OutputKind = Literal["rate", "attitude"]

# MAV_PARAM_TYPE
_PARAM_INT_TYPES = {1: "B", 2: "b", 3: "H", 4: "h", 5: "I", 6: "i"}


@dataclass(frozen=True)
class AutopilotProfile:
    """Base: the fields every profile fills. Use `Px4Profile` / `ArduCopterProfile`."""

    name: str
    autopilot_id: int
    modes: tuple[tuple[str, int], ...]
    offboard_mode: str
    safe_modes: tuple[tuple[str, str], ...]
    hover_param: str
    force_arm_magic: float
    land_mode: str
    # The mask an attitude output goes out with over pymavlink (the feed-forward it reads).
    attitude_mask: int = MASK_ATTITUDE_THRUST

    # -- modes --------------------------------------------------------------------------------
    def custom_mode(self, mode: str) -> int:
        for name, cm in self.modes:
            if name == mode:
                return cm
        raise ConfigError(
            f"{self.name}: unknown mode {mode!r}; known: {', '.join(n for n, _ in self.modes)}"
        )

    def mode_name(self, custom_mode: int) -> str:
        for name, cm in self.modes:
            if cm == custom_mode:
                return name
        return f"0x{custom_mode:08x}"

    def set_mode_params(self, mode: str) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE param1..3 for ``mode``."""
        cm = self.custom_mode(mode)
        return float(CUSTOM_MODE_ENABLED), float(cm), 0.0

    def in_mode(self, custom_mode: int, mode: str) -> bool:
        return custom_mode == self.custom_mode(mode)

    def safe_mode(self, kind: SafeMode) -> str:
        for k, name in self.safe_modes:
            if k == kind:
                return name
        raise ConfigError(f"{self.name}: safe mode {kind!r}: allowed hold, land, rtl")

    # -- setpoints ----------------------------------------------------------------------------
    def type_mask(self, output: OutputKind) -> int:
        """The SET_ATTITUDE_TARGET type_mask an output goes out with over pymavlink."""
        if output == "rate":
            return MASK_RATES_THRUST
        if output == "attitude":
            return self.attitude_mask
        raise ConfigError(f"output {output!r}: MAVLink carries 'rate' or 'attitude'")

    # -- params -------------------------------------------------------------------------------
    def decode_param(self, value: float, param_type: int) -> float:
        """PARAM_VALUE.param_value -> the parameter's numeric value."""
        return float(value)


@dataclass(frozen=True)
class Px4Profile(AutopilotProfile):
    attitude_mask: int = MASK_ATTITUDE_YAW_FF

    def set_mode_params(self, mode: str) -> tuple[float, float, float]:
        cm = self.custom_mode(mode)
        # PX4 reads param2/param3 as the main/sub mode numbers (plain floats, not bits).
        return float(CUSTOM_MODE_ENABLED), float((cm >> 16) & 0xFF), float((cm >> 24) & 0xFF)

    def decode_param(self, value: float, param_type: int) -> float:
        # PX4 sends integer parameters bytewise in the float's four bytes (MAV_PROTOCOL
        # capability PARAM_ENCODE_BYTEWISE).
        fmt = _PARAM_INT_TYPES.get(param_type)
        if fmt is None:
            return float(value)
        raw = struct.pack("<f", value)
        return float(struct.unpack("<" + fmt, raw[: struct.calcsize(fmt)])[0])


@dataclass(frozen=True)
class ArduCopterProfile(AutopilotProfile):
    attitude_mask: int = MASK_ATTITUDE_RATES_FF
    gps: bool = True


def _px4_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


PX4 = Px4Profile(
    name="px4",
    autopilot_id=MAV_AUTOPILOT_PX4,
    modes=(
        ("MANUAL", _px4_mode(1)),
        ("ALTCTL", _px4_mode(2)),
        ("POSCTL", _px4_mode(3)),
        ("AUTO.READY", _px4_mode(4, 1)),
        ("AUTO.TAKEOFF", _px4_mode(4, 2)),
        ("AUTO.LOITER", _px4_mode(4, 3)),
        ("AUTO.MISSION", _px4_mode(4, 4)),
        ("AUTO.RTL", _px4_mode(4, 5)),
        ("AUTO.LAND", _px4_mode(4, 6)),
        ("ACRO", _px4_mode(5)),
        ("OFFBOARD", _px4_mode(6)),
        ("STABILIZED", _px4_mode(7)),
    ),
    offboard_mode="OFFBOARD",
    safe_modes=(("hold", "AUTO.LOITER"), ("land", "AUTO.LAND"), ("rtl", "AUTO.RTL")),
    hover_param="MPC_THR_HOVER",
    force_arm_magic=21196.0,
    land_mode="AUTO.LAND",
)

_COPTER_MODES = (
    ("STABILIZE", 0),
    ("ACRO", 1),
    ("ALT_HOLD", 2),
    ("AUTO", 3),
    ("GUIDED", 4),
    ("LOITER", 5),
    ("RTL", 6),
    ("CIRCLE", 7),
    ("LAND", 9),
    ("POSHOLD", 16),
    ("BRAKE", 17),
    ("SMART_RTL", 21),
    ("GUIDED_NOGPS", 20),
)

ARDUCOPTER = ArduCopterProfile(
    name="ardupilot",
    autopilot_id=MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes=_COPTER_MODES,
    offboard_mode="GUIDED",
    safe_modes=(("hold", "BRAKE"), ("land", "LAND"), ("rtl", "RTL")),
    hover_param="MOT_THST_HOVER",
    force_arm_magic=2989.0,
    land_mode="LAND",
    gps=True,
)

# hold = BRAKE: it holds position without RC input (LOITER reads the throttle stick).
# Without GPS ArduCopter can neither brake nor return: every safe mode is LAND.
ARDUCOPTER_NOGPS = ArduCopterProfile(
    name="ardupilot",
    autopilot_id=MAV_AUTOPILOT_ARDUPILOTMEGA,
    modes=_COPTER_MODES,
    offboard_mode="GUIDED_NOGPS",
    safe_modes=(("hold", "LAND"), ("land", "LAND"), ("rtl", "LAND")),
    hover_param="MOT_THST_HOVER",
    force_arm_magic=2989.0,
    land_mode="LAND",
    gps=False,
)

GUID_OPTIONS_SET_ATTITUDE_TARGET_THRUST = 8  # bit 3: thrust is thrust, not climb rate


def make_profile(autopilot: str | int, *, gps: bool = True) -> AutopilotProfile:
    """Profile by name ("px4", "ardupilot") or HEARTBEAT.autopilot id (12, 3)."""
    if autopilot in ("px4", MAV_AUTOPILOT_PX4):
        return PX4
    if autopilot in ("ardupilot", "arducopter", MAV_AUTOPILOT_ARDUPILOTMEGA):
        return ARDUCOPTER if gps else ARDUCOPTER_NOGPS
    raise ConfigError(f"autopilot {autopilot!r}: supported px4 (MAV_AUTOPILOT 12), ardupilot (3)")
