"""Emulated autopilot: modes, arming, offboard / guided rules, failsafes and inner loops.

Owns everything an autopilot decides, as pure logic with time injected: no sockets, no
clock reads, no randomness. The endpoint turns MAVLink messages into calls on an
`Autopilot` (`command`, `set_attitude_target`, `set_position_target_local_ned`,
`gcs_heartbeat`) and reads its observable state (`heartbeat`, `sys_status_sensors`,
`landed_state`, `attitude_target`, `events`) for telemetry; the bridge calls `update`
once per inner-loop step with the estimator output and applies the rotor commands.

Two personalities, each with the rules of ``shared/MAVLINK.md`` (the "Observed" rows win):

- `Px4Autopilot` (PX4 v1.17): custom_mode = main << 16 | sub << 24; DO_SET_MODE OFFBOARD is
  accepted as a mode *intention* even without setpoints, but arming is then
  TEMPORARILY_REJECTED until the stream is live; proof of life = any accepted setpoint in
  any mode, applied only in OFFBOARD; losing it for COM_OF_LOSS_T triggers COM_OBL_RC_ACT
  (no RC, so Position/Altitude/Stabilized fall back to Return), ~1.6 s after the last
  setpoint as observed; after the failsafe lands and disarms, the heartbeat returns to the
  user-intended mode. SET_ATTITUDE_TARGET follows ``mavlink_receiver.cpp``: attitude path
  when bit 128 is clear (roll/pitch rates ignored, yaw rate as feed-forward, thrust_body with
  bit 32, thrust 0 with bit 64 and not 32), otherwise the rate path when roll and pitch
  rates are both given (an ignored yaw rate leaves yaw uncontrolled).
- `ArduCopterAutopilot` (ArduCopter 4.7): GUIDED / GUIDED_NOGPS accept SET_ATTITUDE_TARGET
  (silently ignored elsewhere); the quaternion must be unit length; partial rate masks are
  rejected; all given rates are feed-forward; thrust is a climb-rate command
  ((thrust - 0.5) x 2 x WPNAV_SPEED_UP/DN) unless GUID_OPTIONS bit 3; after GUID_TIMEOUT
  without setpoints it levels and holds altitude, staying in GUIDED. Refused arming is
  FAILED plus a STATUSTEXT "Arm: ...".

Inner loops are PX4's: quaternion attitude P with reduced-attitude yaw weighting
(`AttitudeControl`) and a rate PID with derivative on the measurement and a limited,
landed-frozen integrator (`RateControl`), whose normalised output is scaled by the mixer's
per-axis torque authority. A simple cascaded position / velocity controller serves HOLD,
TAKEOFF, LAND, RTL, ArduPilot's climb-rate thrust and SET_POSITION_TARGET_LOCAL_NED.

Conventions: NED / FRD, quaternion [w, x, y, z] body -> world, SI units inside. Normalised
thrust u in [0, 1] maps to newtons through `ThrustMap` (PX4's THR_MDL_FAC curve); the hover
parameters MPC_THR_HOVER / MOT_THST_HOVER are initialised from the vehicle so that a client
seeding its thrust map from them starts right.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol

import numpy as np

from hmmpc_common.errors import ConfigError
from hmmpc_common.quat import cross3 as _cross
from hmmpc_common.quat import quat_conj as _qconj
from hmmpc_common.quat import quat_from_euler as _quat_from_euler
from hmmpc_common.quat import quat_from_rot as _quat_from_rotmat
from hmmpc_common.quat import quat_mul as _qmul
from hmmpc_common.quat import rot_from_quat as _rotmat
from hmmpc_common.quat import yaw_from_quat as _yaw
from hmmpc_common.vehicle import VehicleParams
from sim_bridge.dynamics import Mixer
from sim_bridge.sensors import Estimate

__all__ = [
    "ArduCopterAutopilot",
    "AttitudeControl",
    "Autopilot",
    "CommandResult",
    "Event",
    "ParamSpec",
    "ParamStore",
    "Px4Autopilot",
    "RateControl",
    "SetpointVerdict",
    "ThrustMap",
    "make_autopilot",
    "px4_custom_mode",
]

# --- MAVLink enum values used by the logic (numbers from common.xml) -------------------------
MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4

MAV_STATE_UNINIT = 0
MAV_STATE_BOOT = 1
MAV_STATE_STANDBY = 3
MAV_STATE_ACTIVE = 4
MAV_STATE_CRITICAL = 5

MAV_TYPE_QUADROTOR = 2
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12

FLAG_CUSTOM_MODE_ENABLED = 1
FLAG_AUTO_ENABLED = 4
FLAG_GUIDED_ENABLED = 8
FLAG_STABILIZE_ENABLED = 16
FLAG_MANUAL_INPUT_ENABLED = 64
FLAG_SAFETY_ARMED = 128

LANDED_UNDEFINED = 0
LANDED_ON_GROUND = 1
LANDED_IN_AIR = 2
LANDED_TAKEOFF = 3
LANDED_LANDING = 4

# events::Log levels of PX4's libevents (px4_platform_common/events.h); the EVENT message
# packs them as (internal << 4) | external.
LOG_CRITICAL = 2
LOG_ERROR = 3
LOG_WARNING = 4
LOG_INFO = 6

SEV_CRITICAL = 2
SEV_WARNING = 4
SEV_NOTICE = 5
SEV_INFO = 6

CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_COMPONENT_ARM_DISARM = 400

# SET_ATTITUDE_TARGET type_mask bits
ATT_ROLL_RATE_IGNORE = 1
ATT_PITCH_RATE_IGNORE = 2
ATT_YAW_RATE_IGNORE = 4
ATT_THRUST_BODY_SET = 32
ATT_THROTTLE_IGNORE = 64
ATT_ATTITUDE_IGNORE = 128

# SET_POSITION_TARGET_LOCAL_NED type_mask bits
POS_IGNORE = 1 | 2 | 4
VEL_IGNORE = 8 | 16 | 32
ACC_IGNORE = 64 | 128 | 256
POS_FORCE_SET = 512
POS_YAW_IGNORE = 1024
POS_YAW_RATE_IGNORE = 2048
MAV_FRAME_LOCAL_NED = 1

# SYS_STATUS sensor bits
SENSOR_GYRO = 1
SENSOR_ACCEL = 2
SENSOR_MAG = 4
SENSOR_BARO = 8
SENSOR_GPS = 32
SENSOR_RATE_CONTROL = 0x400
SENSOR_ATTITUDE = 0x800
SENSOR_YAW = 0x1000
SENSOR_Z = 0x2000
SENSOR_XY = 0x4000
SENSOR_MOTORS = 0x8000
SENSOR_AHRS = 0x200000
SENSOR_BATTERY = 0x2000000
SENSOR_PREARM = 0x10000000

PX4_FORCE_MAGIC = 21196
ARDUPILOT_FORCE_ARM_MAGIC = 2989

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


# --- small quaternion helpers (wxyz, body -> world) ---------------------------------------------


def _quat_from_two_vectors(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Shortest rotation taking unit vector src onto unit vector dst."""
    c = float(src @ dst)
    axis = _cross(src, dst)
    if c < -1.0 + 1e-9:
        # Antiparallel: rotate pi about any axis orthogonal to src.
        perp = _cross(src, np.array([1.0, 0.0, 0.0]))
        if np.linalg.norm(perp) < 1e-6:
            perp = _cross(src, np.array([0.0, 1.0, 0.0]))
        perp /= np.linalg.norm(perp)
        return np.array([0.0, *perp])
    q = np.array([1.0 + c, *axis])
    return q / np.linalg.norm(q)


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


# --- thrust normalisation -------------------------------------------------------------------------


class ThrustMap:
    """Normalised collective thrust u in [0, 1] <-> newtons.

    PX4's thrust model: relative thrust = (1 - f) u + f u^2 of the vehicle's maximum
    (f = THR_MDL_FAC, 0 = linear). The same curve stands in for ArduPilot's MOT_THST_EXPO.
    """

    def __init__(self, max_thrust_n: float, factor: float = 0.0) -> None:
        self.max_thrust_n = max_thrust_n
        self.factor = factor

    def to_newton(self, u: float) -> float:
        u = min(max(u, 0.0), 1.0)
        f = self.factor
        return ((1.0 - f) * u + f * u * u) * self.max_thrust_n

    def to_normalised(self, thrust_n: float) -> float:
        rel = min(max(thrust_n / self.max_thrust_n, 0.0), 1.0)
        f = self.factor
        if f < 1e-9:
            return rel
        # Solve f u^2 + (1 - f) u - rel = 0 for the positive root.
        return (-(1.0 - f) + math.sqrt((1.0 - f) ** 2 + 4.0 * f * rel)) / (2.0 * f)


# --- inner loops (PX4 AttitudeControl / RateControl) ----------------------------------------------


