"""ArduCopter's inner loops as the bridge models them (`sim_bridge.autopilot.loops`): the numbers
ArduCopter's source and default parameters give, checked one mechanism at a time."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.quat import quat_from_euler
from hmmpc_common.vehicle import load_vehicle
from sim_bridge.autopilot.loops import (
    ArduAttitudeControl,
    ArduRateControl,
    ardupilot_torque_per_unit,
    inv_sqrt_controller,
    sqrt_controller,
)
from sim_bridge.dynamics import Quadrotor
from sim_bridge.sensors import SensorConfig, Sensors

ROOT = Path(__file__).resolve().parents[3]


def test_sqrt_controller_is_linear_near_zero_and_continuous_at_the_knee() -> None:
    p, a = 4.5, math.radians(550.0)
    knee = a / p**2
    assert sqrt_controller(0.01, p, a, 0.0) == pytest.approx(0.045)
    below, above = (
        sqrt_controller(knee * 0.999, p, a, 0.0),
        sqrt_controller(knee * 1.001, p, a, 0.0),
    )
    assert above == pytest.approx(below, rel=0.01)
    # Beyond the knee it grows as a square root: 4x the error, less than 4x the rate.
    assert sqrt_controller(4 * knee, p, a, 0.0) < 3.0 * sqrt_controller(knee, p, a, 0.0)
    # Never more than closes the error in one step.
    assert sqrt_controller(0.001, 1000.0, 0.0, 0.01) == pytest.approx(0.1)


@pytest.mark.parametrize("rate", [0.1, 1.0, 5.0])
def test_inv_sqrt_controller_inverts_sqrt_controller(rate: float) -> None:
    p, a = 4.5, 2.0
    assert sqrt_controller(inv_sqrt_controller(rate, p, a), p, a, 0.0) == pytest.approx(rate)


def test_rate_input_is_acceleration_limited_then_integrated_into_the_target() -> None:
    """A 1 rad/s roll-rate step reaches the target angular velocity at ATC_ACCEL_R_MAX
    (1100 deg/s^2: 52 ms), and the attitude target turns by its integral."""
    ap = ArduAttitudeControl()
    ap.reset(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3))
    dt, t = 0.0025, 0.0
    while ap.ang_vel_target[0] < 1.0 - 1e-9:
        ap.input_rate_bf(np.array([1.0, 0.0, 0.0]), dt)
        t += dt
    assert t == pytest.approx(1.0 / math.radians(1100.0), abs=dt)
    for _ in range(40):  # 0.1 s more at 1 rad/s
        ap.input_rate_bf(np.array([1.0, 0.0, 0.0]), dt)
    roll_target = 2.0 * math.asin(ap.q_target[1])
    assert roll_target == pytest.approx(0.5 * 1.0 * t + 0.1, abs=2 * dt)


def test_attitude_error_adds_p_times_error_to_the_feedforward() -> None:
    """Target 0.02 rad of roll ahead of the body, 1 rad/s target rate: setpoint 4.5 x 0.02 +
    1 (inside the square-root controller's linear part)."""
    ap = ArduAttitudeControl()
    ap.q_target = quat_from_euler(0.02, 0.0, 0.0)
    ap.ang_vel_target = np.array([1.0, 0.0, 0.0])
    sp = ap.run(np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(3), 0.0025)
    assert sp[0] == pytest.approx(4.5 * 0.02 + 1.0, rel=1e-3)
    assert abs(sp[1]) < 1e-3 and abs(sp[2]) < 1e-3


def test_rate_pid_filters_yaw_error_at_flte() -> None:
    """Yaw's error low-pass (ATC_RAT_YAW_FLTE 2.5 Hz): a step in yaw-rate error reaches
    63 % of its P output after one time constant, 64 ms; roll (FLTE 0) at once."""
    rc = ArduRateControl()
    rc.i = np.zeros(3)
    rc.d = np.zeros(3)
    rc.filt_t_hz = np.zeros(3)
    dt = 0.0025
    rc.update(np.zeros(3), np.zeros(3), np.zeros(3), dt, True)  # primes the filters
    n = round(1.0 / (2 * math.pi * 2.5) / dt)
    for _ in range(n):
        u = rc.update(np.zeros(3), np.array([1.0, 0.0, 1.0]), np.zeros(3), dt, True)
    assert u[0] == pytest.approx(rc.p[0])
    assert u[2] / rc.p[2] == pytest.approx(1.0 - math.exp(-1.0), abs=0.03)


def test_torque_per_unit_on_the_sitl_plus_quad_is_full_thrust_times_arm() -> None:
    """AP_MotorsMatrix on a + quad: a unit roll moves the two side motors by +-0.5 of full
    thrust at 0.35 m: 18.86 N x 0.35 m = 6.60 N m; yaw: four motors x 0.5 x dQ/dT."""
    veh = load_vehicle(ROOT / "configs/vehicles/ardupilot_sitl_quad.toml")
    mixer = Quadrotor(veh).mixer
    tau = ardupilot_torque_per_unit(mixer.matrix, mixer.w2_max)
    t_max = veh.thrust_coeff_n_s2 * veh.rotor_speed_max_rad_s**2
    assert tau[0] == pytest.approx(t_max * 0.35, rel=1e-6)
    assert tau[1] == pytest.approx(t_max * 0.35, rel=1e-6)
    assert tau[2] == pytest.approx(2.0 * t_max * veh.torque_coeff_nm_s2 / veh.thrust_coeff_n_s2)


@pytest.mark.slow
def test_smoothed_errors_keep_their_std_and_move_slowly() -> None:
    """pos / att error smoothing: std sigma sqrt(tau / (tau + s)), rate sigma / sqrt(s (tau +
    s)) (ArduCopter SITL's EKF3 errors); without smoothing the estimate is unchanged."""
    cfg = SensorConfig(
        gyro_noise_rad_s=0.0, pos_noise_m=0.0, vel_noise_m_s=0.0,
        pos_error_m=(0.01, 0.01, 0.01), pos_error_tau_s=3.0, pos_error_smooth_s=(1.0, 1.0, 1.0),
        att_error_rad=(0.001, 0.001, 0.001), att_error_tau_s=8.0, att_error_smooth_s=5.0,
        att_bias_rad=(0.002, 0.0, 0.0),
    )  # fmt: skip
    s = Sensors(cfg)
    s.reset(np.random.default_rng(3))
    dt, pos, vel, roll = 0.02, [], [], []
    q = np.array([1.0, 0.0, 0.0, 0.0])
    for k in range(80_000):
        e = s.estimate(k * dt, dt, np.zeros(3), np.zeros(3), q, np.zeros(3))
        pos.append(e.pos_ned[0])
        vel.append(e.vel_ned[0])
        roll.append(2.0 * e.q_ned_frd[1])
    pos, vel, roll = np.array(pos), np.array(vel), np.array(roll)
    assert np.std(pos) == pytest.approx(0.01 * math.sqrt(3.0 / 4.0), rel=0.15)
    assert np.std(vel) == pytest.approx(0.01 / math.sqrt(1.0 * 4.0), rel=0.15)
    # The velocity error is the position error's rate.
    assert np.corrcoef(np.diff(pos) / dt, vel[1:])[0, 1] > 0.99
    assert np.mean(roll) == pytest.approx(0.002, abs=0.0005)
    assert np.std(roll) == pytest.approx(0.001 * math.sqrt(8.0 / 13.0), rel=0.25)


def test_smoothed_position_error_left_out_of_the_velocity() -> None:
    """`pos_error_in_velocity = False` (PX4's EKF2 on SIH): the position error is smoothed
    the same, and the velocity carries none of its rate, only the slow mean reversion
    ``-e / tau`` it carries without smoothing (here no velocity error of its own)."""
    base = dict(
        gyro_noise_rad_s=0.0, pos_noise_m=0.0, vel_noise_m_s=0.0, att_error_rad=(0.0,) * 3,
        pos_error_m=(0.01, 0.01, 0.01), pos_error_tau_s=3.0, pos_error_smooth_s=(1.0, 1.0, 1.0),
    )  # fmt: skip
    q = np.array([1.0, 0.0, 0.0, 0.0])
    out = {}
    for flag in (True, False):
        s = Sensors(SensorConfig(**base, pos_error_in_velocity=flag))
        s.reset(np.random.default_rng(3))
        pos, vel = [], []
        for k in range(5_000):
            e = s.estimate(k * 0.02, 0.02, np.zeros(3), np.zeros(3), q, np.zeros(3))
            pos.append(e.pos_ned[0])
            vel.append(e.vel_ned[0])
        out[flag] = (np.array(pos), np.array(vel))
    np.testing.assert_array_equal(out[True][0], out[False][0])  # the same position error
    assert np.std(out[True][1]) > 1e-3
    pos, vel = out[False]
    np.testing.assert_allclose(vel, -pos / 3.0, atol=1e-12)
    # The rate the other setting carries moves far faster than that drift.
    assert np.std(np.diff(out[True][1])) > 10.0 * np.std(np.diff(vel))
