"""Controllers work on any sane airframe, not only the paper's quad.

GIVEN a thrust-to-weight 10 vehicle (configs/vehicles/hummingbird.toml: RotorPy's
Hummingbird), on which 0.1 of max thrust is hover itself, WHEN every position loop is built
and flown, THEN its thrust floor has been lowered under hover (with a note saying so) and the
vehicle descends to and holds its setpoint, in-process and over MAVLink. Before: the position
MPC's floor of 0.1 x max thrust = 5.01 N > 4.90 N hover, so it could not descend and climbed
away in a windless hover. A vehicle too weak for the thrust ceiling is refused at design time
with the key and the allowed range.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.evaluation.simulate import simulate
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.missions import load_mission
from hmmpc_offboard.runtime.runner import Runner
from hmmpc_offboard.runtime.simlink import InProcessSitl
from hmmpc_offboard.trajectory import Hover
from sim_bridge.bridge import BridgeConfig

ROOT = Path(__file__).resolve().parents[2]
HUMMINGBIRD = load_vehicle(ROOT / "configs/vehicles/hummingbird.toml")


def test_the_vehicle_really_is_ten_times_stronger_than_its_weight():
    assert HUMMINGBIRD.max_thrust_n / HUMMINGBIRD.weight_n > 10.0


@pytest.mark.parametrize("name", ["px4", "pid", "adrc", "hmmpc"])
def test_thrust_to_weight_10_descends_one_metre_and_holds_in_process(name):
    model = NominalModel.from_params(HUMMINGBIRD)
    ctrl = build_controller(name, model)
    assert any("floor lowered" in n for n in ctrl.design_notes), ctrl.design_notes
    res = simulate(
        ctrl,
        HUMMINGBIRD,
        Hover((0.0, 0.0, -2.0)),
        duration_s=10.0,
        rng=np.random.default_rng(1),
        initial_pos_ned=np.array([0.0, 0.0, -3.0]),  # 1 m above: it must descend
    )
    z = res.pos_ned[:, 2]
    assert z.min() > -3.1  # never climbed away
    late = res.t_s > 6.0
    assert np.abs(z[late] + 2.0).max() < 0.05


@pytest.mark.slow
def test_thrust_to_weight_10_hovers_over_mavlink():
    mission = replace(load_mission(ROOT / "configs/missions/hover.toml"), duration_s=10.0)
    sitl = InProcessSitl(HUMMINGBIRD, config=BridgeConfig(seed=2))
    cfg = RunnerConfig(controller="hmmpc", ground_truth=True)
    runner = Runner(
        sitl.make_link(), NominalModel.from_params(HUMMINGBIRD), mission, cfg, wall=sitl.wall
    )
    runner.setup()
    while runner.step(0.002):
        assert sitl.t_s < 200.0, runner.events[-5:]
    runner.close()
    res = runner.result
    assert res.outcome == "completed", res
    assert max(res.truth_rmse_m) < 0.05, res.truth_rmse_m
    assert any("controller design" in text for _, text in runner.events)


def test_a_vehicle_too_weak_for_the_thrust_ceiling_is_refused_naming_the_key():
    weak = replace(HUMMINGBIRD, rotor_speed_max_rad_s=485.0)  # thrust-to-weight 1.07
    with pytest.raises(ConfigError, match=r"position\.thrust_max_frac = 0\.9.*allowed"):
        build_controller("hmmpc", NominalModel.from_params(weak))


def test_a_vehicle_that_cannot_hover_is_refused():
    weak = replace(HUMMINGBIRD, rotor_speed_max_rad_s=440.0)  # thrust-to-weight 0.88
    with pytest.raises(ConfigError, match="cannot hover"):
        build_controller("px4", NominalModel.from_params(weak))
