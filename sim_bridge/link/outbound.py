"""Outbound messages of the bridge: one builder per message, dispatched by message id.

`STREAM_BUILDERS` maps each telemetry stream's id to the function that builds its message
from the autopilot's state and the `TelemetrySource` (estimate, IMU, truth), as
`Endpoint._handlers` maps inbound ids to handlers; `build_stream` looks one up.
`REQUEST_ONLY_BUILDERS` holds the messages sent only on REQUEST_MESSAGE (HEARTBEAT,
AUTOPILOT_VERSION, PROTOCOL_VERSION). A builder returns a pymavlink message, or None when
there is nothing to send yet (no home, no local position before ArduPilot's EKF origin, no
simulated truth). Replies to a request (COMMAND_ACK, PARAM_VALUE, ...) are built where the
request is handled, in `sim_bridge.link.endpoint`.

Conventions: ``t`` is simulated seconds since bridge boot; ``time_boot_ms`` / ``time_usec``
on the wire are that time (SYSTEM_TIME's unix time is the endpoint's start epoch plus it).
NED / FRD, quaternion [w, x, y, z] as MAVLink. Positions go on the wire as lat / lon degE7
and altitude AMSL through a flat-earth projection around the SITL home (PX4's default,
Zurich): `ned_to_geo`.
"""

from __future__ import annotations

import math
import os
from collections import Counter
from collections.abc import Callable
from typing import Any, Protocol

os.environ["MAVLINK20"] = "1"  # must precede any pymavlink import, or it speaks MAVLink 1

from pymavlink.dialects.v20 import common as _common

from hmmpc_common.quat import euler_from_quat, rot_from_quat, yaw_from_quat
from sim_bridge.autopilot import Autopilot
from sim_bridge.hil_sensors import isa_pressure_hpa, ned_to_geodetic
from sim_bridge.link.ids import (
    ALTITUDE,
    ATTITUDE,
    ATTITUDE_QUATERNION,
    ATTITUDE_TARGET,
    AUTOPILOT_VERSION,
    BATTERY_STATUS,
    EXTENDED_SYS_STATE,
    GLOBAL_POSITION_INT,
    GPS_RAW_INT,
    HEARTBEAT,
    HIGHRES_IMU,
    HIL_STATE_QUATERNION,
    HOME_POSITION,
    LOCAL_POSITION_NED,
    ODOMETRY,
    PROTOCOL_VERSION,
    SYS_STATUS,
    SYSTEM_TIME,
    TIMESYNC,
)
from sim_bridge.personality.base import Personality

__all__ = [
    "HOME_ALT_M",
    "HOME_LAT_DEG",
    "HOME_LON_DEG",
    "REQUEST_ONLY_BUILDERS",
    "STREAM_BUILDERS",
    "OutboundContext",
    "TelemetrySource",
    "build_stream",
    "ned_to_geo",
]

# SITL home (PX4 default: Zurich).
HOME_LAT_DEG = 47.397742
HOME_LON_DEG = 8.545594
HOME_ALT_M = 488.0
_G0 = 9.80665  # standard gravity, m/s^2 (1 m/s^2 = 1000 / g0 mG)


class TelemetrySource:
    """What the endpoint reads to build telemetry (implemented by the bridge's sim core)."""

    def now_s(self) -> float:
        raise NotImplementedError

    def estimate(self) -> Any:
        raise NotImplementedError

    def imu(self) -> Any:
        raise NotImplementedError

    def truth(self) -> Any:
        """The true state (`sim_bridge.sensors.GroundTruth`), or None if not simulated."""
        return None


class OutboundContext(Protocol):
    """What a builder reads (the `Endpoint` is one)."""

    ml: Any  # the pymavlink dialect module of the personality
    personality: type[Personality]
    ap: Autopilot
    source: TelemetrySource
    drops: Counter[str]  # SYS_STATUS reports their sum as its drop rate
    start_epoch_s: float  # unix time of bridge boot, s


