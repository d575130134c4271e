"""The PX4-style cascade holds a hover in light Dryden turbulence and rejects a gust."""

import numpy as np
import pytest

from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.evaluation.scenarios import hover_gust_run
from hmmpc_offboard.evaluation.simulate import simulate
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.trajectory import Step


@pytest.mark.parametrize("vehicle", ["paper_params", "x500_params"])
def test_hover_60s_light_dryden_stays_within_half_metre(vehicle, request):
    params = request.getfixturevalue(vehicle)
    _, s = hover_gust_run(params=params, duration_s=60.0, seed=3, gust_m_s=0.0)
    assert s["max_wind_m_s"] > 1.0  # the turbulence really blew
    assert s["max_deviation_m"] < 0.5
    assert max(s["position_rmse_m"]) < 0.2


@pytest.mark.parametrize("vehicle", ["paper_params", "x500_params"])
def test_rejects_3_m_s_gust_and_returns(vehicle, request):
    params = request.getfixturevalue(vehicle)
    res, s = hover_gust_run(params=params, duration_s=40.0, seed=4, gust_m_s=3.0, w20_m_s=0.0)
    gust_t = s["gust_t_s"]
    dev = np.linalg.norm(res.pos_ned - res.ref_pos_ned, axis=1)
    during = (res.t_s > gust_t) & (res.t_s < gust_t + 4.0)
    assert dev[during].max() > 0.01  # the gust pushed it
    assert dev[during].max() < 0.5
    assert dev[res.t_s > gust_t + 10.0].max() < 0.05  # and it came back


def test_position_step_settles_without_overshooting_much(paper_params):
    ctrl = build_controller("pid", NominalModel.from_params(paper_params))
    res = simulate(
        ctrl,
        paper_params,
        Step(end_ned=(1.0, 0.0, -5.0), t_step_s=0.5),
        duration_s=8.0,
        rng=np.random.default_rng(0),
    )
    x = res.pos_ned[:, 0]
    assert x.max() < 1.15
    assert abs(x[-1] - 1.0) < 0.02
