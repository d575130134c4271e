"""Pure decoding: a received MAVLink message -> a typed value the runtime uses.

Owns the message -> value map: telemetry -> `TelemetrySample` (NED/FRD, ``[w, x, y, z]``,
SI, autopilot time in s since its boot), HEARTBEAT -> `Heartbeat`, COMMAND_ACK -> `Ack`,
PARAM_VALUE -> `ParamValue`, EXTENDED_SYS_STATE -> `LandedState`, STATUSTEXT -> `StatusText`,
HOME_POSITION -> `HomePosition`, and HIL_STATE_QUATERNION (a SITL's ground truth, PX4's
GROUND_TRUTH stream) -> `GroundTruth`. The truth is deliberately a different type from
`TelemetrySample`: nothing that feeds the estimator or the controller accepts it.
Works on any object with pymavlink's message interface (``get_type()``, fields as
attributes, ``get_srcSystem()``); no I/O.

Units on the wire: ``time_boot_ms`` (ms), ``time_usec`` (us), SCALED_IMU and
HIL_STATE_QUATERNION accelerations in milli-g, HIL_STATE_QUATERNION / HOME_POSITION
latitude / longitude in degE7, altitude in mm, velocity in cm/s; everything else already SI.
ODOMETRY's velocity is in ``child_frame_id`` (PX4 sends BODY_FRD): rotated to NED here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmmpc_offboard.estimation import TelemetrySample
from hmmpc_offboard.frames import quat_from_euler, rot_from_quat

__all__ = [
    "Ack",
    "GroundTruth",
    "Health",
    "Heartbeat",
    "HomePosition",
    "LandedState",
    "ParamValue",
    "StatusText",
    "decode",
]

MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_BODY_FRD = 12
MAV_FRAME_LOCAL_FRD = 20
SAFETY_ARMED = 128
_G = 9.80665

# MAV_LANDED_STATE
LANDED_UNDEFINED, ON_GROUND, IN_AIR, TAKEOFF, LANDING = 0, 1, 2, 3, 4


@dataclass(frozen=True, slots=True)
class Heartbeat:
    sysid: int
    compid: int
    type: int
    autopilot: int
    base_mode: int
    custom_mode: int
    system_status: int

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & SAFETY_ARMED)


@dataclass(frozen=True, slots=True)
class Ack:
    command: int
    result: int
    target_system: int
    target_component: int


@dataclass(frozen=True, slots=True)
class ParamValue:
    name: str
    value: float
    param_type: int
    index: int
    count: int


@dataclass(frozen=True, slots=True)
class LandedState:
    t_s: float | None
    landed_state: int


@dataclass(frozen=True, slots=True)
class Health:
    """SYS_STATUS health bits. ``prearm_ok`` is None when the autopilot does not report the
    PREARM_CHECK bit (then nothing is known before trying to arm)."""

    prearm_ok: bool | None
    sensors_ok: bool


@dataclass(frozen=True, slots=True)
class StatusText:
    severity: int
    text: str


@dataclass(frozen=True, slots=True)
class HomePosition:
    """HOME_POSITION: the home both as geodetic (deg, deg, m AMSL) and in the autopilot's
    local NED frame, which ties the two frames together (see `GroundTruth.local_ned`)."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    pos_ned: np.ndarray


_R_EARTH_M = 6378137.0


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """A SITL's true state (HIL_STATE_QUATERNION): for logging and evaluation only.

    Position is geodetic (``lat_deg``, ``lon_deg``, ``alt_m`` AMSL); `local_ned` maps it
    into the autopilot's local frame through a `HomePosition`. ``accel_ned_m_s2`` as the
    sender defines it (the bundled SITL: kinematic NED acceleration, as PX4's stream takes it
    from its local position)."""

    t_s: float
    lat_deg: float
    lon_deg: float
    alt_m: float
    vel_ned: np.ndarray
    q_ned_frd: np.ndarray
    omega_frd: np.ndarray
    accel_ned_m_s2: np.ndarray
    true_airspeed_m_s: float

    def local_ned(self, home: HomePosition) -> np.ndarray:
        """Position in the local NED frame of ``home`` (flat earth around the home: the
        error is < 1 mm within 1 km)."""
        n = math.radians(self.lat_deg - home.lat_deg) * _R_EARTH_M
        e = math.radians(self.lon_deg - home.lon_deg) * _R_EARTH_M
        e *= math.cos(math.radians(home.lat_deg))
        d = -(self.alt_m - home.alt_m)
        return np.asarray(home.pos_ned, float) + np.array([n, e, d])


Decoded = (
    TelemetrySample
    | Heartbeat
    | Ack
    | ParamValue
    | LandedState
    | StatusText
    | Health
    | HomePosition
    | GroundTruth
)
PREARM_CHECK = 268435456
GYRO_ACCEL = 1 | 2


def _q(msg: Any) -> np.ndarray:
    return np.array([msg.q1, msg.q2, msg.q3, msg.q4], float)


def decode(msg: Any) -> Decoded | None:
    """Decode one message; None for types the runtime does not use."""
    kind = msg.get_type()
    fn = _DECODERS.get(kind)
    return fn(msg) if fn is not None else None


def _attitude_quaternion(m: Any) -> TelemetrySample:
    return TelemetrySample(
        "attitude",
        m.time_boot_ms * 1e-3,
        q_ned_frd=_q(m),
        omega_frd=np.array([m.rollspeed, m.pitchspeed, m.yawspeed], float),
    )


