"""The runner's configuration: the shipped files load, bad values name their key, and the
controller the runner builds is designed at the rate the runner steps it.

GIVEN ``configs/controllers/*.toml`` or a user's file, WHEN loaded, THEN every key is
validated with its allowed range; GIVEN a runner at ``rate_hz``, WHEN it builds its cascade,
THEN the angle loop is discretised (and its H-infinity law solved) at that rate with the
``[runner.angle]`` tuning: a law designed for 4 ms and stepped every 10 ms is not the law
that was designed (its gains are about 5 % off at 100 Hz).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fakes.fake_autopilot import FakeAutopilot, Script

from hmmpc_offboard.control.attitude import design_angle_loop
from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import AngleTuning, RunnerConfig, load_runner_config
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.runner import Runner
from hmmpc_offboard.trajectory import Hover

ROOT = Path(__file__).resolve().parents[4]
MODEL = NominalModel(1.0, 9.80665, np.array([0.01, 0.01, 0.02]), 20.0, np.array([0.5, 0.5, 0.1]),
                     0.03)  # fmt: skip


@pytest.mark.parametrize("path", sorted((ROOT / "configs/controllers").glob("*.toml")), ids=str)
def test_shipped_controller_configs_load(path):
    cfg = load_runner_config(path)
    assert cfg.rate_hz > 0


def test_angle_table_overrides_only_the_keys_given(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[runner]\nrate_hz = 125.0\n[runner.angle]\nrate_tau_s = [0.05, 0.05, 0.08]\n")
    cfg = load_runner_config(p)
    assert cfg.angle.rate_tau_s == (0.05, 0.05, 0.08)
    assert cfg.angle.q_angle == AngleTuning().q_angle  # the default, untouched
    a = cfg.angle.angle_config(cfg.rate_hz)
    assert a.rate_hz == 125.0 and a.rate_tau_s == (0.05, 0.05, 0.08)


@pytest.mark.parametrize(
    "body, key",
    [
        ("[runner.angle]\nrate_tau_s = [0.05, 0.05, 5.0]\n", "runner.angle.rate_tau_s"),
        ("[runner.angle]\nrate_tau_s = [0.05, 0.05]\n", "runner.angle.rate_tau_s"),
        ("[runner.angle]\ngamma_margin = 1.0\n", "runner.angle.gamma_margin"),
        ("[runner.angle]\nrate_hz = 250.0\n", "runner.angle.rate_hz"),
    ],
)
def test_bad_angle_tuning_names_the_key(tmp_path, body, key):
    p = tmp_path / "bad.toml"
    p.write_text(body)
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        load_runner_config(p)


def _runner(cfg: RunnerConfig) -> Runner:
    ap = FakeAutopilot("px4", Script())
    runner = Runner(ap.make_link(), MODEL, Mission("hover", Hover((0.0, 0.0, -3.0)), 4.0), cfg,
                    wall=ap.wall)  # fmt: skip
    runner.setup()
    return runner


@pytest.mark.parametrize("rate_hz", [100.0, 200.0])
def test_runner_designs_its_angle_loop_at_its_own_tick_rate(rate_hz):
    tau = (0.04, 0.045, 0.06)
    cfg = RunnerConfig(controller="hmmpc", rate_hz=rate_hz, angle=AngleTuning(rate_tau_s=tau))
    runner = _runner(cfg)
    for ctrl in (runner.ctrl, runner.fallback):
        assert ctrl is not None
        assert ctrl.periods[1] == pytest.approx(1.0 / rate_hz)
        assert ctrl.attitude.cfg.rate_hz == rate_hz
        assert ctrl.attitude.cfg.rate_tau_s == tau
        want = design_angle_loop(AngleTuning(rate_tau_s=tau).angle_config(rate_hz)).k_hinf
        np.testing.assert_allclose(ctrl.attitude.design.k_hinf, want)
    if rate_hz == 100.0:
        # ... a law about 5 % off the simulator's 250 Hz design (which it used to run).
        k250 = design_angle_loop(AngleTuning(rate_tau_s=tau).angle_config(250.0)).k_hinf
        k100 = runner.ctrl.attitude.design.k_hinf
        assert not np.allclose(k100[:, :6], k250[:, :6], rtol=0.02)  # the theta, omega gains


def test_build_controller_discretises_every_loop_at_the_inner_rate():
    c = build_controller("hmmpc", MODEL, output="torque", inner_hz=200.0)
    assert c.attitude.cfg.rate_hz == 200.0
    assert c.rate.cfg.rate_hz == 200.0
    assert c.periods == pytest.approx((1 / 50.0, 1 / 200.0, 1 / 200.0))
    slow = build_controller("hmmpc", MODEL, output="rate", inner_hz=40.0)
    assert slow.rate is None  # the autopilot closes the rate loop
    assert slow.position.cfg.rate_hz == 40.0 and slow.periods[0] == pytest.approx(1 / 40.0)
    adrc = build_controller("adrc", MODEL, output="torque", inner_hz=200.0)
    assert adrc.attitude.cfg.rate_hz == 200.0