StreamBuilder = Callable[[OutboundContext, Any, float], Any]
RequestOnlyBuilder = Callable[[OutboundContext, float], Any]


def _ms(t: float) -> int:
    return int(t * 1000) & 0xFFFFFFFF


def _us(t: float) -> int:
    return int(t * 1e6)


def _i16(v: float) -> int:
    return int(max(-32768, min(32767, v)))


def _u16(v: float) -> int:
    return int(max(0, min(65535, v)))


def ned_to_geo(pos_ned: Any) -> tuple[int, int, float]:
    """Flat-earth NED -> (lat 1e7 deg, lon 1e7 deg, alt AMSL m) around the SITL home."""
    lat, lon, alt = ned_to_geodetic(pos_ned, HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M)
    return round(lat * 1e7), round(lon * 1e7), alt


# -- streams: (ctx, estimate, t) -> message | None ----------------------------------------------
def _attitude(ctx: OutboundContext, est: Any, t: float) -> Any:
    r, p, y = euler_from_quat(est.q_ned_frd)
    w = est.omega_frd
    return ctx.ml.MAVLink_attitude_message(_ms(t), r, p, y, w[0], w[1], w[2])


def _attitude_quaternion(ctx: OutboundContext, est: Any, t: float) -> Any:
    q = est.q_ned_frd
    w = est.omega_frd
    return ctx.ml.MAVLink_attitude_quaternion_message(
        _ms(t), q[0], q[1], q[2], q[3], w[0], w[1], w[2], (0.0, 0.0, 0.0, 0.0)
    )


def _local_position_ned(ctx: OutboundContext, est: Any, t: float) -> Any:
    if not ctx.ap.local_position_valid(t):
        return None  # ArduPilot sends no local position before the EKF origin is set
    p, v = est.pos_ned, est.vel_ned
    return ctx.ml.MAVLink_local_position_ned_message(_ms(t), p[0], p[1], p[2], v[0], v[1], v[2])


def _odometry(ctx: OutboundContext, est: Any, t: float) -> Any:
    if not ctx.ap.local_position_valid(t):
        return None  # as LOCAL_POSITION_NED
    p, q, w = est.pos_ned, est.q_ned_frd, est.omega_frd
    # PX4 reports ODOMETRY velocity in the child frame (body FRD).
    v = rot_from_quat(q).T @ est.vel_ned
    nan21 = [math.nan] + [0.0] * 20
    return ctx.ml.MAVLink_odometry_message(
        _us(t),
        1,
        12,
        p[0],
        p[1],
        p[2],
        tuple(q),
        v[0],
        v[1],
        v[2],
        w[0],
        w[1],
        w[2],
        nan21,
        nan21,
        0,
        1,
        100,
    )


def _global_position_int(ctx: OutboundContext, est: Any, t: float) -> Any:
    lat, lon, alt = ned_to_geo(est.pos_ned)
    rel = -(est.pos_ned[2] - ctx.ap.home_ned[2])
    v = est.vel_ned
    hdg = int((math.degrees(yaw_from_quat(est.q_ned_frd)) % 360.0) * 100) % 36000
    return ctx.ml.MAVLink_global_position_int_message(
        _ms(t),
        lat,
        lon,
        int(alt * 1000),
        int(rel * 1000),
        _i16(v[0] * 100),
        _i16(v[1] * 100),
        _i16(v[2] * 100),
        hdg,
    )


def _gps_raw_int(ctx: OutboundContext, est: Any, t: float) -> Any:
    lat, lon, alt = ned_to_geo(est.pos_ned)
    v = est.vel_ned
    gs = math.hypot(v[0], v[1])
    cog = int((math.degrees(math.atan2(v[1], v[0])) % 360.0) * 100) % 36000
    fix = 3 if ctx.ap.booted(t) else 0
    return ctx.ml.MAVLink_gps_raw_int_message(
        _us(t), fix, lat, lon, int(alt * 1000), 70, 110, int(gs * 100), cog, 12
    )


