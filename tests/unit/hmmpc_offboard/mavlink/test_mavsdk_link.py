"""The MAVSDK adapter's boundary: units (deg/s only at MAVSDK's API), telemetry -> the same
`TelemetrySample` / `VehicleState` as the pymavlink path, mode names, error messages.

Uses MAVSDK's own value types (the installed ``mavsdk`` 4.x package); no sockets."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from hmmpc_offboard.errors import ConfigError, LinkError
from hmmpc_offboard.estimation import StateEstimator
from hmmpc_offboard.frames import quat_from_euler
from hmmpc_offboard.mavlink.encode import encode_setpoint, level_hover_target
from hmmpc_offboard.mavlink.mavsdk_link import (
    AttitudeCommand,
    MavsdkCommandError,
    MavsdkLink,
    RateCommand,
    TelemetryAdapter,
    mavsdk_command,
    px4_custom_mode,
    px4_mode_name,
)
from hmmpc_offboard.mavlink.thrust import HoverThrustMap
from hmmpc_offboard.types import RateSetpoint

tel = pytest.importorskip("mavsdk.plugins.telemetry")
off = pytest.importorskip("mavsdk.plugins.offboard")


def test_rate_setpoint_reaches_mavsdk_in_deg_per_s_with_normalised_thrust():
    tm = HoverThrustMap(hover_thrust_n=10.0, hover_norm=0.4)
    tgt = encode_setpoint(RateSetpoint(np.array([1.0, -0.5, math.pi]), 10.0), tm)
    cmd = mavsdk_command(tgt)
    assert isinstance(cmd, RateCommand)
    assert cmd.roll_deg_s == pytest.approx(57.29578, rel=1e-6)
    assert cmd.pitch_deg_s == pytest.approx(-28.64789, rel=1e-6)
    assert cmd.yaw_deg_s == pytest.approx(180.0)
    assert cmd.thrust == pytest.approx(0.4)  # newtons -> 0..1 through the same HoverThrustMap


def test_link_send_builds_mavsdk_attitude_rate_in_degrees():
    got = []

    class FakeOffboard:
        async def set_attitude_rate(self, ar):
            got.append(ar)

        async def set_attitude(self, a):
            got.append(a)

    link = MavsdkLink()
    link.offboard = FakeOffboard()
    link._rate_cls, link._att_cls = off.AttitudeRate, off.Attitude
    tm = HoverThrustMap(hover_thrust_n=10.0, hover_norm=0.5)
    tgt = encode_setpoint(RateSetpoint(np.array([0.1, 0.2, -0.3]), 12.0), tm)
    asyncio.run(link.send(tgt))
    asyncio.run(link.send(level_hover_target(math.radians(90.0), 0.5)))
    ar, att = got
    assert isinstance(ar, off.AttitudeRate) and isinstance(att, off.Attitude)
    assert (ar.roll_deg_s, ar.pitch_deg_s, ar.yaw_deg_s) == pytest.approx(
        (math.degrees(0.1), math.degrees(0.2), math.degrees(-0.3))
    )
    assert ar.thrust_value == pytest.approx(0.6)
    assert (att.roll_deg, att.pitch_deg, att.yaw_deg) == pytest.approx((0.0, 0.0, 90.0), abs=1e-9)
    assert att.thrust_value == pytest.approx(0.5)
    assert link.setpoints_sent == 2


def test_thrust_is_clamped_and_non_finite_thrust_is_zero():
    from hmmpc_offboard.mavlink.encode import AttitudeTarget

    t = AttitudeTarget(128, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 1.7)
    assert mavsdk_command(t).thrust == 1.0
    t = AttitudeTarget(128, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, math.nan)
    assert mavsdk_command(t).thrust == 0.0
    with pytest.raises(ValueError, match="type_mask"):
        mavsdk_command(AttitudeTarget(0, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.5))


def test_attitude_target_becomes_zyx_euler_degrees():
    from hmmpc_offboard.mavlink.encode import AttitudeTarget

    q = quat_from_euler(math.radians(10.0), math.radians(-20.0), math.radians(135.0))
    cmd = mavsdk_command(AttitudeTarget(7, tuple(q), 0.0, 0.0, 0.0, 0.5))
    assert isinstance(cmd, AttitudeCommand)
    assert (cmd.roll_deg, cmd.pitch_deg, cmd.yaw_deg) == pytest.approx((10.0, -20.0, 135.0))


def _pv(n, e, d, vn=0.0, ve=0.0, vd=0.0):
    return tel.PositionVelocityNed(tel.PositionNed(n, e, d), tel.VelocityNed(vn, ve, vd))


def test_telemetry_adapter_gives_the_pymavlink_paths_samples_in_si_units():
    ad = TelemetryAdapter(wall=lambda: 100.0)
    # Nothing to fuse before an attitude (no autopilot time) or without angular velocity.
    assert ad.on_position_velocity(_pv(1.0, 2.0, -3.0)) is None
    q = quat_from_euler(0.1, -0.2, 0.3)
    assert ad.on_attitude(tel.Quaternion(*q, timestamp_us=12_345_000)) is None
    ad.on_angular_velocity(tel.AngularVelocityBody(0.5, -0.25, 1.5))  # rad/s stay rad/s
    s = ad.on_attitude(tel.Quaternion(*q, timestamp_us=12_345_000))
    assert s.kind == "attitude" and s.t_s == pytest.approx(12.345)
    np.testing.assert_allclose(s.q_ned_frd, q)
    np.testing.assert_allclose(s.omega_frd, [0.5, -0.25, 1.5])
    assert ad.att_rx_wall == 100.0
    p = ad.on_position_velocity(_pv(1.0, 2.0, -3.0, 0.1, 0.2, -0.3))
    assert p.kind == "position" and p.t_s == pytest.approx(12.345)  # stamped: attitude time
    np.testing.assert_allclose(p.pos_ned, [1.0, 2.0, -3.0])
    np.testing.assert_allclose(p.vel_ned, [0.1, 0.2, -0.3])
    imu = tel.Imu(acceleration_frd=tel.AccelerationFrd(0.1, 0.2, -9.8), timestamp_us=1)
    i = ad.on_imu(imu)
    assert i.kind == "imu" and i.accel_frd[2] == pytest.approx(-9.8)  # specific force
    # NaN telemetry is refused, not fused
    assert ad.on_position_velocity(_pv(math.nan, 0.0, 0.0)) is None
    assert ad.on_attitude(tel.Quaternion(math.nan, 0.0, 0.0, 0.0, 13_000_000)) is None


def test_adapter_feeds_the_same_estimator_and_a_stopped_position_stream_goes_stale():
    ad = TelemetryAdapter()
    est = StateEstimator()
    ad.on_angular_velocity(tel.AngularVelocityBody(0.0, 0.0, 0.1))
    for k in range(40):  # 100 Hz attitude; position stops after 50 ms
        est.update(ad.on_attitude(tel.Quaternion(1.0, 0.0, 0.0, 0.0, (5_000 + 10 * k) * 1000)))
        if k < 5:
            est.update(ad.on_position_velocity(_pv(0.0, 0.0, -2.0, 0.0, 0.0, -1.0)))
        if k == 5:
            s = est.state()
            assert s is not None and s.pos_ned[2] == pytest.approx(-2.0 - 0.01)  # carried on
    assert est.state() is None and est.stale_sources() == ["position"]


def test_flight_modes_map_to_px4_names_and_custom_modes():
    assert px4_mode_name(tel.FlightMode.HOLD) == "AUTO.LOITER"
    assert px4_mode_name(tel.FlightMode.OFFBOARD) == "OFFBOARD"
    assert px4_mode_name(tel.FlightMode.RETURN_TO_LAUNCH) == "AUTO.RTL"
    assert px4_mode_name(tel.FlightMode.LAND) == "AUTO.LAND"
    assert px4_custom_mode("OFFBOARD") == 6 << 16
    assert px4_custom_mode("AUTO.LOITER") == (4 << 16) | (3 << 24)
    assert px4_custom_mode("RATTITUDE") is None


def test_health_missing_names_what_blocks_the_flight():
    ad = TelemetryAdapter()
    assert ad.health_missing() == ["health (no SYS_STATUS yet)"]
    ad.on_health(tel.Health(is_local_position_ok=True, is_armable=False))
    assert ad.health_missing() == ["armable (pre-arm checks)"]
    ad.on_health(tel.Health(is_local_position_ok=True, is_armable=True))
    assert ad.health_missing() == []


def test_mavsdk_errors_become_clear_link_errors_with_the_autopilots_texts():
    link = MavsdkLink()
    link.adapter.on_status_text(tel.StatusText(tel.StatusTextType.INFO, "Ready for takeoff"))

    class FakeOffboard:
        async def start(self):
            # what the autopilot says while the command is pending is part of the message
            link.adapter.on_status_text(tel.StatusText(tel.StatusTextType.CRITICAL, "Denied"))
            raise off.OffboardError(off.OffboardResult.COMMAND_DENIED, "start()")

    link.offboard = FakeOffboard()
    with pytest.raises(MavsdkCommandError) as ei:
        asyncio.run(link.start_offboard())
    e = ei.value
    assert isinstance(e, LinkError) and e.result == "COMMAND_DENIED"
    msg = str(e)
    assert "Offboard.start" in msg and "refused" in msg and "critical: Denied" in msg
    assert "Ready for takeoff" not in msg  # older texts are not blamed


def test_mavsdk_flight_refuses_attitude_output():
    from dataclasses import replace

    from hmmpc_common.vehicle import load_vehicle
    from hmmpc_offboard.model import NominalModel
    from hmmpc_offboard.runtime.config import RunnerConfig
    from hmmpc_offboard.runtime.mavsdk_flight import MavsdkFlight
    from hmmpc_offboard.runtime.missions import Mission
    from hmmpc_offboard.trajectory import Hover
    from tests.conftest import CONFIGS

    model = NominalModel.from_params(load_vehicle(CONFIGS / "vehicles" / "paper_quad.toml"))
    cfg = replace(RunnerConfig(), output="attitude")
    with pytest.raises(ConfigError, match="body-rate setpoints only"):
        MavsdkFlight(model, Mission("h", Hover((0.0, 0.0, -2.0)), 1.0), cfg)
