"""The position-consistent velocity (`estimation.PositionConsistentVelocity`) and its wiring.

GIVEN an autopilot whose velocity carries a slow error of its own (EKF2 on PX4 SIH: not its
position's derivative), WHEN the estimator's ``velocity_source`` is "position", THEN the
state's velocity follows the reported position's derivative at low frequency and the
reported velocity above the crossover; with the default ("autopilot") nothing changes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.estimation import (
    EstimatorConfig,
    PositionConsistentVelocity,
    StateEstimator,
    TelemetrySample,
)
from hmmpc_offboard.runtime.config import PositionTuning, RunnerConfig

DT = 0.02  # 50 Hz LOCAL_POSITION_NED


def _fly(filt: PositionConsistentVelocity, pos, vel, t0: float = 0.0) -> np.ndarray:
    out = np.zeros((len(pos), 3))
    for i, (p, v) in enumerate(zip(pos, vel, strict=True)):
        out[i] = filt.update(t0 + i * DT, p, v)
    return out


def test_constant_velocity_bias_is_removed_and_true_velocity_kept() -> None:
    """A vehicle moving at 1 m/s north whose reported velocity is 0.3 m/s too high east:
    after ~5 crossover periods the filter's velocity is the true one to 1 mm/s."""
    n = 1500  # 30 s
    t = np.arange(n) * DT
    pos = np.stack([1.0 * t, np.zeros(n), np.zeros(n)], axis=1)
    vel = np.tile([1.0, 0.3, 0.0], (n, 1))
    out = _fly(PositionConsistentVelocity(0.3), pos, vel)
    assert np.allclose(out[-1], [1.0, 0.0, 0.0], atol=1e-3)
    # ... and it got there without overshooting the bias (zeta = 1).
    assert out[:, 1].min() > -0.05


@pytest.mark.parametrize("gain", [0.0, 1.0])
def test_fast_velocity_content_passes_from_the_autopilot(gain: float) -> None:
    """A 3 Hz velocity oscillation the position agrees with passes with < 10 % error: above
    the crossover the filter is the autopilot's velocity."""
    n = 1000
    t = np.arange(n) * DT
    w = 2 * math.pi * 3.0
    vel = np.zeros((n, 3))
    vel[:, 0] = 0.1 * np.sin(w * t)
    pos = np.zeros((n, 3))
    pos[:, 0] = 0.1 / w * (1.0 - np.cos(w * t))
    out = _fly(PositionConsistentVelocity(0.3, innovation_gain=gain), pos, vel)
    err = out[500:, 0] - vel[500:, 0]
    assert np.max(np.abs(err)) < 0.01


def test_slow_velocity_error_is_rejected_more_with_the_full_split() -> None:
    """A 0.03 Hz velocity error the position does not have (EKF2's on SIH is mostly below
    0.3 Hz): the reported velocity carries all of it, the bias form (gain 0) leaves under
    25 %, the full split (gain 1) under 5 %."""
    n = 6000  # 120 s
    t = np.arange(n) * DT
    err = 0.2 * np.sin(2 * math.pi * 0.03 * t)
    pos = np.zeros((n, 3))
    vel = np.zeros((n, 3))
    vel[:, 1] = err
    residual = {}
    for gain in (0.0, 1.0):
        out = _fly(PositionConsistentVelocity(0.3, innovation_gain=gain), pos, vel)
        residual[gain] = np.std(out[1500:, 1]) / np.std(err[1500:])
    assert residual[0.0] < 0.25
    assert residual[1.0] < 0.05
    assert residual[1.0] < residual[0.0]


def test_gap_or_time_reversal_restarts_from_the_sample() -> None:
    f = PositionConsistentVelocity(0.3)
    for i in range(200):
        f.update(i * DT, np.zeros(3), np.array([0.5, 0.0, 0.0]))
    assert f.bias[0] > 0.3  # learnt that the reported 0.5 m/s is not in the position
    v = f.update(200 * DT + 1.0, np.zeros(3), np.array([0.5, 0.0, 0.0]))  # a 1 s gap
    assert np.allclose(f.bias, 0.0) and np.allclose(v, [0.5, 0.0, 0.0])
    v = f.update(0.0, np.zeros(3), np.array([0.2, 0.0, 0.0]))  # time ran backwards
    assert np.allclose(v, [0.2, 0.0, 0.0])


def test_crossover_must_be_positive() -> None:
    with pytest.raises(ValueError, match="crossover_hz"):
        PositionConsistentVelocity((0.3, 0.0, 0.3))


def _pos(t: float, p: list[float], v: list[float]) -> TelemetrySample:
    return TelemetrySample("position", t, pos_ned=np.array(p), vel_ned=np.array(v))


def _att(t: float) -> TelemetrySample:
    return TelemetrySample(
        "attitude", t, q_ned_frd=np.array([1.0, 0.0, 0.0, 0.0]), omega_frd=np.zeros(3)
    )


def _hold_with_velocity_error(cfg: EstimatorConfig) -> np.ndarray:
    """A vehicle holding still whose autopilot reports 0.25 m/s east for 20 s."""
    est = StateEstimator(cfg)
    for i in range(1000):
        t = i * DT
        est.update(_pos(t, [0.0, 0.0, -5.0], [0.0, 0.25, 0.0]))
        est.update(_att(t + 0.005))
    s = est.state()
    assert s is not None
    return s.vel_ned


def test_estimator_default_flies_the_reported_velocity() -> None:
    assert np.array_equal(_hold_with_velocity_error(EstimatorConfig()), [0.0, 0.25, 0.0])


def test_estimator_position_source_flies_the_consistent_velocity() -> None:
    v = _hold_with_velocity_error(EstimatorConfig(velocity_source="position"))
    assert abs(v[1]) < 0.01


def test_estimator_rejects_an_unknown_velocity_source() -> None:
    with pytest.raises(ValueError, match="velocity_source"):
        EstimatorConfig(velocity_source="gps")


def test_runner_config_defaults_keep_the_autopilot_velocity_and_mpc_config() -> None:
    tuning = RunnerConfig().position
    est = tuning.estimator_config(attitude_max_age_s=0.1, position_max_age_s=0.3)
    assert est.velocity_source == "autopilot"
    assert est.attitude_max_age_s == 0.1 and est.position_max_age_s == 0.3
    # The estimator options do not leak into the position MPC's config.
    assert not hasattr(tuning.mpc_config(), "velocity_source")


def test_runner_config_validates_the_velocity_options() -> None:
    from hmmpc_common.configschema import from_table

    cfg = from_table(
        PositionTuning,
        {"velocity_source": "position", "velocity_filter_hz": [0.2, 0.2, 1.0]},
        prefix="runner.position.",
    )
    est = cfg.estimator_config()
    assert est.velocity_source == "position" and est.velocity_filter_hz == (0.2, 0.2, 1.0)
    with pytest.raises(ConfigError, match="velocity_source"):
        from_table(PositionTuning, {"velocity_source": "gps"}, prefix="runner.position.")
    with pytest.raises(ConfigError, match="velocity_filter_hz"):
        from_table(PositionTuning, {"velocity_filter_hz": [0.0, 0.3, 0.3]}, prefix="p.")
