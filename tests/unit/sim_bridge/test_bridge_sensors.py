"""The bridge's estimator error model: correlated (Gauss-Markov) position error, not white.

GIVEN the exact discretisation of a first-order Gauss-Markov process with a stationary
start, WHEN it is sampled (as an ensemble of independent axes), THEN its variance is sigma^2
from the first sample on and its autocorrelation at a lag of tau is exp(-1); the `Sensors`
estimate carries that error plus a small white part, and a velocity error consistent with it.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sim_bridge.sensors import GaussMarkov, SensorConfig, Sensors

SIGMA, TAU = 0.01, 1.5


def ensemble(dt_s: float, n_steps: int, n_axes: int = 2000, seed: int = 3) -> np.ndarray:
    rng = np.random.default_rng(seed)
    gm = GaussMarkov(SIGMA, TAU, n_axes)
    out = np.empty((n_steps + 1, n_axes))
    out[0] = gm.reset(rng)
    for k in range(n_steps):
        out[k + 1] = gm.step(dt_s, rng)
    return out


@pytest.mark.parametrize("dt_s", [0.004, 0.05])
def test_gauss_markov_starts_stationary_with_sigma_squared_variance_at_any_step(dt_s):
    x = ensemble(dt_s, round(2 * TAU / dt_s))
    # 2000 independent axes: the sample std of the std is ~1.6 %.
    assert np.std(x[0]) == pytest.approx(SIGMA, rel=0.05)  # stationary start: no warm-up
    assert np.std(x[-1]) == pytest.approx(SIGMA, rel=0.05)
    assert np.std(x, axis=1).max() < 1.12 * SIGMA
    assert np.std(x, axis=1).min() > 0.88 * SIGMA


def test_gauss_markov_correlation_time_is_tau():
    dt = 0.05
    x = ensemble(dt, round(3 * TAU / dt))
    lag = round(TAU / dt)

    def rho(k: int) -> float:
        a, b = x[:-k].ravel(), x[k:].ravel()
        return float(np.mean(a * b) / np.sqrt(np.mean(a * a) * np.mean(b * b)))

    assert rho(lag) == pytest.approx(math.exp(-1.0), abs=0.03)
    assert rho(2 * lag) == pytest.approx(math.exp(-2.0), abs=0.03)
    assert rho(1) == pytest.approx(math.exp(-dt / TAU), abs=0.01)
    # Fitted correlation time from the lag-tau autocorrelation.
    assert -TAU / math.log(rho(lag)) == pytest.approx(TAU, rel=0.1)


def test_gauss_markov_rejects_bad_parameters():
    with pytest.raises(ValueError, match="tau_s"):
        GaussMarkov(0.01, 0.0)
    with pytest.raises(ValueError, match="sigma"):
        GaussMarkov(-1.0, 1.0)


def estimate_errors(cfg: SensorConfig, seconds: float, seed: int = 7, dt: float = 0.004):
    s = Sensors(cfg)
    s.reset(np.random.default_rng(seed))
    z, q = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
    n = round(seconds / dt)
    pos, vel = np.empty((n, 3)), np.empty((n, 3))
    for k in range(n):
        e = s.estimate(k * dt, dt, z, z, q, z)
        pos[k], vel[k] = e.pos_ned, e.vel_ned
    return pos, vel


def test_estimate_position_error_is_correlated_not_white():
    cfg = SensorConfig()
    pos, vel = estimate_errors(cfg, 60.0)
    dt = 0.004
    # Sample-to-sample differences are tiny compared with the error itself: a slowly varying
    # offset, not the white noise the estimate used to carry (diff std = sqrt(2) x std).
    step_std = np.std(np.diff(pos, axis=0))
    assert step_std < 0.5 * np.std(pos)
    expected_step = math.sqrt(
        2 * cfg.pos_noise_m**2 + 2 * (1 - math.exp(-dt / cfg.pos_error_tau_s)) * cfg.pos_error_m**2
    )
    assert step_std == pytest.approx(expected_step, rel=0.05)
    # 60 s is ~20 correlation times per axis, x 3 axes: the variance is within ~25 %.
    total = math.hypot(cfg.pos_error_m, cfg.pos_noise_m)
    assert np.std(pos) == pytest.approx(total, rel=0.3)
    # Velocity error consistent with it: mean reversion -g / tau plus the small white part.
    v_expected = math.hypot(cfg.pos_error_m / cfg.pos_error_tau_s, cfg.vel_noise_m_s)
    assert np.std(vel) == pytest.approx(v_expected, rel=0.3)
    assert np.std(vel) < 0.01


def test_estimate_errors_are_reproducible_from_the_injected_generator():
    a, _ = estimate_errors(SensorConfig(), 1.0, seed=11)
    b, _ = estimate_errors(SensorConfig(), 1.0, seed=11)
    c, _ = estimate_errors(SensorConfig(), 1.0, seed=12)
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_ideal_sensors_report_the_truth():
    pos, vel = estimate_errors(SensorConfig.ideal(), 0.2)
    assert not pos.any() and not vel.any()


def test_velocity_bias_turns_with_the_heading_and_leaves_the_position_alone():
    """`vel_bias_heading_m_s`: the reported velocity is off by a constant in the heading frame
    (ArduCopter SITL's EKF3), the reported position is not: the two disagree by it."""
    cfg = dataclasses.replace(
        SensorConfig.ideal(), enabled=True, vel_bias_heading_m_s=(-0.015, 0.011, 0.0)
    )
    z = np.zeros(3)
    for yaw in (0.0, math.pi / 2, -2.5):
        s = Sensors(cfg)
        s.reset(np.random.default_rng(1))
        q = np.array([math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)])
        e = s.estimate(0.0, 0.004, z, z, q, z)
        c, sn = math.cos(yaw), math.sin(yaw)
        expect = [c * -0.015 - sn * 0.011, sn * -0.015 + c * 0.011, 0.0]
        np.testing.assert_allclose(e.vel_ned, expect, atol=1e-12)
        np.testing.assert_allclose(e.pos_ned, z, atol=1e-12)