class AttitudeControl:
    """PX4's quaternion attitude P controller with reduced-attitude yaw de-prioritisation.

    `update` returns the body-rate setpoint (rad/s, FRD) for attitude ``q`` towards ``qd``,
    plus the world-z yaw-rate feed-forward, clamped to the rate limits.
    """

    def __init__(self) -> None:
        self.gain = np.array([6.5, 6.5, 2.8])
        self.yaw_weight = 0.4
        self.rate_limit = np.deg2rad([220.0, 220.0, 200.0])

    def update(self, q: np.ndarray, qd: np.ndarray, yawspeed_ff: float = 0.0) -> np.ndarray:
        e_z = _rotmat(q)[:, 2]
        e_z_d = _rotmat(qd)[:, 2]
        qd_red = _qmul(_quat_from_two_vectors(e_z, e_z_d), q)
        if abs(qd_red[1]) > 1.0 - 1e-5 or abs(qd_red[2]) > 1.0 - 1e-5:
            # 180 deg tilt error: the reduced attitude is ill-defined; use the full one.
            qd_red = qd
        else:
            q_mix = _qmul(_qconj(qd_red), qd)
            if q_mix[0] < 0.0:
                q_mix = -q_mix
            w = min(max(q_mix[0], -1.0), 1.0)
            z = min(max(q_mix[3], -1.0), 1.0)
            q_mix = np.array(
                [
                    math.cos(self.yaw_weight * math.acos(w)),
                    0.0,
                    0.0,
                    math.sin(self.yaw_weight * math.asin(z)),
                ]
            )
            qd_red = _qmul(qd_red, q_mix)
        qe = _qmul(_qconj(q), qd_red)
        if qe[0] < 0.0:
            qe = -qe
        rate_sp = 2.0 * qe[1:] * self.gain
        if math.isfinite(yawspeed_ff):
            # Feed-forward about world z, expressed in the body frame.
            rate_sp = rate_sp + _rotmat(q)[2, :] * yawspeed_ff
        return np.clip(rate_sp, -self.rate_limit, self.rate_limit)


class RateController(Protocol):
    """What the bridge needs from a rate controller (PID here; the paper's MPC elsewhere)."""

    def reset(self) -> None: ...

    def update(
        self,
        rate: np.ndarray,
        rate_sp: np.ndarray,
        angular_accel: np.ndarray,
        dt: float,
        landed: bool,
    ) -> np.ndarray:
        """Body torque command, normalised to [-1, 1] per axis."""
        ...


class RateControl:
    """PX4's rate PID: u = P e + I int(e) - D d(rate)/dt + FF rate_sp, normalised torque.

    Derivative on the measurement (angular acceleration, not error) so setpoint steps do not
    kick; the integrator is limited per axis, shrinks its gain at large errors (PX4's
    ``i_factor``) and is frozen while landed so it cannot wind up against the ground.
    """

    def __init__(self) -> None:
        self.p = np.array([0.15, 0.15, 0.2])
        self.i = np.array([0.2, 0.2, 0.1])
        self.d = np.array([0.003, 0.003, 0.0])
        self.ff = np.zeros(3)
        self.int_lim = np.array([0.3, 0.3, 0.3])
        self.integral = np.zeros(3)

    def reset(self) -> None:
        self.integral = np.zeros(3)

    def update(
        self,
        rate: np.ndarray,
        rate_sp: np.ndarray,
        angular_accel: np.ndarray,
        dt: float,
        landed: bool,
    ) -> np.ndarray:
        err = rate_sp - rate
        torque = self.p * err + self.integral - self.d * angular_accel + self.ff * rate_sp
        if not landed:
            i_factor = np.clip(1.0 - (err / math.radians(400.0)) ** 2, 0.0, 1.0)
            self.integral = np.clip(
                self.integral + i_factor * self.i * err * dt, -self.int_lim, self.int_lim
            )
        return np.clip(torque, -1.0, 1.0)


class _PositionControl:
    """Cascaded P position / PID velocity control -> desired acceleration (NED, m/s^2)."""

    def __init__(self) -> None:
        self.kp = np.array([0.95, 0.95, 1.0])
        self.kv = np.array([1.8, 1.8, 4.0])
        self.ki = np.array([0.4, 0.4, 2.0])
        self.int = np.zeros(3)

    def reset(self) -> None:
        self.int = np.zeros(3)

    def update(
        self,
        est: Estimate,
        pos_sp: np.ndarray | None,
        vel_sp: np.ndarray | None,
        acc_ff: np.ndarray | None,
        dt: float,
        vmax_xy: float,
        vmax_up: float,
        vmax_dn: float,
        freeze_int: bool,
    ) -> np.ndarray:
        vel_cmd = np.zeros(3) if vel_sp is None else np.array(vel_sp, float)
        if pos_sp is not None:
            vel_cmd = vel_cmd + self.kp * (pos_sp - est.pos_ned)
        nxy = math.hypot(vel_cmd[0], vel_cmd[1])
        if nxy > vmax_xy > 0.0:
            vel_cmd[:2] *= vmax_xy / nxy
        vel_cmd[2] = min(max(vel_cmd[2], -vmax_up), vmax_dn)
        err = vel_cmd - est.vel_ned
        if not freeze_int:
            self.int = np.clip(self.int + self.ki * err * dt, -3.0, 3.0)
        acc = self.kv * err + self.int
        if acc_ff is not None:
            acc = acc + acc_ff
        return acc


# --- results and events ---------------------------------------------------------------------------


@dataclass(frozen=True)
class CommandResult:
    """Outcome of a COMMAND_LONG / COMMAND_INT: MAV_RESULT plus an optional STATUSTEXT."""

    result: int
    text: str | None = None
    severity: int = SEV_WARNING
    duplicate_ack: bool = False  # PX4 v1.17 ACKs DO_SET_MODE twice
    invalid: bool = False  # a required parameter was NaN / out of range (counted as a drop)


class SetpointVerdict(Enum):
    ACCEPTED = "accepted"  # valid; counts as proof of life (applied if the mode allows)
    IGNORED = "ignored"  # valid but not applicable (e.g. ArduPilot outside GUIDED)
    INVALID = "invalid"  # NaN / out-of-range / malformed: dropped, counted, no state change


@dataclass(frozen=True)
class Event:
    """Something the autopilot tells its links: a STATUSTEXT, a PX4 event, or both.

    ``event``: the libevents name of PX4's EVENT twin (None: STATUSTEXT only);
    ``log_levels``: its (internal << 4) | external levels; ``statustext``: False for PX4
    reports that exist only as events (health checks, failsafes).
    """

    t_s: float
    severity: int
    text: str
    event: str | None = None
    log_levels: int = 0
    statustext: bool = True


@dataclass
class _Setpoint:
    """The latest accepted offboard / guided setpoint, in physical units."""

    kind: str  # "attitude" | "rates" | "position" | "velocity" | "climb_attitude"
    q_d: np.ndarray | None = None
    rates: np.ndarray | None = None  # rad/s, NaN = uncontrolled axis (PX4 ignored yaw)
    yaw_ff: float = math.nan
    thrust_n: float | None = None
    thrust_body_n: np.ndarray | None = None
    climb_rate: float | None = None  # m/s, up positive (ArduPilot thrust semantics)
    pos_ned: np.ndarray | None = None
    vel_ned: np.ndarray | None = None
    acc_ned: np.ndarray | None = None
    yaw: float | None = None
    yaw_rate: float | None = None
    raw_type_mask: int = 0
    raw_q: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    raw_rates: tuple[float, float, float] = (0.0, 0.0, 0.0)
    raw_thrust: float = 0.0


@dataclass
class _Demand:
    """What the inner loops are asked to do this step."""

    kind: str  # "idle" | "off" | "position" | "attitude" | "rates"
    pos: np.ndarray | None = None
    vel: np.ndarray | None = None
    acc: np.ndarray | None = None
    yaw: float | None = None
    yaw_rate: float = 0.0
    q_d: np.ndarray | None = None
    rates: np.ndarray | None = None
    yaw_ff: float = math.nan
    thrust_n: float | None = None
    climb_rate: float | None = None
    vmax_up: float = 3.0
    vmax_dn: float = 1.5


# --- the autopilot --------------------------------------------------------------------------------


@dataclass
class _Flight:
    armed: bool = False
    t_armed: float = 0.0
    in_air: bool = False
    has_taken_off: bool = False
    t_low: float | None = None  # since when the vehicle looks landed
    t_landed: float | None = None  # when it touched down after a flight
    landing: bool = False
    hold_pos: np.ndarray = field(default_factory=lambda: np.zeros(3))
    hold_yaw: float = 0.0


