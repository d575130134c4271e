"""decode: MAVLink messages -> TelemetrySample / Heartbeat / Ack / ParamValue (pure)."""

from __future__ import annotations

import math
import os

os.environ["MAVLINK20"] = "1"

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from hmmpc_offboard.estimation import TelemetrySample
from hmmpc_offboard.frames import quat_from_euler
from hmmpc_offboard.mavlink.decode import (
    Ack,
    Heartbeat,
    LandedState,
    ParamValue,
    StatusText,
    decode,
)

MAV = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def wire(msg):
    """Encode to bytes and parse back, as a received message."""
    buf = msg.pack(MAV)
    rx = mavlink.MAVLink(None)
    (m,) = rx.parse_buffer(buf)
    return m


def test_attitude_quaternion_is_wxyz_ned_frd_with_body_rates_and_seconds():
    q = quat_from_euler(0.1, -0.2, 1.0)
    m = wire(MAV.attitude_quaternion_encode(12345, *q, 0.1, 0.2, 0.3))
    s = decode(m)
    assert isinstance(s, TelemetrySample) and s.kind == "attitude"
    assert s.t_s == pytest.approx(12.345)
    assert s.q_ned_frd == pytest.approx(q, abs=1e-6)
    assert s.omega_frd == pytest.approx([0.1, 0.2, 0.3], abs=1e-6)


def test_attitude_euler_becomes_the_same_quaternion():
    m = wire(MAV.attitude_encode(500, 0.1, -0.2, 1.0, 0.0, 0.0, 0.5))
    s = decode(m)
    assert s.q_ned_frd == pytest.approx(quat_from_euler(0.1, -0.2, 1.0), abs=1e-6)
    assert s.omega_frd[2] == pytest.approx(0.5)


def test_local_position_ned():
    s = decode(wire(MAV.local_position_ned_encode(2000, 1.0, 2.0, -3.0, 0.1, 0.2, -0.3)))
    assert (s.kind, s.t_s) == ("position", 2.0)
    assert s.pos_ned == pytest.approx([1, 2, -3])
    assert s.vel_ned == pytest.approx([0.1, 0.2, -0.3])


def test_odometry_body_frame_velocity_is_rotated_to_ned():
    yaw = math.pi / 2  # facing east: body-forward velocity is east in NED
    q = quat_from_euler(0.0, 0.0, yaw)
    m = wire(
        MAV.odometry_encode(
            3_000_000, 1, 12, 1.0, 2.0, -3.0, list(q), 1.0, 0.0, 0.0, 0.0, 0.0, 0.2,
            [math.nan] * 21, [math.nan] * 21, 0, 0, 0,
        )
    )  # fmt: skip
    s = decode(m)
    assert (s.kind, s.t_s) == ("odometry", 3.0)
    assert s.vel_ned == pytest.approx([0.0, 1.0, 0.0], abs=1e-6)
    assert s.pos_ned == pytest.approx([1, 2, -3])


def test_odometry_in_an_unknown_frame_is_not_used():
    m = wire(
        MAV.odometry_encode(
            1, 8, 12, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [0] * 21, [0] * 21, 0, 0, 0
        )
    )
    assert decode(m) is None


def test_imu_specific_force_si_from_highres_and_scaled_milli_g():
    h = decode(wire(MAV.highres_imu_encode(5_000_000, 0, 0, -9.8, *[0] * 11)))
    assert (h.kind, h.t_s) == ("imu", 5.0)
    assert h.accel_frd[2] == pytest.approx(-9.8)
    s = decode(wire(MAV.scaled_imu_encode(1000, 0, 0, -1000, 0, 0, 100, 0, 0, 0)))
    assert s.accel_frd[2] == pytest.approx(-9.80665)
    assert s.omega_frd[2] == pytest.approx(0.1)


def test_heartbeat_armed_bit_and_mode():
    hb = decode(wire(MAV.heartbeat_encode(2, 12, 1 | 128, 6 << 16, 4)))
    assert isinstance(hb, Heartbeat)
    assert hb.armed and hb.custom_mode == 393216 and hb.system_status == 4
    assert (hb.sysid, hb.compid, hb.autopilot) == (1, 1, 12)


def test_ack_param_landed_statustext():
    a = decode(wire(MAV.command_ack_encode(176, 1, 0, 0, 245, 190)))
    assert a == Ack(176, 1, 245, 190)
    p = decode(wire(MAV.param_value_encode(b"MPC_THR_HOVER", 0.49, 9, 900, 12)))
    assert isinstance(p, ParamValue) and p.name == "MPC_THR_HOVER"
    assert p.value == pytest.approx(0.49)
    ls = decode(wire(MAV.extended_sys_state_encode(0, 2)))
    assert ls == LandedState(None, 2)
    st = decode(wire(MAV.statustext_encode(4, b"Arm: Resolve system health failures first")))
    assert st == StatusText(4, "Arm: Resolve system health failures first")


def test_unused_messages_decode_to_none():
    assert decode(wire(MAV.system_time_encode(0, 0))) is None
    _ = np
