"""Autopilot profiles and the thrust map: modes, masks, params, hover-thrust estimation."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.mavlink.encode import climb_rate_thrust, encode_setpoint, level_hover_target
from hmmpc_offboard.mavlink.profiles import (
    ARDUCOPTER,
    ARDUCOPTER_NOGPS,
    PX4,
    make_profile,
)
from hmmpc_offboard.mavlink.thrust import HoverThrustEstimator, HoverThrustMap
from hmmpc_offboard.types import AttitudeSetpoint, RateSetpoint


def test_px4_offboard_is_main_mode_6_shifted_16_and_set_mode_sends_plain_floats():
    assert PX4.custom_mode("OFFBOARD") == 6 << 16 == 393216
    assert PX4.set_mode_params("OFFBOARD") == (1.0, 6.0, 0.0)
    assert PX4.custom_mode("AUTO.RTL") == 0x05040000  # observed on the wire
    assert PX4.set_mode_params("AUTO.LOITER") == (1.0, 4.0, 3.0)
    assert PX4.set_mode_params("AUTO.LAND") == (1.0, 4.0, 6.0)
    assert PX4.mode_name(0x05040000) == "AUTO.RTL"


def test_ardupilot_modes_are_plain_numbers():
    assert ARDUCOPTER.custom_mode("GUIDED") == 4
    assert ARDUCOPTER_NOGPS.offboard_mode == "GUIDED_NOGPS"
    assert ARDUCOPTER_NOGPS.custom_mode("GUIDED_NOGPS") == 20
    assert ARDUCOPTER.set_mode_params("LAND") == (1.0, 9.0, 0.0)
    assert ARDUCOPTER.safe_mode("hold") == "BRAKE"
    assert ARDUCOPTER_NOGPS.safe_mode("hold") == "LAND"  # no position: nothing else is safe


def test_profiles_by_heartbeat_autopilot_id_and_name():
    assert make_profile(12) is PX4 and make_profile("px4") is PX4
    assert make_profile(3) is ARDUCOPTER
    assert make_profile("ardupilot", gps=False) is ARDUCOPTER_NOGPS
    with pytest.raises(ConfigError, match="supported px4"):
        make_profile(8)
    with pytest.raises(ConfigError, match="unknown mode"):
        PX4.custom_mode("SPORT")


def test_type_masks_rates_128_on_both_attitude_with_the_feed_forward_each_reads():
    for p in (PX4, ARDUCOPTER):
        assert p.type_mask("rate") == 128
    assert (PX4.type_mask("attitude"), ARDUCOPTER.type_mask("attitude")) == (3, 0)
    with pytest.raises(ConfigError):
        PX4.type_mask("torque")  # type: ignore[arg-type]


def test_force_arm_magic_per_autopilot():
    assert PX4.force_arm_magic == 21196.0
    assert ARDUCOPTER.force_arm_magic == 2989.0


def test_px4_integer_params_are_decoded_bytewise_ardupilot_casts():
    raw_int = struct.unpack("<f", struct.pack("<i", 3))[0]  # PX4 sends INT32 3 like this
    assert PX4.decode_param(raw_int, 6) == 3.0
    assert PX4.decode_param(0.5, 9) == 0.5  # REAL32 untouched
    assert ARDUCOPTER.decode_param(8.0, 6) == 8.0


def test_hover_params():
    assert PX4.hover_param == "MPC_THR_HOVER"
    assert ARDUCOPTER.hover_param == "MOT_THST_HOVER"


# -- thrust ---------------------------------------------------------------------------------


def test_thrust_map_is_linear_through_hover_and_clamped():
    tm = HoverThrustMap(hover_thrust_n=10.0, hover_norm=0.4)
    assert tm.to_norm(10.0) == pytest.approx(0.4)
    assert tm.to_norm(5.0) == pytest.approx(0.2)
    assert tm.to_norm(100.0) == 1.0
    assert tm.to_norm(-3.0) == 0.0
    assert tm.to_norm(math.nan) == 0.4
    assert tm.to_newtons(0.2) == pytest.approx(5.0)
    with pytest.raises(ValueError):
        tm.set_hover_norm(0.99)


def _simulate_hte(true_h: float, seed_h: float, seconds: float, rng, noise=1.0):
    est = HoverThrustEstimator(seed_h, gravity_m_s2=9.80665, tau_s=0.05)
    g = 9.80665
    u_applied = true_h
    t = 0.0
    for k in range(int(seconds / 0.01)):
        t = k * 0.01
        # the vehicle hovers with a wobbly command; achieved thrust lags the command
        u_cmd = true_h * (1.0 + 0.1 * math.sin(2 * math.pi * 0.5 * t))
        est.command(u_cmd, t)
        u_applied += (u_cmd - u_applied) * (1 - math.exp(-0.01 / 0.05))
        f_up = g * u_applied / true_h + rng.normal(0.0, noise)
        if k % 2 == 0:
            est.update(f_up, t, airborne=True)
    return est


def test_hover_thrust_estimator_converges_from_a_wrong_parameter():
    rng = np.random.default_rng(3)
    est = _simulate_hte(true_h=0.42, seed_h=0.5, seconds=10.0, rng=rng)
    assert est.h == pytest.approx(0.42, abs=0.01)
    assert est.accepted > 400


def test_hover_thrust_estimator_ignores_ground_and_outliers_and_stays_in_its_band():
    est = HoverThrustEstimator(0.5)
    est.command(0.5, 0.0)
    assert not est.update(9.8, 0.01, airborne=False)
    assert not est.update(500.0, 0.02, airborne=True)  # a bump: gated
    assert est.h == 0.5
    rng = np.random.default_rng(0)
    est = _simulate_hte(true_h=0.9, seed_h=0.3, seconds=20.0, rng=rng)
    assert est.h <= 0.3 * 1.4 + 1e-9  # a wildly wrong seed cannot run away unbounded


def test_climb_rate_thrust_is_ardupilot_semantics():
    assert climb_rate_thrust(0.0, 2.5, 1.5) == 0.5
    assert climb_rate_thrust(1.5, 2.5, 1.5) == pytest.approx(0.8)  # observed: 0.8 -> ~1.5-1.8
    assert climb_rate_thrust(-1.5, 2.5, 1.5) == 0.0
    assert climb_rate_thrust(10.0, 2.5, 1.5) == 1.0


# -- encode ---------------------------------------------------------------------------------


def test_rate_setpoint_encodes_mask_128_identity_quaternion_and_normalised_thrust():
    tm = HoverThrustMap(hover_thrust_n=6.84, hover_norm=0.5)
    tgt = encode_setpoint(RateSetpoint(np.array([0.1, -0.2, 0.3]), 6.84), tm)
    assert tgt.type_mask == 128
    assert tgt.q == (1.0, 0.0, 0.0, 0.0)  # ArduCopter checks it is unit even when ignored
    assert (tgt.body_roll_rate, tgt.body_pitch_rate, tgt.body_yaw_rate) == (0.1, -0.2, 0.3)
    assert tgt.thrust == pytest.approx(0.5)


def test_attitude_setpoint_encodes_mask_7_and_a_unit_quaternion():
    tm = HoverThrustMap(hover_thrust_n=10.0, hover_norm=0.4)
    tgt = encode_setpoint(AttitudeSetpoint(np.array([2.0, 0.0, 0.0, 0.0]), 5.0), tm)
    assert tgt.type_mask == 7
    assert tgt.q == (1.0, 0.0, 0.0, 0.0)
    assert tgt.thrust == pytest.approx(0.2)


def test_an_attitude_carries_its_feed_forward_as_each_autopilot_reads_it():
    """PX4 reads the yaw rate beside an attitude (mask 3), ArduCopter all three body rates
    (mask 0; it rejects a partial mask); 7 sends none (MAVSDK's API, the default)."""
    assert (PX4.attitude_mask, ARDUCOPTER.attitude_mask) == (3, 0)
    tm = HoverThrustMap(hover_thrust_n=10.0, hover_norm=0.4)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    sp = AttitudeSetpoint(q, 10.0, yaw_rate_ff_rad_s=0.5, rate_ff_frd=np.array([0.2, -0.1, 0.45]))
    none = encode_setpoint(sp, tm)
    assert none.type_mask == 7
    assert (none.body_roll_rate, none.body_pitch_rate, none.body_yaw_rate) == (0.0, 0.0, 0.0)
    yaw = encode_setpoint(sp, tm, attitude_mask=PX4.attitude_mask)
    assert yaw.type_mask == 3 and yaw.q == (1.0, 0.0, 0.0, 0.0) and yaw.thrust == 0.4
    assert (yaw.body_roll_rate, yaw.body_pitch_rate, yaw.body_yaw_rate) == (0.0, 0.0, 0.5)
    body = encode_setpoint(sp, tm, attitude_mask=ARDUCOPTER.attitude_mask)
    assert body.type_mask == 0
    assert (body.body_roll_rate, body.body_pitch_rate, body.body_yaw_rate) == (0.2, -0.1, 0.45)
    # A producer without body rates: the yaw rate alone, on z.
    bare = encode_setpoint(AttitudeSetpoint(q, 10.0, 0.3), tm, attitude_mask=0)
    assert (bare.body_roll_rate, bare.body_pitch_rate, bare.body_yaw_rate) == (0.0, 0.0, 0.3)
    # A rate setpoint is mask 128 whatever the attitude mask.
    assert encode_setpoint(RateSetpoint(np.zeros(3), 10.0), tm, attitude_mask=0).type_mask == 128
    with pytest.raises(ValueError, match="attitude_mask 5"):
        encode_setpoint(sp, tm, attitude_mask=5)


def test_thrust_override_carries_the_climb_rate_command():
    tm = HoverThrustMap(hover_thrust_n=10.0, hover_norm=0.4)
    tgt = encode_setpoint(RateSetpoint(np.zeros(3), 10.0), tm, thrust_override=0.62)
    assert tgt.thrust == 0.62


def test_level_hover_target_keeps_heading():
    tgt = level_hover_target(math.pi / 2, 0.45)
    assert tgt.type_mask == 7
    assert tgt.q == pytest.approx((math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)))
    assert tgt.thrust == 0.45
