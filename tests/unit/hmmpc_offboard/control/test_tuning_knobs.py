"""The MAVLink-side tuning knobs: the angle loop's rate observer and the position MPC's
weights from `[runner.position]`."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.attitude import AngleLoop, AngleLoopConfig
from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.control.position import PositionMPCConfig
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import load_runner_config
from hmmpc_offboard.types import AttitudeSetpoint, VehicleState

ROOT = Path(__file__).resolve().parents[4]


def _rate_sp_noise(observer_hz: float) -> float:
    cfg = AngleLoopConfig(rate_hz=100.0, rate_tau_s=(0.045, 0.045, 0.15), rate_delay_s=0.05,
                          rate_observer_hz=observer_hz)  # fmt: skip
    loop = AngleLoop(cfg, mode="hinf")
    rng = np.random.default_rng(1)
    sp = AttitudeSetpoint(np.array([1.0, 0.0, 0.0, 0.0]), 9.8)
    out = []
    for k in range(2000):
        st = VehicleState(k * 0.01, omega_frd=rng.normal(0.0, 0.08, 3))  # gyro noise at rest
        out.append(loop.update(st, sp, k * 0.01).omega_frd[0])
    return float(np.std(out[200:]))


def test_rate_observer_filters_gyro_noise_out_of_the_setpoint() -> None:
    raw, observed = _rate_sp_noise(0.0), _rate_sp_noise(3.0)
    assert raw > 0.0
    assert observed < 0.6 * raw


def test_rate_observer_off_is_the_measured_rate() -> None:
    loop = AngleLoop(AngleLoopConfig(rate_hz=100.0), mode="lqr")
    meas = np.array([0.3, -0.2, 0.1])
    assert loop._rate_estimate(meas) is meas


def test_position_tuning_reaches_the_mpc() -> None:
    model = NominalModel.from_params(load_vehicle(ROOT / "configs/vehicles/px4_sih_quadx.toml"))
    soft = build_controller("hmmpc", model, output="rate", inner_hz=100.0,
                            position=PositionMPCConfig(r_acc=(8.0, 8.0, 0.5)))  # fmt: skip
    base = build_controller("hmmpc", model, output="rate", inner_hz=100.0)
    assert soft.position.cfg.rate_hz == base.position.cfg.rate_hz == 50.0
    # A higher acceleration penalty is a lower gain on the horizontal position error.
    assert abs(soft.position.k_lqr[0, 0]) < 0.5 * abs(base.position.k_lqr[0, 0])
    calm = load_runner_config(ROOT / "configs/controllers/hmmpc_calm.toml")
    assert calm.position.mpc_config().disturbance_max_m_s2 == 0.0


def test_position_tuning_errors_name_the_key(tmp_path: Path) -> None:
    p = tmp_path / "c.toml"
    p.write_text("[runner.position]\nq_vel = [1.0, 1.0]\n")
    with pytest.raises(ConfigError, match=r"runner\.position\.q_vel.*expected 3 elements"):
        load_runner_config(p)