def _attitude(m: Any) -> TelemetrySample:
    return TelemetrySample(
        "attitude",
        m.time_boot_ms * 1e-3,
        q_ned_frd=quat_from_euler(m.roll, m.pitch, m.yaw),
        omega_frd=np.array([m.rollspeed, m.pitchspeed, m.yawspeed], float),
    )


def _local_position(m: Any) -> TelemetrySample:
    return TelemetrySample(
        "position",
        m.time_boot_ms * 1e-3,
        pos_ned=np.array([m.x, m.y, m.z], float),
        vel_ned=np.array([m.vx, m.vy, m.vz], float),
    )


def _odometry(m: Any) -> TelemetrySample | None:
    if m.frame_id not in (MAV_FRAME_LOCAL_NED, MAV_FRAME_LOCAL_FRD):
        return None
    q = np.array(list(m.q), float)
    if not math.isfinite(float(q.sum())) or float(q @ q) < 0.25:
        return None
    q = q / np.linalg.norm(q)
    v = np.array([m.vx, m.vy, m.vz], float)
    if m.child_frame_id == MAV_FRAME_BODY_FRD:
        v = rot_from_quat(q) @ v
    return TelemetrySample(
        "odometry",
        m.time_usec * 1e-6,
        pos_ned=np.array([m.x, m.y, m.z], float),
        vel_ned=v,
        q_ned_frd=q,
        omega_frd=np.array([m.rollspeed, m.pitchspeed, m.yawspeed], float),
    )


def _highres_imu(m: Any) -> TelemetrySample:
    return TelemetrySample(
        "imu",
        m.time_usec * 1e-6,
        accel_frd=np.array([m.xacc, m.yacc, m.zacc], float),
        omega_frd=np.array([m.xgyro, m.ygyro, m.zgyro], float),
    )


def _scaled_imu(m: Any) -> TelemetrySample:
    k = _G * 1e-3  # milli-g -> m/s^2; gyro in mrad/s
    return TelemetrySample(
        "imu",
        m.time_boot_ms * 1e-3,
        accel_frd=np.array([m.xacc, m.yacc, m.zacc], float) * k,
        omega_frd=np.array([m.xgyro, m.ygyro, m.zgyro], float) * 1e-3,
    )


def _heartbeat(m: Any) -> Heartbeat:
    return Heartbeat(
        sysid=m.get_srcSystem(),
        compid=m.get_srcComponent(),
        type=m.type,
        autopilot=m.autopilot,
        base_mode=m.base_mode,
        custom_mode=m.custom_mode,
        system_status=m.system_status,
    )


def _ack(m: Any) -> Ack:
    return Ack(
        command=m.command,
        result=m.result,
        target_system=getattr(m, "target_system", 0),
        target_component=getattr(m, "target_component", 0),
    )


def _param_value(m: Any) -> ParamValue:
    pid = m.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return ParamValue(
        name=pid.rstrip("\x00"),
        value=float(m.param_value),
        param_type=int(m.param_type),
        index=int(m.param_index),
        count=int(m.param_count),
    )


def _extended_sys_state(m: Any) -> LandedState:
    return LandedState(t_s=None, landed_state=int(m.landed_state))


def _sys_status(m: Any) -> Health:
    present = m.onboard_control_sensors_present
    health = m.onboard_control_sensors_health
    prearm = bool(health & PREARM_CHECK) if present & PREARM_CHECK else None
    return Health(prearm_ok=prearm, sensors_ok=(health & GYRO_ACCEL) == (present & GYRO_ACCEL))


def _home_position(m: Any) -> HomePosition:
    return HomePosition(
        lat_deg=m.latitude * 1e-7,
        lon_deg=m.longitude * 1e-7,
        alt_m=m.altitude * 1e-3,
        pos_ned=np.array([m.x, m.y, m.z], float),
    )


def _hil_state_quaternion(m: Any) -> GroundTruth | None:
    q = np.array(list(m.attitude_quaternion), float)
    if not math.isfinite(float(q.sum())) or float(q @ q) < 0.25:
        return None
    k = _G * 1e-3  # milli-g -> m/s^2
    return GroundTruth(
        t_s=m.time_usec * 1e-6,
        lat_deg=m.lat * 1e-7,
        lon_deg=m.lon * 1e-7,
        alt_m=m.alt * 1e-3,
        vel_ned=np.array([m.vx, m.vy, m.vz], float) * 1e-2,
        q_ned_frd=q / np.linalg.norm(q),
        omega_frd=np.array([m.rollspeed, m.pitchspeed, m.yawspeed], float),
        accel_ned_m_s2=np.array([m.xacc, m.yacc, m.zacc], float) * k,
        true_airspeed_m_s=m.true_airspeed * 1e-2,
    )


def _statustext(m: Any) -> StatusText:
    text = m.text
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    return StatusText(severity=int(m.severity), text=text.rstrip("\x00"))


_DECODERS = {
    "ATTITUDE_QUATERNION": _attitude_quaternion,
    "ATTITUDE": _attitude,
    "LOCAL_POSITION_NED": _local_position,
    "ODOMETRY": _odometry,
    "HIGHRES_IMU": _highres_imu,
    "SCALED_IMU": _scaled_imu,
    "HEARTBEAT": _heartbeat,
    "COMMAND_ACK": _ack,
    "PARAM_VALUE": _param_value,
    "EXTENDED_SYS_STATE": _extended_sys_state,
    "STATUSTEXT": _statustext,
    "SYS_STATUS": _sys_status,
    "HOME_POSITION": _home_position,
    "HIL_STATE_QUATERNION": _hil_state_quaternion,
}
