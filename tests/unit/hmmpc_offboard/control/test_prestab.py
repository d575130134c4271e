"""Pre-stabilised MPC: equals its law when unconstrained, respects limits when not."""

import numpy as np
import pytest

from hmmpc_offboard.control.hinf import lqr
from hmmpc_offboard.control.prestab import PrestabilisedMPC
from hmmpc_offboard.model import zoh


@pytest.fixture
def plant():
    a = np.array([[0.0, 1.0], [0.0, 0.0]])
    b = np.array([[0.0], [1.0]])
    ad, bd = zoh(a, b, 0.02)
    q, r = np.diag([10.0, 1.0]), np.array([[0.1]])
    k, x = lqr(ad, bd, q, r, dt_s=0.02)
    return ad, bd, k, x, r


def test_unconstrained_equals_the_law(plant):
    ad, bd, k, x, r = plant
    mpc = PrestabilisedMPC(ad, bd, k, x, r, horizon=10, u_min=[-100.0], u_max=[100.0])
    x0 = np.array([0.3, -0.2])
    u, info = mpc.solve(x0, np.zeros(2), np.zeros(1), np.zeros(1))
    assert info.ok
    assert u == pytest.approx(-k @ x0, abs=1e-12)


def test_active_bounds_hold_in_closed_loop_and_qp_is_used(plant):
    ad, bd, k, x, r = plant
    mpc = PrestabilisedMPC(
        ad, bd, k, x, r, horizon=15, u_min=[-1.0], u_max=[1.0], du_max=[0.2], max_iter=500
    )
    state = np.array([5.0, 0.0])
    u_prev = np.zeros(1)
    statuses = set()
    for _ in range(600):
        u, info = mpc.solve(state, np.zeros(2), np.zeros(1), u_prev)
        assert u is not None
        statuses.add(info.status)
        assert -1.0 - 1e-9 <= u[0] <= 1.0 + 1e-9
        assert abs(u[0] - u_prev[0]) <= 0.2 + 1e-3
        state = ad @ state + bd @ u
        u_prev = u
    assert "solved" in statuses or "solved_inaccurate" in statuses
    assert np.abs(state).max() < 0.05  # it still converged


def test_rejects_a_non_stabilising_gain(plant):
    ad, bd, _, x, r = plant
    with pytest.raises(ValueError, match="does not stabilise"):
        PrestabilisedMPC(ad, bd, np.zeros((1, 2)), x, r, horizon=5, u_min=[-1.0], u_max=[1.0])
