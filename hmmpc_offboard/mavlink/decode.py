"""Pure decoding: a received MAVLink message -> a typed value the runtime uses.

Owns the message -> value map: telemetry -> `TelemetrySample` (NED/FRD, ``[w, x, y, z]``,
SI, autopilot time in s since its boot), HEARTBEAT -> `Heartbeat`, COMMAND_ACK -> `Ack`,
PARAM_VALUE -> `ParamValue`, EXTENDED_SYS_STATE -> `LandedState`, STATUSTEXT -> `StatusText`,
HOME_POSITION -> `HomePosition`, and HIL_STATE_QUATERNION (a SITL's ground truth, PX4's
GROUND_TRUTH stream) -> `GroundTruth`. Two stateful helpers for what PX4 says: a
`StatusTextAssembler` joins chunked STATUSTEXTs (50-character chunks sharing an ``id``) and
drops the trailing TAB with which PX4 marks the text twin of an event; `decode_px4_event`
reads PX4's EVENT (410, libevents), which pymavlink's dialects do not have, from the raw
frame (CRC checked here) and names the events we know. The truth is deliberately a
different type from `TelemetrySample`: nothing that feeds the estimator or the controller
accepts it.
Works on any object with pymavlink's message interface (``get_type()``, fields as
attributes, ``get_srcSystem()``); no I/O.

Units on the wire: ``time_boot_ms`` (ms), ``time_usec`` (us), SCALED_IMU and
HIL_STATE_QUATERNION accelerations in milli-g, HIL_STATE_QUATERNION / HOME_POSITION
latitude / longitude in degE7, altitude in mm, velocity in cm/s; everything else already SI.
ODOMETRY's velocity is in ``child_frame_id`` (PX4 sends BODY_FRD): rotated to NED here.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymavlink.generator.mavcrc import x25crc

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
    "Px4Event",
    "StatusText",
    "StatusTextAssembler",
    "decode",
    "decode_px4_event",
    "px4_event_id",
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
    chunk_id: int = 0
    chunk_seq: int = 0
    complete: bool = True  # False: exactly 50 characters, a continuation may follow


class StatusTextAssembler:
    """Joins STATUSTEXT chunks (MAVLink 2 ``id`` / ``chunk_seq``) per source into one text.

    A text is complete when a chunk is shorter than 50 characters (NUL-terminated). A
    50-character chunk may continue, so it waits for its next chunk, for a chunk of another
    ``id`` from the same source, or `flush` after ``timeout_s``. ``id`` 0 is not trusted to
    mean "single chunk": PX4 numbers every message from 0, so its first one may be chunked.
    """

    def __init__(self, timeout_s: float = 0.5) -> None:
        self.timeout_s = timeout_s
        self._open: dict[tuple[int, int], tuple[float, int, int, list[str]]] = {}

    def feed(self, src: tuple[int, int], st: StatusText, now: float) -> list[StatusText]:
        out: list[StatusText] = []
        pending = self._open.pop(src, None)
        if pending is not None:
            _, sev, cid, parts = pending
            if cid == st.chunk_id and st.chunk_seq == len(parts):
                parts.append(st.text)
                if st.complete:
                    return [self._joined(sev, parts)]
                self._open[src] = (now, sev, cid, parts)
                return []
            out.append(self._joined(sev, parts))
        if st.complete:
            out.append(self._joined(st.severity, [st.text]))
        else:
            self._open[src] = (now, st.severity, st.chunk_id, [st.text])
        return out

    def flush(self, now: float) -> list[StatusText]:
        """Texts whose continuation did not come within ``timeout_s``."""
        out = []
        for src, (t0, sev, _, parts) in list(self._open.items()):
            if now - t0 >= self.timeout_s:
                del self._open[src]
                out.append(self._joined(sev, parts))
        return out

    @staticmethod
    def _joined(severity: int, parts: list[str]) -> StatusText:
        # PX4 ends the text twin of an event with a TAB (QGroundControl hides those).
        return StatusText(severity, "".join(parts).rstrip("\t"))


@dataclass(frozen=True, slots=True)
class Px4Event:
    """PX4's EVENT (410): the libevents id, its name and message where we know them."""

    event_id: int
    name: str | None
    text: str
    log_level: int  # external level, 0 emergency .. 7 debug (as MAV_SEVERITY)
    sequence: int
    t_boot_s: float


