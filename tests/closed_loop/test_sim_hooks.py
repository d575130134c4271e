"""The simulator's campaign hooks: sensor / actuator delays in whole ticks, and the record of
when a limit shaped the angle loop's output."""

import numpy as np
import pytest

from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.evaluation.simulate import simulate
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.trajectory import Step


def _fly(params, name="hinf", **kw):
    ctrl = build_controller(name, NominalModel.from_params(params))
    return simulate(
        ctrl,
        params,
        # The position loop previews 1 s ahead: a step at 1.5 s is first met at 0.5 s.
        Step(end_ned=(2.0, 0.0, -5.0), t_step_s=1.5, start_ned=(0.0, 0.0, -5.0)),
        duration_s=4.5,
        rng=np.random.default_rng(0),
        **kw,
    )


def test_actuator_delay_shifts_the_first_command_by_whole_ticks(paper_params):
    base = _fly(paper_params)
    late = _fly(paper_params, actuator_delay_s=0.02)  # 5 ticks of 4 ms
    # Before the step both hover; the first reaction to the step reaches the rotors later.
    tau0 = np.abs(base.tau_cmd_nm).sum(axis=1)
    tau1 = np.abs(late.tau_cmd_nm).sum(axis=1)
    k0 = int(np.argmax(tau0 > 1e-3))
    k1 = int(np.argmax(tau1 > 1e-3))
    assert k1 - k0 == 5


def test_sensor_delay_degrades_tracking_but_stays_stable(paper_params):
    base = _fly(paper_params)
    late = _fly(paper_params, sensor_delay_s=0.012)
    e0 = np.abs(base.pos_ned[:, 0] - 2.0)[-50:].max()
    e1 = np.abs(late.pos_ned[:, 0] - 2.0)[-50:].max()
    assert np.all(np.isfinite(late.pos_ned))
    assert e1 < 0.5
    assert not np.array_equal(base.pos_ned, late.pos_ned)
    assert e0 < 0.5


@pytest.mark.parametrize("key", ["sensor_delay_s", "actuator_delay_s"])
def test_delays_out_of_range_are_refused_by_name(paper_params, key):
    with pytest.raises(ValueError, match=key):
        _fly(paper_params, **{key: -0.01})


@pytest.mark.parametrize("name", ["hinf", "hmmpc"])
def test_angle_constraint_activity_is_recorded(paper_params, name):
    res = _fly(paper_params, name)
    act = res.angle_constraint_active
    assert act is not None and act.shape == res.t_s.shape
    # A 2 m step asks for more than the rate limit for a while, and hover before it does not.
    assert act[: int(0.2 / 0.004)].sum() == 0
    assert 0 < act.sum() < len(act)
    assert "angle_constraint_active" in res.columns()


def test_no_angle_loop_no_activity_record(paper_params):
    assert _fly(paper_params, "px4").angle_constraint_active is None
