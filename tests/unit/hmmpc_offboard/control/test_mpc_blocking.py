"""Move blocking of `IncrementalMPC` (``MPCSpec.blocks``, docs/mpc.md#move-blocking) and
of the position loop's preview MPC (``PositionMPCConfig.preview_blocks``).

References independent of the blocked condensing: blocks of all ones against the unblocked
problem, and a blocked problem against the unblocked one with the in-block increments
pinned to zero by equal increment bounds (a dense solve of the same QP, built here).
"""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hmmpc_common.configschema import from_table
from hmmpc_common.errors import ConfigError
from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.control.mpc import IncrementalMPC, MPCSpec, condense
from hmmpc_offboard.control.position import (
    PositionMPC,
    PositionMPCConfig,
    preview_block_lengths,
)
from hmmpc_offboard.model import NominalModel, translational_model, zoh

ROOT = Path(__file__).resolve().parents[4]

_A, _B = zoh(*translational_model(), 0.02)
BLOCKS = (1, 1, 1, 2, 3, 4, 8)
N = sum(BLOCKS)
TIGHT = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 100_000, "check_termination": 1}
_KW = {
    "horizon": N,
    "Q": np.diag([8.0, 8.0, 10.0, 2.0, 2.0, 3.0]),
    "Rd": 0.2,
    "Ru": 0.5,
    "u_min": -3.0,
    "u_max": 3.0,
    "du_max": 0.8,
    "x_min": [-np.inf] * 3 + [-2.0] * 3,
    "x_max": [np.inf] * 3 + [2.0] * 3,
    "slack_weight": 1e3,
}


def _mpc(blocks=None, **kw) -> IncrementalMPC:
    return IncrementalMPC(MPCSpec(_A, _B, blocks=blocks, **{**_KW, **kw}))


def _steps(rng, count):
    """Random step data: some far from the reference (bounds bind), some close (they do
    not), with a state-reference trajectory."""
    for k in range(count):
        amp = 6.0 if k % 3 == 0 else 0.05
        x0 = rng.normal(0.0, amp, 6)
        x0[3:] = np.clip(x0[3:], -1.5, 1.5)  # inside the soft bounds (ADMM is slow outside)
        up = rng.normal(0.0, 0.3, 3)
        r = np.cumsum(rng.normal(0.0, 0.01, (N, 6)), axis=0)
        yield x0, up, r


