"""Bridge profiles (configs/bridge/*.toml) and the PX4 SIH fidelity pieces they switch on:
SIH's IMU noise (armed / idle), PX4's gyro low-pass, per-axis estimator error, boot
parameters, and PX4's allocator torque scale."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.errors import ConfigError
from hmmpc_common.mixer import MixerGeometry
from hmmpc_common.vehicle import load_vehicle
from sim_bridge.autopilot.loops import px4_torque_per_unit
from sim_bridge.bridge import SimCore
from sim_bridge.profile import load_bridge_profile
from sim_bridge.sensors import GaussMarkov, LowPass2p, SensorConfig, Sensors

ROOT = Path(__file__).resolve().parents[3]
PROFILE = ROOT / "configs/bridge/px4_sih.toml"
SIH = ROOT / "configs/vehicles/px4_sih_quadx.toml"


def test_px4_sih_profile_loads() -> None:
    cfg = load_bridge_profile(PROFILE, seed=7, initial_yaw_rad=0.5)
    assert cfg.personality == "px4" and cfg.seed == 7 and cfg.initial_yaw_rad == 0.5
    assert cfg.sensors.gyro_noise_rad_s == (0.14, 0.07, 0.03)
    assert cfg.sensors.gyro_cutoff_hz == 40.0
    assert dict(cfg.params)["IMU_DGYRO_CUTOFF"] == 20.0
    core = SimCore(load_vehicle(SIH), config=cfg)
    assert core.autopilot.params["MC_YAW_TQ_CUTOFF"] == 2.0


def test_bad_profile_values_name_the_key(tmp_path: Path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text("[sensors]\ngyro_cutoff_hz = 500.0\n")
    with pytest.raises(ConfigError, match=r"sensors\.gyro_cutoff_hz = 500.0.*\[0, 120\] Hz"):
        load_bridge_profile(p)
    p.write_text("[sensors]\npos_error_m = [0.1, 0.1]\n")
    with pytest.raises(ConfigError, match=r"sensors\.pos_error_m.*expected 3 elements"):
        load_bridge_profile(p)
    p.write_text("[params]\nMC_NO_SUCH = 1.0\n")
    cfg = load_bridge_profile(p)
    with pytest.raises(ConfigError, match=r"params\.MC_NO_SUCH"):
        SimCore(load_vehicle(SIH), config=cfg)


def test_lowpass2p_is_a_butterworth() -> None:
    fs, fc = 250.0, 40.0
    t = np.arange(0.0, 4.0, 1.0 / fs)

    def gain(f: float) -> float:
        lp = LowPass2p(fs, fc, shape=1)
        x = np.sin(2 * math.pi * f * t) if f > 0 else np.ones_like(t)
        y = np.array([lp.apply(np.array([v]))[0] for v in x])
        return float(np.max(np.abs(y[t > 1.0])))

    assert gain(0.0) == pytest.approx(1.0, abs=1e-9)  # no start transient either
    assert gain(fc) == pytest.approx(1 / math.sqrt(2), abs=0.03)
    assert gain(100.0) < 0.2
    with pytest.raises(ValueError, match="cutoff_hz"):
        LowPass2p(fs, 130.0)


def test_gauss_markov_per_axis_sigma() -> None:
    gm = GaussMarkov((0.1, 0.2, 0.4), 0.05, 3)
    rng = np.random.default_rng(3)
    gm.reset(rng)
    xs = np.array([gm.step(0.01, rng).copy() for _ in range(40000)])
    assert np.std(xs, axis=0) == pytest.approx([0.1, 0.2, 0.4], rel=0.1)
    with pytest.raises(ValueError, match="sigma"):
        GaussMarkov((0.1, -1.0, 0.1), 1.0)


def test_gyro_noise_armed_and_idle_through_the_lowpass() -> None:
    cfg = SensorConfig(gyro_noise_rad_s=(0.14, 0.07, 0.03), gyro_noise_idle_rad_s=0.01,
                       gyro_cutoff_hz=40.0, gyro_bias_init_rad_s=0.0,
                       gyro_bias_walk_rad_s2=0.0)  # fmt: skip
    s = Sensors(cfg)
    s.reset(np.random.default_rng(0))
    z3, q = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])

    def spread(armed: bool) -> tuple[np.ndarray, np.ndarray]:
        est = [s.estimate(i * 0.004, 0.004, z3, z3, q, z3, armed) for i in range(5000)]
        return (np.std([e.omega_frd for e in est], axis=0),
                np.std([e.omega_raw_frd for e in est], axis=0))  # fmt: skip

    filt, raw = spread(True)
    assert raw == pytest.approx([0.14, 0.07, 0.03], rel=0.06)
    # A 2nd-order Butterworth passes white noise over ~1.11 fc = 44 Hz of the 125 Hz
    # Nyquist band: sqrt(44 / 125) = 0.59 of its std.
    assert filt / raw == pytest.approx([0.59, 0.59, 0.59], abs=0.04)
    _, raw_idle = spread(False)
    assert raw_idle == pytest.approx([0.01, 0.01, 0.01], rel=0.06)


def test_px4_torque_scale_on_sih_quad() -> None:
    """SIH: unit roll -> 4 x 0.707 x 5 N x 0.2 m; unit yaw -> 4 x 0.1 N m (every motor +-1)."""
    m = MixerGeometry(load_vehicle(SIH))
    assert px4_torque_per_unit(m.matrix, m.w2_max) == pytest.approx(
        [2.0 * math.sqrt(2.0), 2.0 * math.sqrt(2.0), 0.4], rel=1e-5
    )
