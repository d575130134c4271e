"""The MPCs' folded fast path (one precomputed matrix: the unconstrained optimum and every
constraint row at once) against their general path (``_fast = None``) on random steps where
bounds bind part of the time: the same statuses and solver iterations, inputs to rounding."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.attitude import AngleLoop, AngleLoopConfig
from hmmpc_offboard.control.position import PositionMPC
from hmmpc_offboard.control.rate import RateMPC
from hmmpc_offboard.model import NominalModel

ROOT = Path(__file__).resolve().parents[4]
MODEL = NominalModel.from_params(load_vehicle(ROOT / "configs/vehicles/paper_quad.toml"))
STEPS = 300


def _compare(fast, slow, gen, call) -> tuple[int, int]:
    """(shortcut steps, constrained steps); asserts equal statuses and inputs within 1e-10."""
    rng = np.random.default_rng(0)
    shortcut = constrained = 0
    for k in range(STEPS):
        args = gen(rng, k)
        ua, ia = call(fast, args)
        ub, ib = call(slow, args)
        assert (ia.status, ia.ok, ia.iterations) == (ib.status, ib.ok, ib.iterations), (k, ia, ib)
        if ua is None:
            assert ub is None
            continue
        np.testing.assert_allclose(np.asarray(ua), np.asarray(ub), rtol=0, atol=1e-10)
        if ia.status in ("unconstrained_optimum", "law_feasible"):
            shortcut += 1
        else:
            constrained += 1
    return shortcut, constrained


def _gen_rate(rng, k):
    amp = 3.0 if k % 25 < 5 else 0.2
    x0, xr, w = rng.normal(0, amp, 6), rng.normal(0, amp, 6), rng.normal(0, 0.01, 6)
    up = rng.normal(0, 0.05, 3) * (1e3 if k % 50 == 7 else 1.0)  # sometimes outside bounds
    return [*x0, *up, *xr, *xr[3:], *w]


def test_rate_mpc_fast_path_is_the_general_path():
    fast, slow = RateMPC(MODEL).mpc, RateMPC(MODEL).mpc
    slow._fast = None
    shortcut, constrained = _compare(fast, slow, _gen_rate, lambda m, s: m.solve_packed_floats(s))
    assert shortcut > 0 and constrained > 0  # both branches exercised


def test_position_mpc_fast_path_is_the_general_path():
    fast, slow = PositionMPC(MODEL).mpc, PositionMPC(MODEL).mpc
    slow._fast = None
    n = fast.horizon

    def gen(rng, k):
        amp = 4.0 if k % 25 < 5 else 0.3
        x0 = rng.normal(0, amp, 6)
        r = rng.normal(0, amp, (n + 1, 6)) * 0.1 + x0 * 0.9
        w = rng.normal(0, 0.01, 6)
        return [*x0, *rng.normal(0, 0.3, 3), 0, 0, 0, 0, 0, 0, *rng.normal(0, 0.3, 3), *w], r

    shortcut, constrained = _compare(
        fast, slow, gen, lambda m, a: m.solve_packed_floats(a[0], a[1])
    )
    assert shortcut > 0 and constrained > 0


@pytest.mark.parametrize("form", ["terminal_cost"])
def test_angle_mpc_fast_path_is_the_general_path(form):
    fast = AngleLoop(AngleLoopConfig(mpc_form=form), mode="mpc").mpc
    slow = AngleLoop(AngleLoopConfig(mpc_form=form), mode="mpc").mpc
    slow._fast = None

    def gen(rng, k):
        amp = 1.0 if k % 25 < 5 else 0.05
        x0, xr = rng.normal(0, amp, 6), rng.normal(0, amp, 6)
        return [*x0, *rng.normal(0, 0.3, 3), *xr, *xr[3:], 0, 0, 0, 0, 0, 0]

    shortcut, _ = _compare(fast, slow, gen, lambda m, s: m.solve_packed(s))
    assert shortcut > 0


def test_prestabilised_packed_solve_is_solve_error():
    cfg = AngleLoopConfig(accel_max_rad_s2=(30.0, 30.0, 10.0), mpc_form="prestabilised")
    a, b = AngleLoop(cfg, mode="hmmpc").mpc, AngleLoop(cfg, mode="hmmpc").mpc

    def gen(rng, k):
        amp = 0.5 if k % 10 < 3 else 0.02
        return [*rng.normal(0, amp, 6), *rng.normal(0, 0.1, 3), *rng.normal(0, 0.3, 3)]

    def call(m, p):
        if m is a:
            return m.solve_packed(p)
        return m.solve_error(np.array(p[:6]), np.array(p[6:9]), np.array(p[9:]))

    shortcut, constrained = _compare(a, b, gen, call)
    assert shortcut > 0 and constrained > 0