def _highres_imu(ctx: OutboundContext, est: Any, t: float) -> Any:
    imu = ctx.source.imu()
    a, g, m = imu.accel_frd_m_s2, imu.gyro_frd_rad_s, imu.mag_frd_gauss
    alt = HOME_ALT_M - est.pos_ned[2]
    press = isa_pressure_hpa(alt)
    return ctx.ml.MAVLink_highres_imu_message(
        _us(t),
        a[0],
        a[1],
        a[2],
        g[0],
        g[1],
        g[2],
        m[0],
        m[1],
        m[2],
        press,
        0.0,
        alt,
        25.0,
        0x1FFF,
        0,
    )


def _altitude(ctx: OutboundContext, est: Any, t: float) -> Any:
    amsl = HOME_ALT_M - est.pos_ned[2]
    rel = -(est.pos_ned[2] - ctx.ap.home_ned[2])
    return ctx.ml.MAVLink_altitude_message(
        _us(t), amsl, amsl, -est.pos_ned[2], rel, math.nan, -est.pos_ned[2]
    )


def _sys_status(ctx: OutboundContext, est: Any, t: float) -> Any:
    present, enabled, health = ctx.ap.sys_status_sensors(t)
    drop_rate = min(10000, int(sum(ctx.drops.values())))
    return ctx.ml.MAVLink_sys_status_message(
        present, enabled, health, 250, 16200, 1000, 95, 0, drop_rate, 0, 0, 0, 0
    )


def _extended_sys_state(ctx: OutboundContext, est: Any, t: float) -> Any:
    return ctx.ml.MAVLink_extended_sys_state_message(0, ctx.ap.landed_state())


def _battery_status(ctx: OutboundContext, est: Any, t: float) -> Any:
    cells = [4050] * 4 + [65535] * 6
    return ctx.ml.MAVLink_battery_status_message(0, 1, 1, 2500, cells, 1000, 50, -1, 95, 0, 1)


def _home_position(ctx: OutboundContext, est: Any, t: float) -> Any:
    if not ctx.ap.home_valid:
        return None
    h = ctx.ap.home_ned
    lat, lon, alt = ned_to_geo(h)
    return ctx.ml.MAVLink_home_position_message(
        lat,
        lon,
        int(alt * 1000),
        h[0],
        h[1],
        h[2],
        (1.0, 0.0, 0.0, 0.0),
        0.0,
        0.0,
        0.0,
        _us(t),
    )


def _attitude_target(ctx: OutboundContext, est: Any, t: float) -> Any:
    mask, q, rates, thrust = ctx.ap.attitude_target()
    return ctx.ml.MAVLink_attitude_target_message(
        _ms(t), mask, tuple(q), rates[0], rates[1], rates[2], thrust
    )


def _timesync(ctx: OutboundContext, est: Any, t: float) -> Any:
    return ctx.ml.MAVLink_timesync_message(0, int(t * 1e9))


def _system_time(ctx: OutboundContext, est: Any, t: float) -> Any:
    return ctx.ml.MAVLink_system_time_message(int((ctx.start_epoch_s + t) * 1e6), _ms(t))


