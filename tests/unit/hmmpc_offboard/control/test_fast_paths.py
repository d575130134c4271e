"""The per-tick entry points answer exactly what the general ones do: `IncrementalMPC.solve_packed`
vs `IncrementalMPC.solve`, `PrestabilisedMPC.solve_error` vs `PrestabilisedMPC.solve`."""

import numpy as np
import pytest

from hmmpc_offboard.control.attitude import AngleLoop, AngleLoopConfig
from hmmpc_offboard.control.rate import RateMPC
from hmmpc_offboard.model import NominalModel


def test_solve_packed_is_solve(paper_params):
    a = RateMPC(NominalModel.from_params(paper_params)).mpc
    b = RateMPC(NominalModel.from_params(paper_params)).mpc
    rng = np.random.default_rng(0)
    for k in range(300):
        amp = 5.0 if k % 20 < 4 else 0.3  # some steps with active bounds (OSQP runs)
        x0, x_ref, w = rng.normal(0, amp, 6), rng.normal(0, amp, 6), rng.normal(0, 0.01, 6)
        u_prev = rng.normal(0, 0.05, 3)
        ua, ia = a.solve(x0, u_prev, x_ref, x_ref[3:], affine=w)
        ub, ib = b.solve_packed([*x0, *u_prev, *x_ref, *x_ref[3:], *w])
        assert (ia.status, ia.ok, ia.iterations) == (ib.status, ib.ok, ib.iterations)
        if ua is None:
            assert ub is None
        else:
            np.testing.assert_array_equal(ua, ub)
    with pytest.raises(ValueError):
        b.solve_packed([0.0] * 5)


def test_packed_non_finite_step_is_refused(paper_params):
    mpc = RateMPC(NominalModel.from_params(paper_params)).mpc
    u, info = mpc.solve_packed([np.nan] + [0.0] * 23)
    assert u is None and info.status == "non_finite"


def test_solve_error_is_solve():
    loop_a = AngleLoop(
        AngleLoopConfig(accel_max_rad_s2=(30.0, 30.0, 10.0), mpc_form="prestabilised"), mode="hmmpc"
    )
    loop_b = AngleLoop(
        AngleLoopConfig(accel_max_rad_s2=(30.0, 30.0, 10.0), mpc_form="prestabilised"), mode="hmmpc"
    )
    a, b = loop_a.mpc, loop_b.mpc
    rng = np.random.default_rng(1)
    u_prev = np.zeros(3)
    for k in range(200):
        amp = 0.5 if k % 10 < 3 else 0.02
        x, x_ref, ff = rng.normal(0, amp, 6), rng.normal(0, amp, 6), rng.normal(0, 0.1, 3)
        ua, ia = a.solve(x, x_ref, ff, u_prev)
        ub, ib = b.solve_error(x - x_ref, ff, u_prev)
        assert (ia.status, ia.ok, ia.iterations) == (ib.status, ib.ok, ib.iterations)
        if ua is None:
            assert ub is None
        else:
            np.testing.assert_array_equal(ua, ub)
            u_prev = ua