def px4_event_id(name: str) -> int:
    """PX4's ``events::ID(name)``: FNV-1a, low 24 bits, autopilot component in the top byte."""
    h = 0x811C9DC5
    for c in name.encode():
        h = ((h ^ c) * 0x01000193) & 0xFFFFFFFF
    return (1 << 24) | (h & 0xFFFFFF)


# The PX4 events the runtime can name (PX4 Commander and HealthAndArmingChecks sources).
# Others are reported by id: their text lives in the vehicle's component metadata.
_PX4_EVENT_TEXT = {
    "commander_arm_denied_resolve_failures": "Arming denied: Resolve system health failures first",
    "commander_arm_denied_calibrating": "Arming denied: calibrating",
    "commander_failsafe_enter_generic": "Failsafe activated",
    "commander_failsafe_enter_generic_hold": "Failsafe activated: holding first",
    "check_modes_offboard_signal": "No offboard signal",
    "check_modes_local_pos": "No valid local position estimate",
    "check_modes_global_pos": "No valid global position estimate",
    "check_modes_attitude": "No valid attitude estimate",
    "check_modes_angular_velocity": "Angular velocity not valid",
    "check_modes_local_alt": "No valid altitude estimate",
    "check_modes_mission": "No mission available",
    "check_modes_home_position": "Home position not set",
    "check_modes_cannot_takeoff": "Mode not suitable for arming",
    "check_rc_dl_no_dllink": "No connection to the ground control station",
}
_PX4_EVENTS = {px4_event_id(n): (n, t) for n, t in _PX4_EVENT_TEXT.items()}
_EVENT_MSGID, _EVENT_CRC_EXTRA, _EVENT_LEN = 410, 160, 53
_EVENT_PAYLOAD = struct.Struct("<IIHBBB40s")


def decode_px4_event(frame: bytes) -> Px4Event | None:
    """A whole MAVLink 2 EVENT frame -> `Px4Event`; None if it is not one or its CRC fails.

    Signing is not checked here (pymavlink stops at an unknown id before verifying it):
    events are for reporting only, nothing acts on them.
    """
    if len(frame) < 12 or frame[0] != 0xFD:
        return None
    plen, incompat = frame[1], frame[2]
    if int.from_bytes(frame[7:10], "little") != _EVENT_MSGID:
        return None
    sig = 13 if incompat & 0x01 else 0
    if len(frame) != 10 + plen + 2 + sig or plen > _EVENT_LEN:
        return None
    crc = int.from_bytes(frame[10 + plen : 12 + plen], "little")
    if x25crc(bytes(frame[1 : 10 + plen]) + bytes([_EVENT_CRC_EXTRA])).crc != crc:
        return None
    payload = bytes(frame[10 : 10 + plen]).ljust(_EVENT_LEN, b"\x00")  # MAVLink 2 truncation
    eid, t_ms, seq, _dc, _ds, levels, _args = _EVENT_PAYLOAD.unpack(payload)
    name, text = _PX4_EVENTS.get(eid, (None, f"PX4 event 0x{eid:08x}"))
    return Px4Event(eid, name, text, levels & 0x0F, seq, t_ms * 1e-3)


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
    from its local position). ``t_s`` is NaN when the sender stamps no time (PX4 SIH): the
    receiver then stamps it on arrival."""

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
        # PX4 SIH sends time_usec = 0 (docs/protocol.md#ground-truth): no time of its own.
        t_s=m.time_usec * 1e-6 if m.time_usec > 0 else math.nan,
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
    raw = getattr(m, "_text_raw", None)
    text = m.text
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    text = text.rstrip("\x00")
    # 50 characters without a NUL: the text may go on in the next chunk.
    full = len(raw.rstrip(b"\x00")) if isinstance(raw, bytes | bytearray) else len(text)
    return StatusText(
        severity=int(m.severity),
        text=text,
        chunk_id=int(getattr(m, "id", 0) or 0),
        chunk_seq=int(getattr(m, "chunk_seq", 0) or 0),
        complete=full < 50,
    )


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
