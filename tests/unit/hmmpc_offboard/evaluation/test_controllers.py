"""Controllers of a comparison or campaign: stack names or controller files, as specs with
unique labels; a file that states a stack's defaults is that stack."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.attitude import MODES, AngleLoopConfig
from hmmpc_offboard.control.factory import CONTROLLERS, ControllerSpec, build_controller
from hmmpc_offboard.control.position import PositionMPCConfig
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.evaluation import controllers as ctrl_list
from hmmpc_offboard.evaluation.campaign_config import load_campaign
from hmmpc_offboard.evaluation.montecarlo import run_id
from hmmpc_offboard.evaluation.scenario_config import load_scenario
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import load_controller_spec, load_runner_config

ROOT = Path(__file__).resolve().parents[4]
PX4_FILE = ROOT / "configs" / "controllers" / "hmmpc_px4.toml"


def sim_defaults_toml(name: str = "hmmpc") -> str:
    """A controller file stating the simulator's tuning of ``name`` (the `AngleLoopConfig`
    and `PositionMPCConfig` defaults, not the MAVLink ones `AngleTuning` defaults to)."""
    a, p = AngleLoopConfig(), PositionMPCConfig()
    angle = ("rate_tau_s", "rate_delay_s", "q_angle", "q_rate", "r_rate_sp", "gamma_margin")
    angle += ("horizon", "rate_observer_hz")
    pos = ("q_pos", "q_vel", "r_acc", "rd_acc", "disturbance_tau_s", "disturbance_max_m_s2")

    def lines(obj, keys):
        values = {k: getattr(obj, k) for k in keys}
        return "".join(
            f"{k} = {list(v) if isinstance(v, tuple) else v}\n" for k, v in values.items()
        )

    return (
        f'[runner]\ncontroller = "{name}"\n[runner.angle]\n{lines(a, angle)}'
        f"[runner.position]\n{lines(p, pos)}"
    )


def test_spec_from_a_name_equals_the_spec_from_the_equivalent_file(tmp_path):
    f = tmp_path / "sim_hmmpc.toml"
    f.write_text(sim_defaults_toml())
    from_file, from_name = load_controller_spec(str(f)), load_controller_spec("hmmpc")
    assert from_file == from_name == ControllerSpec("hmmpc")
    assert from_file.label == "sim_hmmpc" and from_name.label == "hmmpc"
    assert from_name.is_default and not from_file.is_default  # its label is its own
    model = NominalModel.from_params(load_vehicle(ROOT / "configs/vehicles/paper_quad.toml"))
    a = build_controller(from_file, model).attitude
    b = build_controller("hmmpc", model).attitude
    assert np.array_equal(a.k, b.k) and a.cfg == b.cfg


def test_a_file_spec_carries_the_files_tuning():
    spec = load_controller_spec(str(PX4_FILE))
    runner = load_runner_config(PX4_FILE)
    assert spec.name == "hmmpc" and spec.label == "hmmpc_px4"
    assert spec.angle.q_angle == runner.angle.q_angle == (40.0, 40.0, 30.0)
    assert spec.position.r_acc == runner.position.r_acc
    assert spec != ControllerSpec("hmmpc")
    # The rates are the caller's, not the spec's: built at 100 Hz it designs at 100 Hz.
    model = NominalModel.from_params(load_vehicle(ROOT / "configs/vehicles/paper_quad.toml"))
    c = build_controller(spec, model, output="rate", inner_hz=100.0)
    assert c.attitude.cfg == runner.angle.angle_config(100.0)


def test_labels_are_stems_unique_and_readable():
    assert ctrl_list.labels(["pid", "a/hmmpc_px4.toml"]) == ["pid", "hmmpc_px4"]
    assert ctrl_list.labels(["hmmpc", "configs/controllers/hmmpc.toml"]) == ["hmmpc", "hmmpc.toml"]
    with pytest.raises(ConfigError, match=r"labelled 'x\.toml'"):
        ctrl_list.labels(["x", "a/x.toml", "b/x.toml"])
    with pytest.raises(ConfigError, match=r"unknown 'fast'.*or a controller TOML file"):
        ctrl_list.check_entries(["pid", "fast"])
    with pytest.raises(ConfigError, match="names one twice"):
        ctrl_list.check_entries(["pid", "pid"])
    with pytest.raises(ConfigError, match=r"controllers: .*nope\.toml: file not found"):
        ctrl_list.specs(["nope.toml"])


def test_a_stack_by_name_keeps_its_run_id():
    cfg = load_scenario("paper")
    nominal = load_vehicle(cfg.vehicle_path())
    args = (cfg, nominal, "clean", 10.0)
    assert run_id(*args, "hmmpc", 1, {}) == run_id(*args, ControllerSpec("hmmpc"), 1, {})
    tuned = load_controller_spec(str(PX4_FILE))
    assert run_id(*args, tuned, 1, {}) != run_id(*args, "hmmpc", 1, {})
    # Same tuning under another label is another row.
    assert run_id(*args, replace(tuned, label="x"), 1, {}) != run_id(*args, tuned, 1, {})


def test_builders_are_tables():
    assert CONTROLLERS == ("px4", "pid", "adrc", "lqr", "hinf", "mpc", "hmmpc")
    assert set(MODES) == {"hmmpc", "mpc", "hinf", "lqr"}
    assert [m for m, d in MODES.items() if d.mpc] == ["hmmpc", "mpc"]
    with pytest.raises(ConfigError, match="controller = 'nope': allowed px4"):
        ControllerSpec("nope")


def test_a_campaign_names_controller_files_by_label(tmp_path):
    (tmp_path / "calm.toml").write_text(sim_defaults_toml())
    camp_file = tmp_path / "c.toml"
    camp_file.write_text(
        'controllers = ["hmmpc", "calm.toml", "configs/controllers/hmmpc_px4.toml"]\n'
        'champion = "calm"\npairs = ["hmmpc_px4-hmmpc"]\n'
    )
    camp = load_campaign(camp_file)
    assert camp.labels() == ["hmmpc", "calm", "hmmpc_px4"]
    specs = camp.controller_specs()  # calm.toml next to the campaign, the other in the repo
    assert specs[1] == specs[0] and specs[1].label == "calm"
    assert specs[2].angle.q_angle == (40.0, 40.0, 30.0)
    camp_file.write_text('controllers = ["hmmpc", "calm.toml"]\npairs = ["calm.toml-hmmpc"]\n')
    with pytest.raises(ConfigError, match=r"pairs\[0\].*among the controllers hmmpc, calm"):
        load_campaign(camp_file)