class Autopilot:
    """Shared flight core; personalities override the mode / arming / setpoint rules.

    Parameters
    ----------
    vehicle : the airframe (mass, thrust limits) the controllers assume.
    mixer : the plant's mixer; allocates [thrust, torques] to rotor speeds and gives the
        per-axis torque authority used to scale the normalised rate-loop output.
    boot_time_s : simulated seconds until the estimator is "converged" (health bits, home,
        arming allowed). PX4 v1.17 SITL: ~4.5 s.
    rate_controller : replaces the PX4-style PID (anything with `RateController`'s methods).
    """

    personality = "base"
    autopilot_type = 0
    force_magic = PX4_FORCE_MAGIC

    def __init__(
        self,
        vehicle: VehicleParams,
        mixer: Mixer,
        *,
        boot_time_s: float = 4.5,
        rate_controller: RateController | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.mixer = mixer
        self.boot_time_s = boot_time_s
        self.params = self._make_params()
        self.thrust_map = ThrustMap(vehicle.max_thrust_n)
        self.att_ctrl = AttitudeControl()
        self.rate_ctrl: RateController = rate_controller or RateControl()
        self.pos_ctrl = _PositionControl()
        self.tau_max = mixer.torque_limits_nm(vehicle.weight_n)
        self.events: list[Event] = []
        self.flight = _Flight()
        self.setpoint: _Setpoint | None = None
        self.last_sp_t = -math.inf
        self.home_ned = np.zeros(3)
        self.home_valid = False
        self.last_gcs_heartbeat_t = -math.inf
        self._omega_prev: np.ndarray | None = None
        self._ang_accel = np.zeros(3)
        self._att_target: tuple[int, np.ndarray, np.ndarray, float] = (
            0,
            np.array([1.0, 0.0, 0.0, 0.0]),
            np.zeros(3),
            0.0,
        )
        self._last_est: Estimate | None = None
        self._ready_announced = False
        self._idle_since: float | None = None
        self._dt = 0.004
        self._mode_t = 0.0
        self.params.listeners.append(self._on_param)
        self._apply_params()

    # -- hooks for personalities ----------------------------------------------------------------
    def _make_params(self) -> ParamStore:
        raise NotImplementedError

    def _apply_params(self) -> None:
        raise NotImplementedError

    def heartbeat(self, t_s: float) -> tuple[int, int, int, int, int]:
        """(type, autopilot, base_mode, custom_mode, system_status)."""
        raise NotImplementedError

    def arming_check(self, t_s: float) -> str | None:
        """None if arming would be accepted now, else the denial text."""
        raise NotImplementedError

    def _supervise(self, t_s: float, est: Estimate) -> None:
        raise NotImplementedError

    def _demand(self, t_s: float, est: Estimate) -> _Demand:
        raise NotImplementedError

    def command(self, t_s: float, command: int, p: tuple[float, ...]) -> CommandResult | None:
        """Handle an autopilot command (None: not an autopilot command, endpoint decides)."""
        raise NotImplementedError

    def set_attitude_target(
        self,
        t_s: float,
        type_mask: int,
        q: tuple[float, float, float, float],
        body_rates: tuple[float, float, float],
        thrust: float,
        thrust_body: tuple[float, float, float] | None = None,
    ) -> tuple[SetpointVerdict, str]:
        raise NotImplementedError

    # -- shared API --------------------------------------------------------------------------------
    def _on_param(self, name: str, value: float) -> None:
        self._apply_params()

    def emit(
        self,
        t_s: float,
        text: str,
        severity: int = SEV_INFO,
        *,
        event: str | None = None,
        log_levels: int = 0,
        statustext: bool = True,
    ) -> None:
        self.events.append(Event(t_s, severity, text, event, log_levels, statustext))

    def _reject(self, t_s: float, result: int, text: str) -> CommandResult:
        """A refused command: the ACK result plus the STATUSTEXT event explaining it."""
        self.emit(t_s, text, SEV_CRITICAL)
        return CommandResult(result, text, SEV_CRITICAL)

    def drain_events(self) -> list[Event]:
        out, self.events = self.events, []
        return out

    @property
    def armed(self) -> bool:
        return self.flight.armed

    def booted(self, t_s: float) -> bool:
        return t_s >= self.boot_time_s

    def local_position_valid(self, t_s: float) -> bool:
        """Whether LOCAL_POSITION_NED / ODOMETRY are sent (PX4: always, from boot)."""
        return True

    def _ready_texts(self) -> tuple[str, ...]:
        """STATUSTEXTs when the estimator has converged (position valid, armable)."""
        return ()

    def gcs_heartbeat(self, t_s: float) -> None:
        self.last_gcs_heartbeat_t = t_s

    def landed_state(self) -> int:
        f = self.flight
        if not f.in_air:
            return LANDED_ON_GROUND
        if f.landing:
            return LANDED_LANDING
        return LANDED_IN_AIR

    def sys_status_sensors(self, t_s: float) -> tuple[int, int, int]:
        """(present, enabled, health) SYS_STATUS bitmasks with MAVSDK's health bits."""
        base = SENSOR_GYRO | SENSOR_ACCEL | SENSOR_MAG | SENSOR_BARO | SENSOR_AHRS
        ctrl = SENSOR_RATE_CONTROL | SENSOR_ATTITUDE | SENSOR_YAW | SENSOR_Z | SENSOR_XY
        present = base | SENSOR_GPS | ctrl | SENSOR_MOTORS | SENSOR_BATTERY | SENSOR_PREARM
        enabled = present
        health = base | ctrl | SENSOR_MOTORS | SENSOR_BATTERY
        if self.booted(t_s):
            health |= SENSOR_GPS
        if self.arming_check(t_s) is None or self.flight.armed:
            health |= SENSOR_PREARM
        return present, enabled, health

    def attitude_target(self) -> tuple[int, np.ndarray, np.ndarray, float]:
        """What the attitude loop is tracking: (type_mask, q, body_rates, thrust 0..1)."""
        return self._att_target

    def reset(self, t_s: float, est: Estimate) -> None:
        self.flight = _Flight(hold_pos=est.pos_ned.copy(), hold_yaw=_yaw(est.q_ned_frd))
        self.home_ned = est.pos_ned.copy()
        self.home_valid = False
        self.setpoint = None
        self.last_sp_t = -math.inf
        self._omega_prev = None
        self._idle_since = None
        self.rate_ctrl.reset()
        self.pos_ctrl.reset()

    # -- arming helpers ----------------------------------------------------------------------------
    def _arm(
        self, t_s: float, est: Estimate | None, text: str = "Armed by external command"
    ) -> None:
        f = self.flight
        f.armed = True
        f.t_armed = t_s
        f.has_taken_off = False
        f.t_landed = None
        self.rate_ctrl.reset()
        self.pos_ctrl.reset()
        if est is not None:
            # Home is set on arming, as both autopilots do.
            self.home_ned = est.pos_ned.copy()
            f.hold_pos = est.pos_ned.copy()
            f.hold_yaw = _yaw(est.q_ned_frd)
        self.emit(t_s, text, SEV_INFO)

    def _disarm(self, t_s: float, why: str) -> None:
        if not self.flight.armed:
            return
        self.flight.armed = False
        self.flight.landing = False
        self.rate_ctrl.reset()
        self.pos_ctrl.reset()
        self.emit(t_s, why, SEV_INFO)
        self._on_disarmed(t_s)

    def _on_disarmed(self, t_s: float) -> None:
        """Personality hook: clear failsafes etc."""

    def _capture_hold(self, est: Estimate | None) -> None:
        if est is not None:
            self.flight.hold_pos = est.pos_ned.copy()
            self.flight.hold_yaw = _yaw(est.q_ned_frd)

    # -- the loop ----------------------------------------------------------------------------------
    def _update_landed(self, t_s: float, est: Estimate) -> None:
        f = self.flight
        alt = -est.pos_ned[2]
        if not f.in_air:
            if f.armed and alt > 0.3:
                f.in_air = True
                f.has_taken_off = True
                f.t_low = None
                f.t_landed = None
            return
        looks_landed = alt < 0.15 and abs(est.vel_ned[2]) < 0.3
        if looks_landed:
            if f.t_low is None:
                f.t_low = t_s
            elif t_s - f.t_low > 0.5:
                f.in_air = False
                f.landing = False
                f.t_landed = t_s
                self.emit(t_s, "Landing detected", SEV_INFO)
        else:
            f.t_low = None

    def update(self, t_s: float, dt_s: float, est: Estimate) -> np.ndarray:
        """One inner-loop step: supervise, run the active mode's controllers, mix.

        Returns rotor speed commands (rad/s, shape (4,)).
        """
        self._last_est = est
        self._dt = dt_s
        if self.booted(t_s) and not self.home_valid:
            self.home_valid = True
            self.home_ned = est.pos_ned.copy()
        if self.booted(t_s) and not self._ready_announced:
            self._ready_announced = True
            for text in self._ready_texts():
                self.emit(t_s, text, SEV_INFO)
        # Angular acceleration for the D term: differentiated rate, low-passed (~30 Hz).
        if self._omega_prev is not None and dt_s > 0.0:
            raw = (est.omega_frd - self._omega_prev) / dt_s
            a = min(1.0, dt_s * 2.0 * math.pi * 30.0)
            self._ang_accel = self._ang_accel + a * (raw - self._ang_accel)
        self._omega_prev = est.omega_frd.copy()

        self._update_landed(t_s, est)
        self._supervise(t_s, est)
        if not self.flight.armed:
            self._att_target = (0, est.q_ned_frd.copy(), np.zeros(3), 0.0)
            return np.zeros(4)
        demand = self._demand(t_s, est)
        return self._control(t_s, dt_s, est, demand)

    def _control(self, t_s: float, dt_s: float, est: Estimate, d: _Demand) -> np.ndarray:
        veh = self.vehicle
        landed = not self.flight.in_air
        if d.kind == "off":
            return np.zeros(4)
        self._idle_since = (
            (self._idle_since if self._idle_since is not None else t_s)
            if (d.kind == "idle")
            else None
        )
        if d.kind == "idle":
            self._att_target = (0, est.q_ned_frd.copy(), np.zeros(3), 0.05)
            return self.mixer.allocate(0.05 * self.thrust_map.max_thrust_n, np.zeros(3))
        q = est.q_ned_frd
        if d.kind == "position" or (d.kind == "attitude" and d.climb_rate is not None):
            if d.kind == "position":
                vmax_xy = self._vmax_xy()
                acc = self.pos_ctrl.update(
                    est, d.pos, d.vel, d.acc, dt_s, vmax_xy, d.vmax_up, d.vmax_dn, landed
                )
                yaw = self.flight.hold_yaw if d.yaw is None else d.yaw
                q_d, thrust_n = self._acc_to_attitude(acc, yaw)
                yaw_ff = d.yaw_rate
            else:
                # Climb-rate thrust: the attitude comes from the client, the collective from
                # a vertical velocity loop (ArduPilot's default SET_ATTITUDE_TARGET meaning).
                vel = np.array([est.vel_ned[0], est.vel_ned[1], -float(d.climb_rate)])
                acc = self.pos_ctrl.update(
                    est, None, vel, None, dt_s, 1e9, d.vmax_up, d.vmax_dn, landed
                )
                assert d.q_d is not None
                q_d = d.q_d
                tilt_cos = max(0.5, _rotmat(q)[2, 2])
                thrust_n = veh.mass_kg * (veh.gravity_m_s2 - acc[2]) / tilt_cos
                yaw_ff = d.yaw_ff
            if (
                landed
                and d.kind == "position"
                and (d.pos is None or d.pos[2] > -0.2 + est.pos_ned[2])
            ):
                # Target on or below the ground: stay spooled at idle, do not push into it.
                if d.vel is None or d.vel[2] >= 0.0:
                    self.pos_ctrl.reset()
                    self._att_target = (0, est.q_ned_frd.copy(), np.zeros(3), 0.05)
                    return self.mixer.allocate(0.05 * self.thrust_map.max_thrust_n, np.zeros(3))
            rate_sp = self.att_ctrl.update(q, q_d, yaw_ff)
            if d.kind == "attitude" and d.rates is not None:
                rate_sp = rate_sp + d.rates
            mask = ATT_ROLL_RATE_IGNORE | ATT_PITCH_RATE_IGNORE
        elif d.kind == "attitude":
            assert d.q_d is not None
            q_d = d.q_d
            rate_sp = self.att_ctrl.update(q, q_d, d.yaw_ff)
            if d.rates is not None:
                rate_sp = rate_sp + d.rates
            thrust_n = float(d.thrust_n or 0.0)
            mask = ATT_ROLL_RATE_IGNORE | ATT_PITCH_RATE_IGNORE
        else:  # rates
            assert d.rates is not None
            rate_sp = np.array(d.rates, float)
            q_d = q.copy()
            thrust_n = float(d.thrust_n or 0.0)
            mask = ATT_ATTITUDE_IGNORE
        thrust_n = min(max(thrust_n, 0.0), self.thrust_map.max_thrust_n)
        rate = est.omega_frd
        uncontrolled = ~np.isfinite(rate_sp)
        rate_sp_f = np.where(uncontrolled, rate, rate_sp)
        u = self.rate_ctrl.update(rate, rate_sp_f, self._ang_accel, dt_s, landed)
        u = np.where(uncontrolled, 0.0, u)
        tau = u * self.tau_max
        rates_tm = np.where(uncontrolled, 0.0, rate_sp)
        self._att_target = (mask, q_d, rates_tm, self.thrust_map.to_normalised(thrust_n))
        return self.mixer.allocate(thrust_n, tau)

    def _vmax_xy(self) -> float:
        return 5.0

    def _tilt_max(self) -> float:
        return math.radians(45.0)

    def _acc_to_attitude(self, acc_ned: np.ndarray, yaw: float) -> tuple[np.ndarray, float]:
        """Desired acceleration -> attitude with the thrust axis aligned, collective in N."""
        veh = self.vehicle
        g = veh.gravity_m_s2
        # Thrust acts along -z_body: R e_z = (g e_z - acc) / |.|
        f = np.array([-acc_ned[0], -acc_ned[1], g - acc_ned[2]])
        if f[2] < 0.1 * g:
            f[2] = 0.1 * g  # never command thrust pointing down
        # Tilt limit: shrink the horizontal part.
        tilt_max = self._tilt_max()
        h = math.hypot(f[0], f[1])
        if h > f[2] * math.tan(tilt_max):
            s = f[2] * math.tan(tilt_max) / h
            f[0] *= s
            f[1] *= s
        z_b = f / np.linalg.norm(f)
        x_c = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        y_b = _cross(z_b, x_c)
        y_b /= np.linalg.norm(y_b)
        x_b = _cross(y_b, z_b)
        r = np.column_stack([x_b, y_b, z_b])
        thrust_n = veh.mass_kg * float(np.linalg.norm(f))
        return _quat_from_rotmat(r), thrust_n

    # -- common setpoint validation ----------------------------------------------------------------
    @staticmethod
    def _finite(*values: float) -> bool:
        return all(math.isfinite(v) for v in values)


# ==================================================================================================
# PX4
# ==================================================================================================

# Commander's health checks update a few times a second: v1.17 showed system_status 3 and
# accepted arming ~0.3 s after setpoints started.
_PX4_OFFBOARD_HEALTH_LATENCY_S = 0.3
# Observed: RTL ~1.6 s after the last setpoint with COM_OF_LOSS_T 1.0 s (failsafe state
# machine latency on top of the timeout). The vehicle holds position meanwhile.
_PX4_FAILSAFE_ACTION_DELAY_S = 0.6
# Rates with |w| above this are not a plausible setpoint (PX4's limits top out at 1800 deg/s).
_MAX_RATE_SP_RAD_S = math.radians(1800.0)
_PX4_SELECTABLE = {
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_LOITER): Px4Mode.HOLD,
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_TAKEOFF): Px4Mode.TAKEOFF,
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_LAND): Px4Mode.LAND,
    px4_custom_mode(PX4_MAIN_AUTO, PX4_SUB_RTL): Px4Mode.RTL,
    px4_custom_mode(PX4_MAIN_OFFBOARD, 0): Px4Mode.OFFBOARD,
}


