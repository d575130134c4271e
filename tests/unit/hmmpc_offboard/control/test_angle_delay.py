"""The angle loop on a slow, late rate loop: the delay margin, stated and checked.

GIVEN a rate loop that answers a setpoint only after a pure delay and then as a first-order
lag (what `hmmpc identify` measured on real PX4 SIH: 40-70 ms and 30-55 ms on roll / pitch,
150-200 ms and 120-240 ms on yaw), WHEN the angle loop is designed without the delay, THEN
it limit-cycles (the 2.5-3 Hz roll / pitch oscillation seen on real PX4); WHEN designed with
it (`rate_delay_s`, the robust weights `hmmpc fly` uses by default), THEN it
settles everywhere in the stated envelope: roll / pitch lag 30-75 ms x delay 0-100 ms, yaw
lag 100-250 ms x delay 50-250 ms, at 100 Hz. `hmmpc_px4.toml`'s calmer loop (a fifth of
the default's angle gain) settles over roll / pitch lag 20-150 ms x delay 0-250 ms and yaw
lag 100-250 ms x delay 50-250 ms: five times the 50 ms it is designed for.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hmmpc_offboard.control.attitude import AngleLoop, AngleLoopConfig
from hmmpc_offboard.runtime.config import AngleTuning, load_runner_config
from hmmpc_offboard.types import AttitudeSetpoint, VehicleState

HZ = 100.0
ROBUST = AngleTuning().angle_config(HZ)  # what `hmmpc fly` designs by default
LEVEL = AttitudeSetpoint(np.array([1.0, 0.0, 0.0, 0.0]), 10.0)


def late_rate_loop_flight(cfg, axis, tau_s, delay_s, seconds=8.0):
    """A 0.1 rad attitude error on one axis; the body rate follows the setpoint after
    ``delay_s`` as a lag ``tau_s`` (10 sub-steps a tick). Returns the std of the body rate
    over the second half (0: settled)."""
    loop = AngleLoop(cfg, "hmmpc")
    dt = 1.0 / cfg.rate_hz
    in_flight = [np.zeros(3)] * round(delay_s * cfg.rate_hz)
    theta, omega, tail = np.zeros(3), np.zeros(3), []
    theta[axis] = 0.1
    for k in range(int(seconds * cfg.rate_hz)):
        half = 0.5 * np.linalg.norm(theta)
        axis_v = theta / np.linalg.norm(theta) if half > 0 else np.zeros(3)
        q = np.array([math.cos(half), *(math.sin(half) * axis_v)])
        u = loop.update(VehicleState(k * dt, q_ned_frd=q, omega_frd=omega), LEVEL, k * dt)
        in_flight.append(u.omega_frd.copy())
        applied = in_flight.pop(0)
        for _ in range(10):
            omega = omega + (applied - omega) * (dt / 10) / tau_s
            theta = theta + omega * dt / 10
        if k >= seconds * cfg.rate_hz / 2:
            tail.append(omega[axis])
    return float(np.std(tail))


def test_designed_without_its_delay_the_angle_loop_limit_cycles():
    naive = AngleLoopConfig(rate_hz=HZ)  # 25 ms lag, no delay: the bundled SITL's design
    assert late_rate_loop_flight(naive, 0, 0.05, 0.06) > 1.0  # rad/s: bounded by the limits


@pytest.mark.parametrize("tau_s", [0.03, 0.05, 0.075])
@pytest.mark.parametrize("delay_s", [0.0, 0.04, 0.07, 0.1])
def test_roll_settles_across_the_stated_lag_and_delay_envelope(tau_s, delay_s):
    assert late_rate_loop_flight(ROBUST, 0, tau_s, delay_s) < 0.01


@pytest.mark.parametrize("tau_s", [0.1, 0.15, 0.25])
@pytest.mark.parametrize("delay_s", [0.05, 0.15, 0.25])
def test_yaw_settles_across_the_stated_lag_and_delay_envelope(tau_s, delay_s):
    assert late_rate_loop_flight(ROBUST, 2, tau_s, delay_s) < 0.01


def test_no_delay_configured_is_the_design_of_old_bit_for_bit():
    a = AngleLoop(AngleLoopConfig(rate_hz=HZ), "hmmpc")
    b = AngleLoop(AngleLoopConfig(rate_hz=HZ, rate_delay_s=0.004), "hmmpc")  # < half a tick
    assert a.design.ad.shape == (6, 6)
    assert np.array_equal(a.design.k_hinf, b.design.k_hinf)


# `configs/controllers/hmmpc_px4.toml`'s calmer angle loop (designed for 45 ms lag + 50 ms
# delay, as `hmmpc identify` measured real PX4 SIH): its stated margins are wider.
PX4_CALM = load_runner_config(
    Path(__file__).resolve().parents[4] / "configs/controllers/hmmpc_px4.toml"
).angle.angle_config(HZ)


@pytest.mark.parametrize("tau_s", [0.02, 0.045, 0.1, 0.15])
@pytest.mark.parametrize("delay_s", [0.0, 0.05, 0.15, 0.25])
def test_hmmpc_px4_roll_settles_across_its_stated_envelope(tau_s, delay_s):
    assert late_rate_loop_flight(PX4_CALM, 0, tau_s, delay_s) < 0.01


@pytest.mark.parametrize("tau_s", [0.1, 0.25])
@pytest.mark.parametrize("delay_s", [0.05, 0.25])
def test_hmmpc_px4_yaw_settles_across_its_stated_envelope(tau_s, delay_s):
    assert late_rate_loop_flight(PX4_CALM, 2, tau_s, delay_s) < 0.01


def test_hmmpc_px4_margin_is_finite():
    """Beyond the envelope the same check fails: 0.45 s of delay on yaw limit-cycles."""
    assert late_rate_loop_flight(PX4_CALM, 2, 0.15, 0.45, seconds=12.0) > 0.5