def test_blocks_of_all_ones_are_no_blocking():
    plain, ones = _mpc(**TIGHT), _mpc((1,) * N, **TIGHT)
    qa, qb = condense(plain.spec), condense(ones.spec)
    np.testing.assert_allclose(qb.H, qa.H, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(qb.A_con, qa.A_con)
    np.testing.assert_array_equal(qb.l0, qa.l0)
    np.testing.assert_array_equal(qb.u0, qa.u0)
    statuses = set()
    for x0, up, r in _steps(np.random.default_rng(0), 12):
        # Cold: the warm starts differ (one-step shift vs the unshifted blocked moves).
        plain.reset()
        ones.reset()
        ua, ia = plain.solve(x0, up, r)
        ub, ib = ones.solve(x0, up, r)
        statuses.add(ia.status)
        assert ia.ok and ib.ok and ia.status == ib.status
        np.testing.assert_allclose(ub, ua, rtol=0, atol=1e-7)
        np.testing.assert_allclose(ones.last_input_plan, plain.last_input_plan, atol=1e-7)
    assert "unconstrained_optimum" in statuses and statuses - {"unconstrained_optimum"}


def test_blocked_plan_holds_the_input_within_blocks_and_keeps_the_bounds():
    mpc = _mpc(BLOCKS, max_iter=2000)
    starts = np.concatenate([[0], np.cumsum(BLOCKS)[:-1]])
    # The move into a block stands for the ramp between the block centres.
    L = np.array(BLOCKS, float)
    du_bound = 0.8 * np.concatenate([[1.0], 0.5 * (L[:-1] + L[1:])])
    bound_hit = move_hit = False
    for x0, up, r in _steps(np.random.default_rng(1), 30):
        u0, info = mpc.solve(x0, up, r)
        assert info.ok, info
        plan = mpc.last_input_plan
        assert plan.shape == (N, 3)
        assert np.isfinite(plan).all()
        for s, length in zip(starts, BLOCKS, strict=True):
            np.testing.assert_array_equal(plan[s : s + length], np.tile(plan[s], (length, 1)))
        # Hard bounds: the output exactly, the plan to OSQP's tolerance (scaled units x 3).
        assert np.all(np.abs(u0) <= 3.0)
        assert np.all(np.abs(u0 - np.clip(up, -3.0, 3.0)) <= 0.8 + 1e-12)
        assert np.all(np.abs(plan) <= 3.0 + 1e-2)
        moves = np.diff(np.vstack([np.clip(up, -3.0, 3.0), plan[starts]]), axis=0)
        assert np.all(np.abs(moves) <= du_bound[:, None] + 1e-2)
        bound_hit |= bool(np.any(np.abs(plan) > 3.0 - 1e-3))
        move_hit |= bool(np.any(np.abs(moves[1:]) > du_bound[1:, None] - 1e-3))
    assert bound_hit and move_hit  # the input and later-move bounds were active


def test_blocked_qp_is_the_unblocked_one_with_the_inblock_moves_pinned():
    """Blocking = the unblocked QP with zero increments inside the blocks: solved densely
    (equality-constrained KKT of the unconstrained problem) on steps where no bound binds."""
    mpc = _mpc(BLOCKS, **TIGHT)
    full = condense(MPCSpec(_A, _B, **_KW))
    starts = np.concatenate([[0], np.cumsum(BLOCKS)[:-1]])
    keep = (starts[:, None] * 3 + np.arange(3)).ravel()
    for x0, up, r in _steps(np.random.default_rng(2), 6):
        x0 *= 1e-3  # no bound binds
        u0, info = mpc.solve(x0, up * 1e-3, r * 1e-3)
        assert info.status == "unconstrained_optimum"
        v = np.concatenate([x0, up * 1e-3, np.zeros(9), np.zeros(6)])
        q = full.Mq @ v + full.MR @ (r * 1e-3).ravel()
        Hk = full.H[np.ix_(keep, keep)]
        z = np.linalg.solve(-2.0 * Hk, q[keep])
        np.testing.assert_allclose(u0, up * 1e-3 + full.scale * z[:3], rtol=0, atol=1e-10)


def test_fast_path_is_the_osqp_path_under_blocking():
    fast, slow = _mpc(BLOCKS, **TIGHT), _mpc(BLOCKS, **TIGHT)
    slow._fast = None
    never = _mpc(BLOCKS, skip_inactive=False, **TIGHT)
    shortcut = constrained = 0
    for x0, up, r in _steps(np.random.default_rng(3), 30):
        step = [*x0, *up, *([0.0] * 9), *([0.0] * 6)]
        ua, ia = fast.solve_packed_floats(step, r)
        ub, ib = slow.solve_packed_floats(step, r)
        uc, _ = never.solve_packed_floats(step, r)
        assert (ia.status, ia.iterations) == (ib.status, ib.iterations)
        np.testing.assert_allclose(ua, ub, rtol=0, atol=1e-10)
        np.testing.assert_allclose(ua, uc, rtol=0, atol=1e-6)  # OSQP's answer, tight
        if ia.status == "unconstrained_optimum":
            shortcut += 1
        else:
            constrained += 1
    assert shortcut and constrained  # both branches exercised


def test_blocked_warm_start_and_reset():
    mpc, fresh = _mpc(BLOCKS), _mpc(BLOCKS)
    x0 = np.array([6.0, -4.0, 1.0, 0.0, 0.0, 0.0])
    _, first = mpc.solve(x0, np.zeros(3), np.zeros(6))
    _, info = mpc.solve(x0, np.zeros(3), np.zeros(6))
    assert first.ok and info.ok and info.iterations < first.iterations
    mpc.reset()
    u_a, info_a = mpc.solve(x0, np.zeros(3), np.zeros(6))
    u_b, info_b = fresh.solve(x0, np.zeros(3), np.zeros(6))
    assert info_a.iterations == info_b.iterations
    np.testing.assert_allclose(u_a, u_b, atol=1e-12)
    assert mpc.last_slack.shape == (N, 3)


@pytest.mark.parametrize(
    "blocks, message",
    [
        ((1, 2), f"blocks: expected positive ints summing to horizon ({N}), got (1, 2) (sum 3)"),
        ((), f"blocks: expected positive ints summing to horizon ({N}), got ()"),
        ((0, N), f"blocks: expected positive ints summing to horizon ({N}), got (0, {N})"),
        ((1.0,) * N, "blocks: expected positive ints"),
        ((True,) * N, "blocks: expected positive ints"),
        (N, f"blocks: expected positive ints summing to horizon ({N}), got {N}"),
    ],
)
def test_spec_rejects_bad_blocks_naming_the_field_and_rule(blocks, message):
    with pytest.raises(ValueError, match="^" + re.escape(message)):
        MPCSpec(_A, _B, blocks=blocks, **_KW)


def test_spec_stores_blocks_as_a_tuple_of_ints():
    spec = MPCSpec(_A, _B, blocks=list(np.array(BLOCKS)), **_KW)
    assert spec.blocks == BLOCKS and all(type(b) is int for b in spec.blocks)
    assert MPCSpec(_A, _B, **_KW).blocks is None


# --------------------------------------------------------------------------- position loop
@pytest.mark.parametrize("horizon", [2, 5, 10, 50, 200])
@pytest.mark.parametrize("count", [1, 2, 3, 4, 6, 10, 15, 40])
def test_preview_block_lengths_are_fine_first_and_growing(horizon, count):
    blocks = preview_block_lengths(horizon, count)
    if count >= horizon:
        assert blocks is None
        return
    assert len(blocks) == count and sum(blocks) == horizon and min(blocks) >= 1
    assert blocks[: min(3, count - 1)] == (1,) * min(3, count - 1)  # the first moves fine
    assert list(blocks[:-1]) == sorted(blocks[:-1])  # then growing
    assert preview_block_lengths(horizon, 0) is None


def test_position_preview_mpc_is_blocked_by_default_and_configurable():
    model = NominalModel.from_params(load_vehicle(ROOT / "configs/vehicles/x500.toml"))
    cfg = PositionMPCConfig(tilt_max_rad=None, preview_horizon=50)
    assert PositionMPC(model, cfg).preview_mpc.spec.blocks == preview_block_lengths(50, 10)
    plain = PositionMPC(model, replace(cfg, preview_blocks=0)).preview_mpc
    assert plain.spec.blocks is None
    assert PositionMPC(model, replace(cfg, preview_horizon=0)).preview_mpc is None
    assert from_table(PositionMPCConfig, {"preview_blocks": 8}).preview_blocks == 8
    with pytest.raises(ConfigError, match="preview_blocks"):
        from_table(PositionMPCConfig, {"preview_blocks": -1})