class Px4Autopilot(Autopilot):
    """PX4 v1.17 multicopter personality (SITL without RC)."""

    personality = "px4"
    autopilot_type = MAV_AUTOPILOT_PX4
    force_magic = PX4_FORCE_MAGIC

    def __init__(self, vehicle: VehicleParams, mixer: Mixer, **kw: object) -> None:
        self.user_mode = Px4Mode.HOLD  # the mode intention
        self.nav_mode = Px4Mode.HOLD  # what runs (differs during a failsafe)
        self.failsafe: str | None = None
        self._loss_since: float | None = None
        self._stream_start_t = -math.inf
        self._rtl_phase = "climb"
        super().__init__(vehicle, mixer, **kw)  # type: ignore[arg-type]

    def _make_params(self) -> ParamStore:
        hover = self.vehicle.weight_n / self.vehicle.max_thrust_n
        return ParamStore(_px4_params(self.vehicle, hover), encoding="bytewise")

    def reset(self, t_s: float, est: Estimate) -> None:
        super().reset(t_s, est)
        self.user_mode = self.nav_mode = Px4Mode.HOLD
        self.failsafe = None
        self._loss_since = None
        self._stream_start_t = -math.inf

    def _apply_params(self) -> None:
        p = self.params
        self.thrust_map = ThrustMap(self.vehicle.max_thrust_n, p["THR_MDL_FAC"])
        self.att_ctrl.gain = np.array([p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"]])
        self.att_ctrl.yaw_weight = p["MC_YAW_WEIGHT"]
        self.att_ctrl.rate_limit = np.deg2rad(
            [p["MC_ROLLRATE_MAX"], p["MC_PITCHRATE_MAX"], p["MC_YAWRATE_MAX"]]
        )
        rc = self.rate_ctrl
        if isinstance(rc, RateControl):
            rc.p = np.array([p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"]])
            rc.i = np.array([p["MC_ROLLRATE_I"], p["MC_PITCHRATE_I"], p["MC_YAWRATE_I"]])
            rc.d = np.array([p["MC_ROLLRATE_D"], p["MC_PITCHRATE_D"], p["MC_YAWRATE_D"]])
            rc.int_lim = np.array([p["MC_RR_INT_LIM"], p["MC_PR_INT_LIM"], p["MC_YR_INT_LIM"]])

    def _ready_texts(self) -> tuple[str, ...]:
        return ("Ready for takeoff!",)

    def _vmax_xy(self) -> float:
        return min(self.params["MPC_XY_VEL_MAX"], 5.0)

    def _tilt_max(self) -> float:
        return math.radians(self.params["MPC_TILTMAX_AIR"])

    # -- observable state --------------------------------------------------------------------------
    def offboard_available(self, t_s: float) -> bool:
        """Setpoints arriving within COM_OF_LOSS_T and live long enough for the health check."""
        return (
            t_s - self.last_sp_t <= self.params["COM_OF_LOSS_T"]
            and t_s - self._stream_start_t >= _PX4_OFFBOARD_HEALTH_LATENCY_S
        )

    def heartbeat(self, t_s: float) -> tuple[int, int, int, int, int]:
        base = FLAG_CUSTOM_MODE_ENABLED | FLAG_AUTO_ENABLED | FLAG_GUIDED_ENABLED
        base |= FLAG_STABILIZE_ENABLED
        if self.flight.armed:
            base |= FLAG_SAFETY_ARMED
            status = MAV_STATE_CRITICAL if self.failsafe else MAV_STATE_ACTIVE
        else:
            status = MAV_STATE_STANDBY if self.arming_check(t_s) is None else MAV_STATE_UNINIT
        return MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_PX4, base, self.nav_mode.custom_mode, status

    def arming_check(self, t_s: float) -> str | None:
        f = self._arming_failure(t_s)
        return None if f is None else f[0]

    def _arming_failure(self, t_s: float) -> tuple[str, str, int, str | None] | None:
        """The first failing health check as PX4 reports it: (message, event name, log
        level, "Preflight Fail" text twin or None), from HealthAndArmingChecks."""
        if not self.booted(t_s):
            return ("No valid local position estimate", "check_modes_local_pos", LOG_ERROR, None)
        if self.params["NAV_DLL_ACT"] > 0 and t_s - self.last_gcs_heartbeat_t > 5.0:
            text = "No connection to the ground control station"
            return (text, "check_rc_dl_no_dllink", LOG_ERROR, f"Preflight Fail: {text}")
        if self.user_mode == Px4Mode.OFFBOARD and not self.offboard_available(t_s):
            return ("No offboard signal", "check_modes_offboard_signal", LOG_ERROR, None)
        if self.nav_mode in (Px4Mode.LAND, Px4Mode.RTL):
            return ("Mode not suitable for arming", "check_modes_cannot_takeoff", LOG_INFO, None)
        return None

    # -- commands ----------------------------------------------------------------------------------
    def command(self, t_s: float, command: int, p: tuple[float, ...]) -> CommandResult | None:
        if command == CMD_COMPONENT_ARM_DISARM:
            return self._cmd_arm(t_s, p)
        if command == CMD_DO_SET_MODE:
            return self._cmd_set_mode(t_s, p)
        if command == CMD_NAV_TAKEOFF:
            return self._select(t_s, Px4Mode.TAKEOFF, takeoff_alt=p[6])
        if command == CMD_NAV_LAND:
            return self._select(t_s, Px4Mode.LAND)
        if command == CMD_NAV_RETURN_TO_LAUNCH:
            return self._select(t_s, Px4Mode.RTL)
        return None

    def _cmd_arm(self, t_s: float, p: tuple[float, ...]) -> CommandResult:
        if not self._finite(p[0]) or p[0] not in (0.0, 1.0):
            return CommandResult(MAV_RESULT_DENIED, "Arming: invalid param1", invalid=True)
        force = int(p[1]) == PX4_FORCE_MAGIC if math.isfinite(p[1]) else False
        if p[0] == 0.0:
            # MAVSDK's arm_force sends param1 = 0 with 21196: a forced disarm, as PX4 reads it.
            if not self.flight.armed:
                return CommandResult(MAV_RESULT_ACCEPTED)
            if self.flight.in_air and not force:
                return self._reject(
                    t_s, MAV_RESULT_TEMPORARILY_REJECTED, "Disarming denied: not landed"
                )
            self._disarm(t_s, "Disarmed by external command")
            return CommandResult(MAV_RESULT_ACCEPTED)
        if self.flight.armed:
            return CommandResult(MAV_RESULT_ACCEPTED)
        # External force-arm still runs the checks in PX4 (MAVLINK.md): force is not a bypass.
        fail = self._arming_failure(t_s)
        if fail is not None:
            detail, name, level, preflight = fail
            # The health report (events only; some checks add a tab-marked text twin), then
            # Commander's refusal, which is both an event and a tab-marked STATUSTEXT.
            self.emit(
                t_s,
                detail,
                SEV_WARNING,
                event=name,
                log_levels=level << 4 | level,
                statustext=False,
            )
            if preflight is not None:
                self.emit(t_s, preflight + "\t", SEV_WARNING)
            why = "Arming denied: Resolve system health failures first"
            self.emit(
                t_s,
                why + "\t",
                SEV_CRITICAL,
                event="commander_arm_denied_resolve_failures",
                log_levels=LOG_INFO << 4 | LOG_CRITICAL,
            )
            return CommandResult(MAV_RESULT_TEMPORARILY_REJECTED, f"{why} ({detail})", SEV_CRITICAL)
        self._arm(t_s, self._last_est)
        return CommandResult(MAV_RESULT_ACCEPTED)

    def _cmd_set_mode(self, t_s: float, p: tuple[float, ...]) -> CommandResult:
        if not self._finite(p[0], p[1]) or not (0 <= p[0] <= 255 and 0 <= p[1] <= 255):
            return CommandResult(MAV_RESULT_DENIED, invalid=True)
        base_mode = int(p[0])
        if not base_mode & FLAG_CUSTOM_MODE_ENABLED:
            return self._reject(t_s, MAV_RESULT_UNSUPPORTED, "Only custom modes are supported")
        main = int(p[1])
        sub = int(p[2]) if math.isfinite(p[2]) else 0
        if main == PX4_MAIN_AUTO and sub == 0:
            sub = PX4_SUB_LOITER
        mode = _PX4_SELECTABLE.get(px4_custom_mode(main, sub if main == PX4_MAIN_AUTO else 0))
        if mode is None:
            if main in (
                PX4_MAIN_MANUAL,
                PX4_MAIN_ALTCTL,
                PX4_MAIN_POSCTL,
                PX4_MAIN_ACRO,
                PX4_MAIN_STABILIZED,
            ):
                text = "Switching to mode denied: no manual control input (no RC)"
            elif main == PX4_MAIN_AUTO and sub == PX4_SUB_MISSION:
                text = "Switching to mode denied: no valid mission"
            else:
                text = "Switching to mode denied: unknown mode"
            self.emit(t_s, text, SEV_CRITICAL)
            return CommandResult(MAV_RESULT_TEMPORARILY_REJECTED, text, SEV_CRITICAL)
        res = self._select(t_s, mode)
        # v1.17 ACKs DO_SET_MODE twice, both ACCEPTED (observed on the wire).
        return CommandResult(res.result, res.text, res.severity, duplicate_ack=True)

    def _select(self, t_s: float, mode: Px4Mode, takeoff_alt: float = math.nan) -> CommandResult:
        est = self._last_est
        if mode == Px4Mode.TAKEOFF:
            alt = self.params["MIS_TAKEOFF_ALT"]
            if math.isfinite(takeoff_alt) and est is not None:
                # NAV_TAKEOFF param7 is AMSL; our home sits at the SITL origin altitude.
                rel = takeoff_alt - _HOME_ALT_M
                if 0.5 < rel < 200.0:
                    alt = rel
            self._takeoff_alt = alt
        if mode == Px4Mode.RTL:
            self._rtl_phase = "climb"
        # Selecting any mode clears a failsafe (v1.17 clears on mode change or disarm).
        self.failsafe = None
        self._loss_since = None
        if mode != self.user_mode:
            self.emit(t_s, f"Switched to {mode.name}", SEV_INFO)
        self.user_mode = mode
        self.nav_mode = mode
        self._mode_t = t_s
        self._capture_hold(est)
        if self.flight.in_air and mode == Px4Mode.LAND:
            self.flight.landing = True
        # v1.17 accepts OFFBOARD as an intention even with no setpoints flowing (arming is
        # what gets refused).
        return CommandResult(MAV_RESULT_ACCEPTED)

    # -- setpoints ---------------------------------------------------------------------------------
    def _proof_of_life(self, t_s: float) -> None:
        if t_s - self.last_sp_t > self.params["COM_OF_LOSS_T"]:
            self._stream_start_t = t_s
        self.last_sp_t = t_s

    def set_attitude_target(
        self,
        t_s: float,
        type_mask: int,
        q: tuple[float, float, float, float],
        body_rates: tuple[float, float, float],
        thrust: float,
        thrust_body: tuple[float, float, float] | None = None,
    ) -> tuple[SetpointVerdict, str]:
        attitude = not type_mask & ATT_ATTITUDE_IGNORE
        rates_given = not (type_mask & ATT_ROLL_RATE_IGNORE) and not (
            type_mask & ATT_PITCH_RATE_IGNORE
        )
        use_thrust_body = bool(type_mask & ATT_THRUST_BODY_SET)
        throttle_ignore = bool(type_mask & ATT_THROTTLE_IGNORE)
        if not attitude and not rates_given:
            # mavlink_receiver publishes nothing: not a setpoint, not proof of life.
            return SetpointVerdict.IGNORED, "neither attitude nor roll+pitch rates given"
        sp = _Setpoint(kind="attitude" if attitude else "rates", raw_type_mask=type_mask)
        sp.raw_q = tuple(q)  # type: ignore[assignment]
        sp.raw_rates = tuple(body_rates)  # type: ignore[assignment]
        sp.raw_thrust = thrust
        if attitude:
            if not self._finite(*q):
                return SetpointVerdict.INVALID, "non-finite quaternion"
            qa = np.array(q, float)
            n = float(np.linalg.norm(qa))
            if not 0.5 < n < 1.5:
                return SetpointVerdict.INVALID, f"quaternion norm {n:.3g} is not ~1"
            sp.q_d = qa / n
            if not type_mask & ATT_YAW_RATE_IGNORE:
                if not self._finite(body_rates[2]) or abs(body_rates[2]) > _MAX_RATE_SP_RAD_S:
                    return SetpointVerdict.INVALID, "yaw rate out of range"
                sp.yaw_ff = float(body_rates[2])
            if use_thrust_body:
                if thrust_body is None:
                    tb = (0.0, 0.0, 0.0)  # bit 32 with a truncated extension: zeros
                else:
                    tb = tuple(thrust_body)
                if not self._finite(*tb) or max(abs(v) for v in tb) > 1.0:
                    return SetpointVerdict.INVALID, "thrust_body out of [-1, 1]"
                # Multicopter: only the body-z component produces collective thrust.
                sp.thrust_n = self.thrust_map.to_newton(max(0.0, -tb[2]))
            elif not throttle_ignore:
                if not self._finite(thrust) or not 0.0 <= thrust <= 1.0:
                    return SetpointVerdict.INVALID, f"thrust {thrust!r} out of [0, 1]"
                sp.thrust_n = self.thrust_map.to_newton(thrust)
            else:
                sp.thrust_n = 0.0  # mask 64 without 32 leaves thrust_body zero
        else:
            rates = []
            for bit, v in zip(
                (ATT_ROLL_RATE_IGNORE, ATT_PITCH_RATE_IGNORE, ATT_YAW_RATE_IGNORE),
                body_rates,
                strict=True,
            ):
                if type_mask & bit:
                    rates.append(math.nan)
                    continue
                if not self._finite(v) or abs(v) > _MAX_RATE_SP_RAD_S:
                    return SetpointVerdict.INVALID, "body rate out of range"
                rates.append(float(v))
            sp.rates = np.array(rates)
            if not throttle_ignore:
                if not self._finite(thrust) or not 0.0 <= thrust <= 1.0:
                    return SetpointVerdict.INVALID, f"thrust {thrust!r} out of [0, 1]"
                sp.thrust_n = self.thrust_map.to_newton(thrust)
            else:
                sp.thrust_n = 0.0
        self.setpoint = sp
        self._proof_of_life(t_s)
        return SetpointVerdict.ACCEPTED, ""

    def set_position_target_local_ned(
        self,
        t_s: float,
        type_mask: int,
        frame: int,
        pos: tuple[float, float, float],
        vel: tuple[float, float, float],
        acc: tuple[float, float, float],
        yaw: float,
        yaw_rate: float,
    ) -> tuple[SetpointVerdict, str]:
        return _position_target(self, t_s, type_mask, frame, pos, vel, acc, yaw, yaw_rate)

    # -- supervision -------------------------------------------------------------------------------
    def _on_disarmed(self, t_s: float) -> None:
        # Failsafes clear on disarm; the heartbeat returns to the user's intended mode.
        self.failsafe = None
        self._loss_since = None
        self.nav_mode = self.user_mode

    def _supervise(self, t_s: float, est: Estimate) -> None:
        f = self.flight
        p = self.params
        if not f.armed:
            return
        # Auto-disarm: never took off (COM_DISARM_PRFLT) or landed after a flight.
        if not f.has_taken_off and p["COM_DISARM_PRFLT"] > 0:
            if t_s - f.t_armed > p["COM_DISARM_PRFLT"]:
                self._disarm(t_s, "Disarmed by auto preflight disarming")
                return
        if f.has_taken_off and not f.in_air and f.t_landed is not None:
            if p["COM_DISARM_LAND"] >= 0 and t_s - f.t_landed > p["COM_DISARM_LAND"]:
                self._disarm(t_s, "Disarmed by landing")
                return
        # Offboard loss.
        if self.user_mode == Px4Mode.OFFBOARD and self.failsafe is None:
            if self.offboard_available(t_s) or (
                self.setpoint is not None and (t_s - self.last_sp_t <= p["COM_OF_LOSS_T"])
            ):
                self._loss_since = None
            else:
                if self._loss_since is None:
                    lost_at = self.last_sp_t + p["COM_OF_LOSS_T"]
                    self._loss_since = max(lost_at, f.t_armed, self._mode_t)
                    self.emit(
                        t_s,
                        "Failsafe activated: no offboard signal, holding",
                        SEV_CRITICAL,
                        event="commander_failsafe_enter_generic_hold",
                        log_levels=LOG_WARNING << 4 | LOG_CRITICAL,
                        statustext=False,
                    )
                    self._capture_hold(est)
                if t_s - self._loss_since >= _PX4_FAILSAFE_ACTION_DELAY_S:
                    self._failsafe_action(t_s, est)

    def _failsafe_event(self, t_s: float, action: str) -> None:
        # PX4's failsafe framework reports with events only, no STATUSTEXT.
        self.emit(
            t_s,
            f"Failsafe activated: {action}",
            SEV_CRITICAL,
            event="commander_failsafe_enter_generic",
            log_levels=LOG_CRITICAL << 4 | LOG_CRITICAL,
            statustext=False,
        )

    def _failsafe_action(self, t_s: float, est: Estimate) -> None:
        act = int(self.params["COM_OBL_RC_ACT"])
        self._capture_hold(est)
        if act in (0, 1, 2, 3):
            # Position / Altitude / Stabilized need RC; without it PX4 returns (observed RTL).
            self.nav_mode = Px4Mode.RTL
            self._rtl_phase = "climb"
            self.failsafe = "offboard_loss_rtl"
            self._failsafe_event(t_s, "Return")
        elif act == 4:
            self.nav_mode = Px4Mode.LAND
            self.flight.landing = self.flight.in_air
            self.failsafe = "offboard_loss_land"
            self._failsafe_event(t_s, "Land")
        elif act == 5:
            self.nav_mode = Px4Mode.HOLD
            self.failsafe = "offboard_loss_hold"
            self._failsafe_event(t_s, "Hold")
        elif act == 6:
            self.failsafe = "terminate"
            self._failsafe_event(t_s, "Flight termination")
            self._disarm(t_s, "Flight termination")
        else:
            self.failsafe = "disarm"
            self._disarm(t_s, "Failsafe activated: Disarm")

    # -- demands -----------------------------------------------------------------------------------
    def _demand(self, t_s: float, est: Estimate) -> _Demand:
        f = self.flight
        p = self.params
        up, dn = p["MPC_Z_VEL_MAX_UP"], p["MPC_Z_VEL_MAX_DN"]
        mode = self.nav_mode
        if mode == Px4Mode.OFFBOARD:
            if self._loss_since is not None or self.setpoint is None:
                if not f.in_air:
                    return _Demand("idle")
                return _Demand("position", pos=f.hold_pos, yaw=f.hold_yaw, vmax_up=up, vmax_dn=dn)
            return _setpoint_demand(self.setpoint, up, dn)
        if mode == Px4Mode.HOLD:
            if not f.in_air:
                return _Demand("idle")
            return _Demand("position", pos=f.hold_pos, yaw=f.hold_yaw, vmax_up=up, vmax_dn=dn)
        if mode == Px4Mode.TAKEOFF:
            alt = getattr(self, "_takeoff_alt", p["MIS_TAKEOFF_ALT"])
            target = np.array([f.hold_pos[0], f.hold_pos[1], self.home_ned[2] - alt])
            if f.in_air and abs(est.pos_ned[2] - target[2]) < 0.2:
                self.user_mode = self.nav_mode = Px4Mode.HOLD
                f.hold_pos = target
                self.emit(t_s, "Takeoff complete: Hold", SEV_INFO)
            return _Demand("position", pos=target, yaw=f.hold_yaw, vmax_up=min(up, 1.5), vmax_dn=dn)
        if mode == Px4Mode.LAND:
            return self._land_demand(est, p["MPC_LAND_SPEED"])
        if mode == Px4Mode.RTL:
            return self._rtl_demand(t_s, est)
        return _Demand("idle")

    def _land_demand(self, est: Estimate, speed: float) -> _Demand:
        f = self.flight
        if not f.in_air:
            return _Demand("idle")
        f.landing = True
        # Descend at the land speed, slower near the ground.
        alt = -est.pos_ned[2]
        v = speed if alt > 2.0 else max(0.3, speed * 0.6)
        return _Demand(
            "position",
            pos=np.array([f.hold_pos[0], f.hold_pos[1], est.pos_ned[2]]),
            vel=np.array([0.0, 0.0, v]),
            yaw=f.hold_yaw,
            vmax_up=1.0,
            vmax_dn=v,
        )

    def _rtl_demand(self, t_s: float, est: Estimate) -> _Demand:
        f = self.flight
        p = self.params
        if not f.in_air:
            return _Demand("idle")
        home = self.home_ned
        dist = math.hypot(est.pos_ned[0] - home[0], est.pos_ned[1] - home[1])
        if self._rtl_phase == "climb" and dist < p["RTL_MIN_DIST"]:
            # Close to home: PX4's return cone lets it land in place instead of climbing.
            self._rtl_phase = "land"
            f.hold_pos = est.pos_ned.copy()
        if self._rtl_phase == "climb":
            alt = max(-est.pos_ned[2], p["RTL_RETURN_ALT"])
            target = np.array([est.pos_ned[0], est.pos_ned[1], home[2] - alt])
            if abs(est.pos_ned[2] - target[2]) < 0.5:
                self._rtl_phase = "return"
            return _Demand("position", pos=target, yaw=f.hold_yaw)
        if self._rtl_phase == "return":
            target = np.array([home[0], home[1], est.pos_ned[2]])
            if dist < 1.0:
                self._rtl_phase = "land"
                f.hold_pos = target
            return _Demand("position", pos=target, yaw=f.hold_yaw)
        return self._land_demand(est, p["MPC_LAND_SPEED"])


def _setpoint_demand(sp: _Setpoint, up: float, dn: float) -> _Demand:
    if sp.kind == "attitude":
        return _Demand(
            "attitude", q_d=sp.q_d, yaw_ff=sp.yaw_ff, thrust_n=sp.thrust_n, rates=sp.rates
        )
    if sp.kind == "climb_attitude":
        return _Demand(
            "attitude",
            q_d=sp.q_d,
            rates=sp.rates,
            climb_rate=sp.climb_rate,
            vmax_up=up,
            vmax_dn=dn,
        )
    if sp.kind == "rates":
        return _Demand("rates", rates=sp.rates, thrust_n=sp.thrust_n)
    return _Demand(
        "position",
        pos=sp.pos_ned,
        vel=sp.vel_ned,
        acc=sp.acc_ned,
        yaw=sp.yaw,
        yaw_rate=sp.yaw_rate or 0.0,
        vmax_up=up,
        vmax_dn=dn,
    )


def _position_target(
    ap: Autopilot,
    t_s: float,
    type_mask: int,
    frame: int,
    pos: tuple[float, float, float],
    vel: tuple[float, float, float],
    acc: tuple[float, float, float],
    yaw: float,
    yaw_rate: float,
) -> tuple[SetpointVerdict, str]:
    """SET_POSITION_TARGET_LOCAL_NED (both personalities): position and/or velocity."""
    if frame != MAV_FRAME_LOCAL_NED:
        return SetpointVerdict.INVALID, f"frame {frame} not supported (only LOCAL_NED)"
    use_pos = (type_mask & POS_IGNORE) == 0
    use_vel = (type_mask & VEL_IGNORE) == 0
    use_acc = (type_mask & ACC_IGNORE) == 0 and not type_mask & POS_FORCE_SET
    if not (use_pos or use_vel):
        return SetpointVerdict.INVALID, "position and velocity both ignored (unsupported)"
    sp = _Setpoint(kind="position" if use_pos else "velocity", raw_type_mask=type_mask)
    if use_pos:
        if not ap._finite(*pos) or max(abs(v) for v in pos) > 1.0e4:
            return SetpointVerdict.INVALID, "position out of range"
        sp.pos_ned = np.array(pos, float)
    if use_vel:
        if not ap._finite(*vel) or max(abs(v) for v in vel) > 50.0:
            return SetpointVerdict.INVALID, "velocity out of range"
        sp.vel_ned = np.array(vel, float)
    if use_acc:
        if not ap._finite(*acc) or max(abs(v) for v in acc) > 50.0:
            return SetpointVerdict.INVALID, "acceleration out of range"
        sp.acc_ned = np.array(acc, float)
    if not type_mask & POS_YAW_IGNORE:
        if not ap._finite(yaw):
            return SetpointVerdict.INVALID, "yaw not finite"
        sp.yaw = float(yaw)
    if not type_mask & POS_YAW_RATE_IGNORE:
        if not ap._finite(yaw_rate) or abs(yaw_rate) > _MAX_RATE_SP_RAD_S:
            return SetpointVerdict.INVALID, "yaw rate out of range"
        sp.yaw_rate = float(yaw_rate)
    if isinstance(ap, ArduCopterAutopilot) and not ap.in_guided():
        return SetpointVerdict.IGNORED, "not in GUIDED"
    ap.setpoint = sp
    if isinstance(ap, Px4Autopilot):
        ap._proof_of_life(t_s)
    else:
        ap.last_sp_t = t_s
    return SetpointVerdict.ACCEPTED, ""


# ==================================================================================================
# ArduCopter
# ==================================================================================================

_HOME_ALT_M = 488.0  # AMSL of the SITL home (PX4's default Zurich location)
_COPTER_ARMABLE = {CopterMode.GUIDED, CopterMode.GUIDED_NOGPS, CopterMode.LOITER}
# Modes whose requires_GPS() is true (ArduCopter mode.h): Copter::set_mode refuses them
# until position_ok() (EKF origin set, absolute position valid). GUIDED_NOGPS, LAND,
# STABILIZE and ALT_HOLD do not need it.
_COPTER_NEEDS_POSITION = {CopterMode.GUIDED, CopterMode.LOITER, CopterMode.BRAKE, CopterMode.RTL}


class ArduCopterAutopilot(Autopilot):
    """ArduCopter 4.7 personality (GUIDED / GUIDED_NOGPS offboard)."""

    personality = "ardupilot"
    autopilot_type = MAV_AUTOPILOT_ARDUPILOTMEGA
    force_magic = ARDUPILOT_FORCE_ARM_MAGIC

    def __init__(self, vehicle: VehicleParams, mixer: Mixer, **kw: object) -> None:
        self.mode = CopterMode.STABILIZE
        self._guided_timed_out = False
        self._takeoff_target: float | None = None
        self._aligned_announced = False
        super().__init__(vehicle, mixer, **kw)  # type: ignore[arg-type]

    def _ahrs_ready_t(self) -> float:
        return min(self.boot_time_s, 2.0)

    def position_ok(self, t_s: float) -> bool:
        """EKF origin set and absolute position valid (ArduCopter's position_ok())."""
        return self.booted(t_s)

    def local_position_valid(self, t_s: float) -> bool:
        # GCS_MAVLINK::send_local_position sends nothing without the EKF origin.
        return self.position_ok(t_s)

    def _ready_texts(self) -> tuple[str, ...]:
        # What ArduCopter 4.x SITL says once GPS and the EKF origin are in (no PX4-style
        # "Ready for takeoff"; "pre-arm good" is MAVProxy's own text, not the autopilot's).
        return ("EKF3 IMU0 origin set", "EKF3 IMU0 is using GPS")

    def update(self, t_s: float, dt_s: float, est: Estimate) -> np.ndarray:
        if not self._aligned_announced and t_s >= self._ahrs_ready_t():
            self._aligned_announced = True
            self.emit(t_s, "EKF3 IMU0 tilt alignment complete", SEV_INFO)
        return super().update(t_s, dt_s, est)

    def _make_params(self) -> ParamStore:
        hover = self.vehicle.weight_n / self.vehicle.max_thrust_n
        return ParamStore(_ardupilot_params(self.vehicle, hover), encoding="c_cast")

    def reset(self, t_s: float, est: Estimate) -> None:
        super().reset(t_s, est)
        self.mode = CopterMode.STABILIZE
        self._guided_timed_out = False
        self._takeoff_target = None

    def _apply_params(self) -> None:
        p = self.params
        self.thrust_map = ThrustMap(self.vehicle.max_thrust_n, max(0.0, p["MOT_THST_EXPO"]))
        self.att_ctrl.gain = np.array([p["ATC_ANG_RLL_P"], p["ATC_ANG_PIT_P"], p["ATC_ANG_YAW_P"]])
        self.att_ctrl.yaw_weight = 1.0
        rc = self.rate_ctrl
        if isinstance(rc, RateControl):
            rc.p = np.array([p["ATC_RAT_RLL_P"], p["ATC_RAT_PIT_P"], p["ATC_RAT_YAW_P"]])
            rc.i = np.array([p["ATC_RAT_RLL_I"], p["ATC_RAT_PIT_I"], p["ATC_RAT_YAW_I"]])
            rc.d = np.array([p["ATC_RAT_RLL_D"], p["ATC_RAT_PIT_D"], p["ATC_RAT_YAW_D"]])
            rc.int_lim = np.array(
                [p["ATC_RAT_RLL_IMAX"], p["ATC_RAT_PIT_IMAX"], p["ATC_RAT_YAW_IMAX"]]
            )

    def _tilt_max(self) -> float:
        return math.radians(self.params["ANGLE_MAX"] / 100.0)

    def in_guided(self) -> bool:
        return self.mode in (CopterMode.GUIDED, CopterMode.GUIDED_NOGPS)

    def heartbeat(self, t_s: float) -> tuple[int, int, int, int, int]:
        base = FLAG_CUSTOM_MODE_ENABLED | FLAG_STABILIZE_ENABLED
        if self.in_guided():
            base |= FLAG_GUIDED_ENABLED
        if self.flight.armed:
            base |= FLAG_SAFETY_ARMED
            status = MAV_STATE_ACTIVE
        else:
            status = MAV_STATE_STANDBY if t_s >= 1.0 else MAV_STATE_BOOT
        return MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA, base, self.mode.value, status

    def arming_check(self, t_s: float) -> str | None:
        if self.mode not in _COPTER_ARMABLE:
            if self.mode == CopterMode.STABILIZE:
                return "Arm: Throttle not calibrated / no RC in STABILIZE"
            return "Arm: Mode not armable"
        if not self.position_ok(t_s) and self.mode != CopterMode.GUIDED_NOGPS:
            return "PreArm: Need Position Estimate"
        if t_s < self._ahrs_ready_t():
            return "PreArm: AHRS not healthy"
        return None

    def command(self, t_s: float, command: int, p: tuple[float, ...]) -> CommandResult | None:
        est = self._last_est
        if command == CMD_COMPONENT_ARM_DISARM:
            if not self._finite(p[0]) or p[0] not in (0.0, 1.0):
                return CommandResult(MAV_RESULT_DENIED, invalid=True)
            magic = int(p[1]) if math.isfinite(p[1]) else 0
            if p[0] == 0.0:
                if self.flight.in_air and magic != PX4_FORCE_MAGIC:
                    return self._reject(t_s, MAV_RESULT_FAILED, "Disarm: vehicle in air")
                self._disarm(t_s, "Disarming motors")
                return CommandResult(MAV_RESULT_ACCEPTED)
            if self.flight.armed:
                return CommandResult(MAV_RESULT_ACCEPTED)
            why = None if magic == ARDUPILOT_FORCE_ARM_MAGIC else self.arming_check(t_s)
            if why is not None:
                self.emit(t_s, why, SEV_CRITICAL)
                return CommandResult(MAV_RESULT_FAILED, why, SEV_CRITICAL)
            self._arm(t_s, est, "Arming motors")
            return CommandResult(MAV_RESULT_ACCEPTED)
        if command == CMD_DO_SET_MODE:
            if not self._finite(p[0], p[1]) or not (0 <= p[0] <= 255 and 0 <= p[1] <= 255):
                return CommandResult(MAV_RESULT_DENIED, invalid=True)
            if not int(p[0]) & FLAG_CUSTOM_MODE_ENABLED:
                return CommandResult(MAV_RESULT_DENIED)
            try:
                mode = CopterMode(int(p[1]))
            except ValueError:
                return self._reject(t_s, MAV_RESULT_UNSUPPORTED, "Mode change failed: unsupported")
            return self._set_mode(t_s, mode)
        if command == CMD_NAV_TAKEOFF:
            if not self.in_guided() or not self.flight.armed or self.flight.in_air:
                return self._reject(
                    t_s, MAV_RESULT_FAILED, "Takeoff: not armed in GUIDED on ground"
                )
            alt = p[6] if math.isfinite(p[6]) and 0.5 <= p[6] <= 1000.0 else 2.5
            self._takeoff_target = alt
            self.setpoint = None
            return CommandResult(MAV_RESULT_ACCEPTED)
        if command == CMD_NAV_LAND:
            return self._set_mode(t_s, CopterMode.LAND)
        if command == CMD_NAV_RETURN_TO_LAUNCH:
            return self._set_mode(t_s, CopterMode.RTL)
        return None

    def _set_mode(self, t_s: float, mode: CopterMode) -> CommandResult:
        if mode == CopterMode.STABILIZE and self.flight.armed:
            return self._reject(t_s, MAV_RESULT_FAILED, "Mode change failed: no RC for STABILIZE")
        if mode in _COPTER_NEEDS_POSITION and not self.position_ok(t_s):
            # Copter::mode_change_failed: a WARNING STATUSTEXT; the ACK is FAILED.
            text = f"Mode change to {mode.name} failed: requires position"
            self.emit(t_s, text, SEV_WARNING)
            return CommandResult(MAV_RESULT_FAILED, text, SEV_WARNING)
        if mode != self.mode:
            self.emit(t_s, f"Mode {mode.name}", SEV_INFO)
        self.mode = mode
        self._capture_hold(self._last_est)
        self.setpoint = None
        self._guided_timed_out = False
        self._takeoff_target = None
        if mode == CopterMode.LAND and self.flight.in_air:
            self.flight.landing = True
        return CommandResult(MAV_RESULT_ACCEPTED)

    def set_attitude_target(
        self,
        t_s: float,
        type_mask: int,
        q: tuple[float, float, float, float],
        body_rates: tuple[float, float, float],
        thrust: float,
        thrust_body: tuple[float, float, float] | None = None,
    ) -> tuple[SetpointVerdict, str]:
        # Field validity first: a NaN packet is dropped and counted in any mode.
        if not self._finite(*q, *body_rates) or not self._finite(thrust):
            return SetpointVerdict.INVALID, "non-finite field"
        if not self.in_guided():
            return SetpointVerdict.IGNORED, "SET_ATTITUDE_TARGET outside GUIDED is ignored"
        if type_mask & ATT_THROTTLE_IGNORE:
            return SetpointVerdict.IGNORED, "throttle ignored: rejected by ArduCopter"
        sp = _Setpoint(kind="climb_attitude", raw_type_mask=type_mask)
        sp.raw_q, sp.raw_rates, sp.raw_thrust = tuple(q), tuple(body_rates), thrust  # type: ignore[assignment]
        if type_mask & ATT_ATTITUDE_IGNORE:
            sp.q_d = None
        else:
            qa = np.array(q, float)
            if abs(float(qa @ qa) - 1.0) >= 1e-3:
                return SetpointVerdict.INVALID, "quaternion not unit length"
            sp.q_d = qa
        ign = type_mask & (ATT_ROLL_RATE_IGNORE | ATT_PITCH_RATE_IGNORE | ATT_YAW_RATE_IGNORE)
        if ign == 0:
            if max(abs(v) for v in body_rates) > _MAX_RATE_SP_RAD_S:
                return SetpointVerdict.INVALID, "body rate out of range"
            sp.rates = np.array(body_rates, float)
        elif ign != 7:
            return SetpointVerdict.INVALID, "partial rate mask rejected by ArduCopter"
        if sp.q_d is None and sp.rates is None:
            return SetpointVerdict.INVALID, "neither attitude nor rates given"
        if self.params["GUID_OPTIONS"] and int(self.params["GUID_OPTIONS"]) & 8:
            if not -1.0 <= thrust <= 1.0:
                return SetpointVerdict.INVALID, f"thrust {thrust!r} out of [-1, 1]"
            sp.kind = "attitude" if sp.q_d is not None else "rates"
            sp.thrust_n = self.thrust_map.to_newton(max(0.0, thrust))
        else:
            if not -1.0 <= thrust <= 1.0:
                return SetpointVerdict.INVALID, f"thrust {thrust!r} out of range"
            th = min(max(thrust, 0.0), 1.0)
            up = self.params["WPNAV_SPEED_UP"] / 100.0
            dn = self.params["WPNAV_SPEED_DN"] / 100.0
            sp.climb_rate = (th - 0.5) * 2.0 * (up if th > 0.5 else dn)
            if sp.q_d is None:
                # Rates with a climb rate: integrate the rates into an attitude target.
                est = self._last_est
                sp.q_d = est.q_ned_frd.copy() if est is not None else np.array([1.0, 0, 0, 0])
                sp.kind = "climb_rates"
        self.setpoint = sp
        self.last_sp_t = t_s
        self._guided_timed_out = False
        self._takeoff_target = None
        return SetpointVerdict.ACCEPTED, ""

    def set_position_target_local_ned(
        self,
        t_s: float,
        type_mask: int,
        frame: int,
        pos: tuple[float, float, float],
        vel: tuple[float, float, float],
        acc: tuple[float, float, float],
        yaw: float,
        yaw_rate: float,
    ) -> tuple[SetpointVerdict, str]:
        verdict = _position_target(self, t_s, type_mask, frame, pos, vel, acc, yaw, yaw_rate)
        if verdict[0] == SetpointVerdict.ACCEPTED:
            self._takeoff_target = None
        return verdict

    def _supervise(self, t_s: float, est: Estimate) -> None:
        f = self.flight
        if not f.armed:
            return
        delay = self.params["DISARM_DELAY"]
        if delay > 0 and not f.in_air and self._idle_since is not None:
            # Auto-disarm after DISARM_DELAY on the ground at idle throttle.
            if t_s - self._idle_since > delay:
                self._disarm(t_s, "Disarming motors (auto disarm)")
                return
        if f.has_taken_off and not f.in_air and f.t_landed is not None:
            if self.mode in (CopterMode.LAND, CopterMode.RTL) and t_s - f.t_landed > 1.0:
                self._disarm(t_s, "Land complete: disarming")
                return
        sp = self.setpoint
        if (
            self.in_guided()
            and sp is not None
            and sp.kind in ("climb_attitude", "climb_rates", "attitude", "rates")
            and not self._guided_timed_out
            and t_s - self.last_sp_t > self.params["GUID_TIMEOUT"]
        ):
            # GUID_TIMEOUT: level out and hold altitude, stay in GUIDED (no mode failsafe).
            self._guided_timed_out = True
            self.emit(t_s, "Guided: attitude target timed out, levelling", SEV_WARNING)

    def _demand(self, t_s: float, est: Estimate) -> _Demand:
        f = self.flight
        p = self.params
        up, dn = p["WPNAV_SPEED_UP"] / 100.0, p["WPNAV_SPEED_DN"] / 100.0
        if self.mode == CopterMode.LAND or self.mode == CopterMode.RTL:
            if self.mode == CopterMode.RTL:
                home = self.home_ned
                if math.hypot(*(est.pos_ned[:2] - home[:2])) > 2.0:
                    alt = max(-est.pos_ned[2], p["RTL_ALT"] / 100.0)
                    return _Demand(
                        "position", pos=np.array([home[0], home[1], home[2] - alt]), yaw=f.hold_yaw
                    )
            if not f.in_air:
                return _Demand("idle")
            f.landing = True
            v = p["LAND_SPEED"] / 100.0
            return _Demand(
                "position",
                pos=np.array([f.hold_pos[0], f.hold_pos[1], est.pos_ned[2]]),
                vel=np.array([0.0, 0.0, v]),
                yaw=f.hold_yaw,
                vmax_dn=v,
            )
        if self.mode in (CopterMode.LOITER, CopterMode.BRAKE) or (
            self.in_guided() and self.setpoint is None
        ):
            if self._takeoff_target is not None:
                target = np.array(
                    [f.hold_pos[0], f.hold_pos[1], self.home_ned[2] - self._takeoff_target]
                )
                return _Demand("position", pos=target, yaw=f.hold_yaw, vmax_up=up, vmax_dn=dn)
            if not f.in_air:
                return _Demand("idle")
            return _Demand("position", pos=f.hold_pos, yaw=f.hold_yaw, vmax_up=up, vmax_dn=dn)
        if self.in_guided() and self.setpoint is not None:
            sp = self.setpoint
            if self._guided_timed_out:
                level = _quat_from_euler(0.0, 0.0, _yaw(est.q_ned_frd))
                return _Demand("attitude", q_d=level, climb_rate=0.0, vmax_up=up, vmax_dn=dn)
            if sp.kind == "climb_rates":
                # Integrate the body rates into the attitude target (ArduPilot's rate input).
                assert sp.q_d is not None and sp.rates is not None
                dt = self._dt
                dq = np.array([1.0, *(0.5 * sp.rates * dt)])
                sp.q_d = _qmul(sp.q_d, dq)
                sp.q_d /= np.linalg.norm(sp.q_d)
                return _Demand(
                    "attitude",
                    q_d=sp.q_d,
                    rates=sp.rates,
                    climb_rate=sp.climb_rate,
                    vmax_up=up,
                    vmax_dn=dn,
                )
            if sp.kind == "climb_attitude":
                if sp.climb_rate is not None and sp.climb_rate <= 0.0 and not f.in_air:
                    return _Demand("idle")
                return _setpoint_demand(sp, up, dn)
            return _setpoint_demand(sp, up, dn)
        return _Demand("idle")


def make_autopilot(
    personality: str,
    vehicle: VehicleParams,
    mixer: Mixer,
    *,
    boot_time_s: float | None = None,
    rate_controller: str | RateController = "pid",
) -> Autopilot:
    """Build the autopilot for ``personality`` ("px4" | "ardupilot").

    ``rate_controller``: "pid" (PX4 / ArduPilot style) or an object with `RateController`'s
    methods (the paper's rate MPC lives in hmmpc_offboard, which this package never imports;
    inject it from outside).
    """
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
    if personality == "px4":
        return Px4Autopilot(
            vehicle,
            mixer,
            boot_time_s=4.5 if boot_time_s is None else boot_time_s,
            rate_controller=rc,
        )
    if personality == "ardupilot":
        return ArduCopterAutopilot(
            vehicle,
            mixer,
            boot_time_s=10.0 if boot_time_s is None else boot_time_s,
            rate_controller=rc,
        )
    raise ConfigError(f"personality = {personality!r}: allowed 'px4' or 'ardupilot'")
