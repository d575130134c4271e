"""Autopilot rules without sockets: masks, invalid setpoints, arming, failsafe timing.

Simulated time only (SimCore, ideal sensors); no wall clock, no sockets.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hmmpc_common.vehicle import load_vehicle
from sim_bridge.autopilot import (
    ParamSpec,
    ParamStore,
    Px4Mode,
    SetpointVerdict,
    ThrustCurve,
    px4_custom_mode,
)
from sim_bridge.autopilot.constants import (
    CMD_COMPONENT_ARM_DISARM,
    CMD_DO_SET_MODE,
    CMD_NAV_LAND,
    CMD_NAV_TAKEOFF,
    MAV_RESULT_ACCEPTED,
    MAV_RESULT_FAILED,
    MAV_RESULT_TEMPORARILY_REJECTED,
    MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL,
    MAV_STATE_STANDBY,
    MAV_STATE_UNINIT,
)
from sim_bridge.bridge import BridgeConfig, SimCore
from sim_bridge.sensors import SensorConfig

NAN = math.nan
OFFBOARD = px4_custom_mode(6)
RTL = px4_custom_mode(4, 5)
HOLD = px4_custom_mode(4, 3)
ARM = (1.0, 0, 0, 0, 0, 0, 0)
SET_OFFBOARD = (1.0, 6.0, 0, 0, 0, 0, 0)
Q_LEVEL = (1.0, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def x500():
    return load_vehicle("configs/vehicles/x500.toml")


def make_core(x500, personality="px4", sensors=None, **kw) -> SimCore:
    kw.setdefault("boot_time_s", 1.0)
    cfg = BridgeConfig(personality=personality, sensors=sensors or SensorConfig.ideal(), **kw)
    core = SimCore(x500, config=cfg)
    core.reset()
    return core


def hover_u(core: SimCore) -> float:
    return core.autopilot.params["MPC_THR_HOVER"]


def stream(core: SimCore, seconds: float, thrust: float, mask: int = 128, hz: float = 50.0):
    """Send rate setpoints at `hz` (simulated) while stepping the core."""
    ap = core.autopilot
    every = max(1, round(1.0 / (hz * core.dt_s)))
    for i in range(round(seconds / core.dt_s)):
        if i % every == 0:
            v, why = ap.set_attitude_target(core.t_s, mask, Q_LEVEL, (0.0, 0.0, 0.0), thrust)
            assert v == SetpointVerdict.ACCEPTED, why
        core.step()


def test_thrust_map_round_trip_and_curve():
    tm = ThrustCurve(40.0, factor=0.3)
    for u in (0.0, 0.2, 0.5, 0.9, 1.0):
        assert tm.to_norm(tm.to_newtons(u)) == pytest.approx(u, abs=1e-12)
    assert tm.to_newtons(0.5) == pytest.approx((0.7 * 0.5 + 0.3 * 0.25) * 40.0)
    assert ThrustCurve(40.0).to_newtons(0.25) == pytest.approx(10.0)


def test_hover_param_matches_vehicle(x500):
    core = make_core(x500)
    assert hover_u(core) == pytest.approx(x500.weight_n / x500.max_thrust_n, abs=1e-4)


def test_param_store_bytewise_int_round_trip():
    store = ParamStore([ParamSpec("A", 3, 0, 7, True), ParamSpec("B", 1.5, 0, 2)], "bytewise")
    wire = store.encode("A")
    assert store.decode("A", wire, 6) == 3.0
    assert store.set("A", 5) and store["A"] == 5
    assert not store.set("A", 9) and store["A"] == 5  # out of range: unchanged
    assert not store.set("B", NAN) and store["B"] == 1.5


def test_px4_offboard_is_an_intention_and_arming_waits_for_the_stream(x500):
    core = make_core(x500)
    ap = core.autopilot
    core.run_for(1.2)
    assert ap.heartbeat(core.t_s)[4] == MAV_STATE_STANDBY
    res = ap.command(core.t_s, CMD_DO_SET_MODE, SET_OFFBOARD)
    assert res.result == MAV_RESULT_ACCEPTED and res.duplicate_ack
    hb = ap.heartbeat(core.t_s)
    assert hb[3] == OFFBOARD and hb[4] == MAV_STATE_UNINIT
    res = ap.command(core.t_s, CMD_COMPONENT_ARM_DISARM, ARM)
    assert res.result == MAV_RESULT_TEMPORARILY_REJECTED
    assert "Resolve system health failures first" in res.text
    assert not ap.armed
    stream(core, 0.2, 0.0)
    assert ap.heartbeat(core.t_s)[4] == MAV_STATE_UNINIT  # health check not caught up yet
    stream(core, 0.2, 0.0)
    assert ap.heartbeat(core.t_s)[4] == MAV_STATE_STANDBY
    assert ap.command(core.t_s, CMD_COMPONENT_ARM_DISARM, ARM).result == MAV_RESULT_ACCEPTED
    assert ap.heartbeat(core.t_s)[4] == MAV_STATE_ACTIVE


def test_px4_force_arm_still_runs_checks_and_arm_force_zero_is_disarm(x500):
    core = make_core(x500)
    ap = core.autopilot
    core.run_for(0.5)  # not booted
    res = ap.command(core.t_s, CMD_COMPONENT_ARM_DISARM, (1.0, 21196.0, 0, 0, 0, 0, 0))
    assert res.result == MAV_RESULT_TEMPORARILY_REJECTED and not ap.armed
    core.run_for(1.0)
    assert ap.command(core.t_s, CMD_COMPONENT_ARM_DISARM, ARM).result == MAV_RESULT_ACCEPTED
    # MAVSDK arm_force: param1 0 with 21196 -> forced disarm.
    res = ap.command(core.t_s, CMD_COMPONENT_ARM_DISARM, (0.0, 21196.0, 0, 0, 0, 0, 0))
    assert res.result == MAV_RESULT_ACCEPTED and not ap.armed


@pytest.mark.parametrize(
    "mask, kind",
    [
        (128, "rates"),  # rates + thrust
        (7, "attitude"),  # attitude + thrust
        (3, "attitude"),  # partial rate mask with attitude: accepted by PX4
        (0, "attitude"),  # both given: mavlink_receiver takes the attitude path
    ],
)
def test_px4_mask_selects_path(x500, mask, kind):
    ap = make_core(x500).autopilot
    v, why = ap.set_attitude_target(1.0, mask, Q_LEVEL, (0.1, 0.2, 0.3), 0.5)
    assert v == SetpointVerdict.ACCEPTED, why
    assert ap.setpoint.kind == kind
    if kind == "attitude":
        # Roll/pitch rates are ignored with an attitude; yaw rate is feed-forward unless bit 4.
        assert ap.setpoint.rates is None
        assert (ap.setpoint.yaw_ff == 0.3) == (not mask & 4)
    else:
        np.testing.assert_allclose(ap.setpoint.rates, [0.1, 0.2, 0.3])


def test_px4_rates_without_roll_or_pitch_are_not_a_setpoint(x500):
    ap = make_core(x500).autopilot
    v, _ = ap.set_attitude_target(1.0, 128 | 1, Q_LEVEL, (0.0, 0.0, 0.0), 0.5)
    assert v == SetpointVerdict.IGNORED
    assert ap.setpoint is None and ap.last_sp_t == -math.inf  # no proof of life


def test_px4_ignored_yaw_rate_is_uncontrolled(x500):
    ap = make_core(x500).autopilot
    ap.set_attitude_target(1.0, 128 | 4, Q_LEVEL, (0.1, 0.2, 0.3), 0.5)
    assert math.isnan(ap.setpoint.rates[2])


def test_px4_throttle_ignore_without_thrust_body_leaves_thrust_zero(x500):
    ap = make_core(x500).autopilot
    ap.set_attitude_target(1.0, 7 | 64, Q_LEVEL, (0, 0, 0), 0.9)
    assert ap.setpoint.thrust_n == 0.0
    ap.set_attitude_target(1.0, 7 | 32, Q_LEVEL, (0, 0, 0), 0.9, thrust_body=(0.0, 0.0, -0.5))
    assert ap.setpoint.thrust_n == pytest.approx(ap.thrust_map.to_newtons(0.5))


@pytest.mark.parametrize(
    "q, rates, thrust, tb, mask",
    [
        ((NAN, 0, 0, 0), (0, 0, 0), 0.5, None, 7),
        ((0, 0, 0, 0), (0, 0, 0), 0.5, None, 7),
        (Q_LEVEL, (0, 0, 0), 7.0, None, 7),
        (Q_LEVEL, (0, 0, 0), -0.1, None, 128),
        (Q_LEVEL, (NAN, 0, 0), 0.5, None, 128),
        (Q_LEVEL, (0, 0, 1e6), 0.5, None, 128),
        (Q_LEVEL, (0, 0, 0), NAN, None, 128),
        (Q_LEVEL, (0, 0, 0), 0.5, (0.0, 0.0, -3.0), 7 | 32),
    ],
)
def test_px4_invalid_setpoints_are_rejected_without_state_change(x500, q, rates, thrust, tb, mask):
    ap = make_core(x500).autopilot
    ap.set_attitude_target(0.5, 128, Q_LEVEL, (0, 0, 0), 0.4)
    before = (ap.setpoint, ap.last_sp_t)
    v, _ = ap.set_attitude_target(1.0, mask, q, rates, thrust, tb)
    assert v == SetpointVerdict.INVALID
    assert (ap.setpoint, ap.last_sp_t) == before


def test_px4_offboard_loss_goes_rtl_after_loss_timeout_then_lands_and_returns_to_intention(x500):
    core = make_core(x500)
    ap = core.autopilot
    core.run_for(1.1)
    stream(core, 0.5, 0.0)
    ap.command(core.t_s, CMD_DO_SET_MODE, SET_OFFBOARD)
    assert ap.command(core.t_s, CMD_COMPONENT_ARM_DISARM, ARM).result == MAV_RESULT_ACCEPTED
    stream(core, 2.0, hover_u(core) + 0.1)
    assert -core.quad.pos_ned[2] > 1.0  # climbed
    stream(core, 1.0, hover_u(core))
    t_last = core.t_s - core.dt_s
    t_rtl = None
    while core.t_s < t_last + 3.0:
        core.step()
        hb = ap.heartbeat(core.t_s)
        if hb[3] == RTL:
            t_rtl = core.t_s
            assert hb[4] == MAV_STATE_CRITICAL
            break
        assert hb[3] == OFFBOARD
    assert t_rtl is not None
    assert 1.0 < t_rtl - t_last < 2.0  # COM_OF_LOSS_T 1.0 s; PX4 v1.17 observed ~1.6 s
    core.run_for(25.0)
    hb = ap.heartbeat(core.t_s)
    assert not ap.armed
    assert hb[3] == OFFBOARD  # back to the user's intention after landing
    assert abs(core.quad.pos_ned[2]) < 0.05


@pytest.mark.parametrize("action, mode", [(4, Px4Mode.LAND), (5, Px4Mode.HOLD)])
def test_px4_com_obl_rc_act_selects_failsafe(x500, action, mode):
    core = make_core(x500)
    ap = core.autopilot
    assert ap.params.set("COM_OBL_RC_ACT", action)
    core.run_for(1.1)
    stream(core, 0.5, 0.0)
    ap.command(core.t_s, CMD_DO_SET_MODE, SET_OFFBOARD)
    ap.command(core.t_s, CMD_COMPONENT_ARM_DISARM, ARM)
    stream(core, 1.5, hover_u(core) + 0.1)
    core.run_for(2.0)
    assert ap.nav_mode == mode and ap.failsafe is not None


def test_px4_armed_on_ground_without_flight_is_auto_disarmed(x500):
    core = make_core(x500)
    ap = core.autopilot
    core.run_for(1.1)
    ap.command(core.t_s, CMD_COMPONENT_ARM_DISARM, ARM)
    core.run_for(9.0)
    assert ap.armed
    core.run_for(1.5)
    assert not ap.armed
    assert any("preflight disarming" in e.text for e in ap.drain_events())


def test_px4_takeoff_hold_land_disarm(x500):
    core = make_core(x500, sensors=SensorConfig())
    ap = core.autopilot
    core.run_for(1.1)
    ap.command(core.t_s, CMD_COMPONENT_ARM_DISARM, ARM)
    ap.command(core.t_s, CMD_NAV_TAKEOFF, (0, 0, 0, NAN, NAN, NAN, NAN))
    core.run_for(6.0)
    assert ap.nav_mode == Px4Mode.HOLD
    assert -core.quad.pos_ned[2] == pytest.approx(2.5, abs=0.2)
    assert ap.heartbeat(core.t_s)[3] == HOLD
    ap.command(core.t_s, CMD_NAV_LAND, (0,) * 7)
    core.run_for(8.0)
    assert not ap.armed and ap.landed_state() == 1


def test_px4_rate_loop_tracks_a_roll_rate_step(x500):
    core = make_core(x500)
    ap = core.autopilot
    core.run_for(1.1)
    stream(core, 0.4, 0.0)
    ap.command(core.t_s, CMD_DO_SET_MODE, SET_OFFBOARD)
    ap.command(core.t_s, CMD_COMPONENT_ARM_DISARM, ARM)
    stream(core, 1.5, hover_u(core) + 0.05)
    for _ in range(round(0.3 / core.dt_s)):
        ap.set_attitude_target(core.t_s, 128, Q_LEVEL, (0.5, 0.0, 0.0), hover_u(core) + 0.05)
        core.step()
    assert core.quad.omega_frd[0] == pytest.approx(0.5, abs=0.05)


# --- ArduCopter -----------------------------------------------------------------------------


def guided_airborne(x500, **kw) -> SimCore:
    core = make_core(x500, "ardupilot", **kw)
    ap = core.autopilot
    core.run_for(1.1)
    assert ap.command(core.t_s, CMD_DO_SET_MODE, (1.0, 4.0, 0, 0, 0, 0, 0)).result == 0
    assert ap.command(core.t_s, CMD_COMPONENT_ARM_DISARM, ARM).result == 0
    return core


def test_ardupilot_refused_arm_is_failed_with_statustext(x500):
    core = make_core(x500, "ardupilot")
    ap = core.autopilot
    core.run_for(1.1)
    res = ap.command(core.t_s, CMD_COMPONENT_ARM_DISARM, ARM)  # STABILIZE, no RC
    assert res.result == MAV_RESULT_FAILED
    assert any(e.text.startswith("Arm:") for e in ap.drain_events())


@pytest.mark.parametrize("mode, name", [(4, "GUIDED"), (5, "LOITER"), (17, "BRAKE"), (6, "RTL")])
def test_ardupilot_position_modes_are_refused_until_the_ekf_has_a_position(x500, mode, name):
    # GIVEN ArduCopter before its EKF origin / position (boot_time_s = 1 here)
    core = make_core(x500, "ardupilot")
    ap = core.autopilot
    core.run_for(0.5)
    ap.drain_events()
    # WHEN a mode whose requires_GPS() is true is requested, THEN it is refused: FAILED plus
    # ArduCopter's mode_change_failed text, and the mode does not change.
    res = ap.command(core.t_s, CMD_DO_SET_MODE, (1.0, float(mode), 0, 0, 0, 0, 0))
    assert res.result == MAV_RESULT_FAILED
    texts = [e.text for e in ap.drain_events()]
    assert texts == [f"Mode change to {name} failed: requires position"]
    assert ap.mode.name == "STABILIZE"
    assert not ap.local_position_valid(core.t_s)
    # ... and accepted once the position is valid.
    core.run_for(0.6)
    assert ap.local_position_valid(core.t_s)
    res = ap.command(core.t_s, CMD_DO_SET_MODE, (1.0, float(mode), 0, 0, 0, 0, 0))
    assert res.result == MAV_RESULT_ACCEPTED and ap.mode.name == name


@pytest.mark.parametrize("mode, name", [(20, "GUIDED_NOGPS"), (9, "LAND")])
def test_ardupilot_modes_without_position_need_no_estimate(x500, mode, name):
    core = make_core(x500, "ardupilot")
    core.run_for(0.5)
    res = core.autopilot.command(core.t_s, CMD_DO_SET_MODE, (1.0, float(mode), 0, 0, 0, 0, 0))
    assert res.result == MAV_RESULT_ACCEPTED and core.autopilot.mode.name == name


def test_ardupilot_says_ekf_texts_not_px4s_ready_for_takeoff(x500):
    texts = {}
    for personality in ("px4", "ardupilot"):
        core = make_core(x500, personality, boot_time_s=3.0)
        core.run_for(3.5)
        texts[personality] = [e.text for e in core.autopilot.drain_events()]
    assert "Ready for takeoff!" in texts["px4"]
    ap_texts = texts["ardupilot"]
    assert not any("Ready for takeoff" in t for t in ap_texts)
    assert ap_texts == [
        "EKF3 IMU0 tilt alignment complete",
        "EKF3 IMU0 origin set",
        "EKF3 IMU0 is using GPS",
    ]


def test_ardupilot_ignores_attitude_target_outside_guided(x500):
    ap = make_core(x500, "ardupilot").autopilot
    v, _ = ap.set_attitude_target(1.0, 7, Q_LEVEL, (0, 0, 0), 0.8)
    assert v == SetpointVerdict.IGNORED and ap.setpoint is None


def test_ardupilot_rejects_partial_rate_mask_and_non_unit_quaternion(x500):
    core = guided_airborne(x500)
    ap = core.autopilot
    assert ap.set_attitude_target(2.0, 3, Q_LEVEL, (0, 0, 0), 0.5)[0] == SetpointVerdict.INVALID
    q = (0.9, 0.0, 0.0, 0.0)
    assert ap.set_attitude_target(2.0, 7, q, (0, 0, 0), 0.5)[0] == SetpointVerdict.INVALID
    assert ap.setpoint is None


def test_ardupilot_thrust_is_climb_rate_by_default(x500):
    core = guided_airborne(x500)
    ap = core.autopilot
    v, _ = ap.set_attitude_target(core.t_s, 7, Q_LEVEL, (0, 0, 0), 0.8)
    assert v == SetpointVerdict.ACCEPTED
    assert ap.setpoint.climb_rate == pytest.approx(0.3 * 2 * 2.5)
    for _ in range(round(4.0 / 0.1)):
        ap.set_attitude_target(core.t_s, 7, Q_LEVEL, (0, 0, 0), 0.8)
        core.run_for(0.1)
    assert -core.quad.vel_ned[2] == pytest.approx(1.5, abs=0.15)
    # 0.5 = hold altitude
    for _ in range(round(3.0 / 0.1)):
        ap.set_attitude_target(core.t_s, 7, Q_LEVEL, (0, 0, 0), 0.5)
        core.run_for(0.1)
    assert abs(core.quad.vel_ned[2]) < 0.1


def test_ardupilot_guid_options_bit3_makes_thrust_real(x500):
    core = guided_airborne(x500)
    ap = core.autopilot
    assert ap.params.set("GUID_OPTIONS", 8)
    ap.set_attitude_target(core.t_s, 7, Q_LEVEL, (0, 0, 0), 0.8)
    assert ap.setpoint.climb_rate is None
    assert ap.setpoint.thrust_n == pytest.approx(ap.thrust_map.to_newtons(0.8))


def test_ardupilot_guid_timeout_levels_and_holds_altitude_in_guided(x500):
    core = guided_airborne(x500)
    ap = core.autopilot
    q_roll = (math.cos(0.1), math.sin(0.1), 0.0, 0.0)  # 11.5 deg right roll
    for _ in range(round(3.0 / 0.1)):
        ap.set_attitude_target(core.t_s, 7, q_roll, (0, 0, 0), 0.7)
        core.run_for(0.1)
    assert -core.quad.pos_ned[2] > 1.0
    core.run_for(3.5)  # past GUID_TIMEOUT
    z0 = core.quad.pos_ned[2]
    core.run_for(3.0)
    w, x, y, z = core.quad.q_ned_frd
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    assert abs(roll) < math.radians(2.0)
    assert abs(core.quad.pos_ned[2] - z0) < 0.3
    assert ap.mode.name == "GUIDED"