def _hil_state_quaternion(ctx: OutboundContext, est: Any, t: float) -> Any:
    """HIL_STATE_QUATERNION from the simulator's truth, in common.xml's units: lat / lon
    degE7 and alt mm (AMSL) around the SITL home, velocity cm/s (NED), airspeeds cm/s
    (indicated = true x sqrt(rho / rho0), ISA), acceleration mG (kinematic, NED, as
    PX4's stream takes it from the local position; PX4 leaves the airspeeds 0)."""
    tr = ctx.source.truth()
    if tr is None:
        return None
    lat, lon, alt = ned_to_geo(tr.pos_ned)
    v, a = tr.vel_ned, tr.accel_ned
    tas = tr.airspeed_m_s
    ias = tas * math.sqrt(max(0.0, 1.0 - 2.25577e-5 * alt) ** 4.25588)
    k = 1000.0 / _G0
    # PX4 SIH v1.17 stamps its ground truth with time_usec = 0 (`Personality.truth_stamped`).
    return ctx.ml.MAVLink_hil_state_quaternion_message(
        _us(t) if ctx.personality.truth_stamped else 0,
        tuple(float(x) for x in tr.q_ned_frd),
        float(tr.omega_frd[0]),
        float(tr.omega_frd[1]),
        float(tr.omega_frd[2]),
        lat,
        lon,
        round(alt * 1000.0),
        _i16(round(v[0] * 100.0)),
        _i16(round(v[1] * 100.0)),
        _i16(round(v[2] * 100.0)),
        _u16(round(ias * 100.0)),
        _u16(round(tas * 100.0)),
        _i16(round(a[0] * k)),
        _i16(round(a[1] * k)),
        _i16(round(a[2] * k)),
    )


STREAM_BUILDERS: dict[int, StreamBuilder] = {
    ATTITUDE: _attitude,
    ATTITUDE_QUATERNION: _attitude_quaternion,
    LOCAL_POSITION_NED: _local_position_ned,
    ODOMETRY: _odometry,
    GLOBAL_POSITION_INT: _global_position_int,
    GPS_RAW_INT: _gps_raw_int,
    HIGHRES_IMU: _highres_imu,
    ALTITUDE: _altitude,
    SYS_STATUS: _sys_status,
    EXTENDED_SYS_STATE: _extended_sys_state,
    BATTERY_STATUS: _battery_status,
    HOME_POSITION: _home_position,
    ATTITUDE_TARGET: _attitude_target,
    TIMESYNC: _timesync,
    SYSTEM_TIME: _system_time,
    HIL_STATE_QUATERNION: _hil_state_quaternion,
}


def build_stream(ctx: OutboundContext, mid: int, t: float) -> Any:
    """The message stream ``mid`` carries at ``t`` (None: not a stream, or no data yet)."""
    est = ctx.source.estimate()
    builder = STREAM_BUILDERS.get(mid)
    return None if builder is None else builder(ctx, est, t)


# -- sent on request only: (ctx, t) -> message ---------------------------------------------------
def heartbeat(ctx: OutboundContext, t: float) -> Any:
    """HEARTBEAT as the autopilot reports itself at ``t`` (type, mode, system status)."""
    typ, autopilot, base, custom, status = ctx.ap.heartbeat(t)
    return ctx.ml.MAVLink_heartbeat_message(typ, autopilot, base, custom, status, 3)


def _autopilot_version(ctx: OutboundContext, t: float) -> Any:
    caps = (
        _common.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT
        | _common.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
        | _common.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | _common.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | _common.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
        | _common.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | 8192  # MAV_PROTOCOL_CAPABILITY_MAVLINK2
    )
    if ctx.ap.params.encoding == "bytewise":
        caps |= _common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    else:
        caps |= _common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    return ctx.ml.MAVLink_autopilot_version_message(
        caps,
        ctx.personality.flight_sw_version,
        0,
        0,
        0,
        bytes(8),
        bytes(8),
        bytes(8),
        0,
        0,
        0x5349_4D42_5249_4447,
    )


def _protocol_version(ctx: OutboundContext, t: float) -> Any:
    # pymavlink's dialects (2.4.50) lack PROTOCOL_VERSION: nothing to send (FAILED, not an
    # exception inside the handler).
    make = getattr(ctx.ml, "MAVLink_protocol_version_message", None)
    return None if make is None else make(200, 100, 200, bytes(8), bytes(8))


REQUEST_ONLY_BUILDERS: dict[int, RequestOnlyBuilder] = {
    AUTOPILOT_VERSION: _autopilot_version,
    HEARTBEAT: heartbeat,
    PROTOCOL_VERSION: _protocol_version,
}
