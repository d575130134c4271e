"""Tests of `hmmpc_offboard.control.mpc.IncrementalMPC` (condensed delta-u MPC over OSQP).

The references are independent of the module: the unconstrained optimum is the stacked
least-squares problem built here by simulating the model, and the LQR gain comes from
scipy's DARE.
"""

from __future__ import annotations

import dataclasses
import itertools
import re

import numpy as np
import pytest
import scipy.linalg as sla

from hmmpc_offboard.control.mpc import IncrementalMPC, MPCSpec, condense
from hmmpc_offboard.types import SolveInfo

DT = 0.1
A_DI = np.array([[1.0, DT], [0.0, 1.0]])
B_DI = np.array([[0.5 * DT * DT], [DT]])
TIGHT = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 100_000, "check_termination": 1}


def _sqrt_psd(M: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(M)
    return (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T


def _closed_form_u0(A, B, N, Q, Rd, Ru, P, x0, u_prev, r, u_ref, w):
    """First input of the unconstrained problem, by stacked least squares over delta-u.

    The prediction is built by simulating the model (not from the module's matrices):
    residual(dU) = F dU - b is affine, so its columns are unit-increment responses.
    """
    m = B.shape[1]

    def residual(dU: np.ndarray) -> np.ndarray:
        x, u, out = x0.copy(), u_prev.copy(), []
        sq, sp, srd, sru = _sqrt_psd(Q), _sqrt_psd(P), _sqrt_psd(Rd), _sqrt_psd(Ru)
        for k in range(N):
            du = dU[k * m : (k + 1) * m]
            u = u + du
            out += [srd @ du, sru @ (u - u_ref[k])]
            x = A @ x + B @ u + w
            out.append((sp if k == N - 1 else sq) @ (x - r[k]))
        return np.concatenate(out)

    base = residual(np.zeros(N * m))
    F = np.column_stack([residual(e) - base for e in np.eye(N * m)])
    dU = np.linalg.lstsq(F, -base, rcond=None)[0]
    return u_prev + dU[:m]


def _random_system(seed: int = 3):
    rng = np.random.default_rng(seed)
    A = np.eye(3) + 0.1 * rng.standard_normal((3, 3))
    B = 0.2 * rng.standard_normal((3, 2))
    M = rng.standard_normal((3, 3))
    Q = M @ M.T + 0.1 * np.eye(3)
    return A, B, Q


# --------------------------------------------------------------------------- unconstrained
@pytest.mark.parametrize("system", ["double_integrator", "random_3x2"])
def test_unconstrained_matches_closed_form(system):
    if system == "double_integrator":
        A, B, Q = A_DI, B_DI, np.diag([2.0, 0.3])
        x0, u_prev = np.array([1.5, -0.4]), np.array([0.2])
        w = np.array([0.0, -0.05])  # gravity-like affine term
    else:
        A, B, Q = _random_system()
        x0, u_prev = np.array([0.7, -0.3, 0.5]), np.array([0.1, -0.2])
        w = np.array([0.01, 0.0, -0.02])
    n, m = B.shape
    N = 8
    Rd = 0.5 * np.eye(m)
    Ru = 0.05 * np.eye(m)
    P = 3.0 * Q
    rng = np.random.default_rng(0)
    r_traj = rng.uniform(-0.5, 0.5, (N, n))
    u_ref = rng.uniform(-0.1, 0.1, m)
    mpc = IncrementalMPC(
        MPCSpec(
            A,
            B,
            horizon=N,
            Q=Q,
            Rd=Rd,
            Ru=Ru,
            P=P,
            u_min=-1e3,
            u_max=1e3,
            affine=w,
            skip_inactive=False,
            **TIGHT,
        )
    )
    expected = _closed_form_u0(A, B, N, Q, Rd, Ru, P, x0, u_prev, r_traj, [u_ref] * N, w)
    shortcut = IncrementalMPC(
        MPCSpec(A, B, horizon=N, Q=Q, Rd=Rd, Ru=Ru, P=P, u_min=-1e3, u_max=1e3, affine=w, **TIGHT)
    )
    u_short, info_short = shortcut.solve(x0, u_prev, r_traj, u_ref)
    assert info_short.status == "unconstrained_optimum"
    assert u_short == pytest.approx(expected, abs=1e-9)

    u0, info = mpc.solve(x0, u_prev, r_traj, u_ref)
    assert info.ok and info.status == "solved"
    np.testing.assert_allclose(u0, expected, atol=1e-4, rtol=0)

    # Constant reference, and the closed-form gain of the module itself.
    r = r_traj[0]
    expected_c = _closed_form_u0(A, B, N, Q, Rd, Ru, P, x0, u_prev, [r] * N, [u_ref] * N, w)
    u0c, info = mpc.solve(x0, u_prev, r, u_ref)
    np.testing.assert_allclose(u0c, expected_c, atol=1e-4, rtol=0)
    g = mpc.unconstrained_gain()
    u_gain = g.Kx @ x0 + g.Ku @ u_prev + g.Kr @ r + g.Kuref @ u_ref + g.Kw @ w
    np.testing.assert_allclose(u_gain, expected_c, atol=1e-9, rtol=0)


def test_reference_shapes_are_equivalent():
    mpc = IncrementalMPC(
        MPCSpec(A_DI, B_DI, horizon=6, Q=np.diag([1.0, 0.1]), Rd=0.1, **_di_bounds())
    )
    x0, up, r = np.array([1.0, 0.0]), np.zeros(1), np.array([0.2, 0.0])
    u_a, _ = mpc.solve(x0, up, r)
    mpc.reset()
    u_b, _ = mpc.solve(x0, up, np.tile(r, (6, 1)))
    mpc.reset()
    u_c, _ = mpc.solve(x0, up, np.tile(r, (7, 1)))
    np.testing.assert_allclose(u_b, u_a, atol=1e-9)
    np.testing.assert_allclose(u_c, u_a, atol=1e-9)
    with pytest.raises(ValueError, match="x_ref"):
        mpc.solve(x0, up, np.zeros((5, 2)))
    with pytest.raises(ValueError, match="x0"):
        mpc.solve(np.zeros(3), up, r)


# --------------------------------------------------------------------------- LQR limit
def test_first_move_is_lqr_with_dare_terminal_cost():
    Q, R = np.diag([1.0, 0.1]), np.array([[0.1]])
    X = sla.solve_discrete_are(A_DI, B_DI, Q, R)
    K = np.linalg.solve(R + B_DI.T @ X @ B_DI, B_DI.T @ X @ A_DI)
    x0 = np.array([1.0, 0.5])
    for N in (1, 5, 30):
        mpc = IncrementalMPC(MPCSpec(A_DI, B_DI, horizon=N, Q=Q, Rd=0.0, Ru=R, P=X, u_min=-np.inf,
                                     u_max=np.inf, **TIGHT))  # fmt: skip
        g = mpc.unconstrained_gain()
        # Exact tail cost: the first move is the LQR law for every horizon and u_prev.
        np.testing.assert_allclose(g.Kx, -K, atol=1e-8)
        np.testing.assert_allclose(g.Ku, 0.0, atol=1e-8)
        u0, info = mpc.solve(x0, np.array([0.3]), np.zeros(2))
        assert info.ok
        np.testing.assert_allclose(u0, -K @ x0, atol=1e-4)

    # With P = Q instead, the receding-horizon gain converges to LQR as N grows.
    errs = []
    for N in (3, 10, 40, 120):
        mpc = IncrementalMPC(MPCSpec(A_DI, B_DI, horizon=N, Q=Q, Rd=0.0, Ru=R, u_min=-1, u_max=1))
        errs.append(np.abs(mpc.unconstrained_gain().Kx + K).max())
    assert all(b < a for a, b in itertools.pairwise(errs))
    assert errs[-1] < 1e-3 * np.abs(K).max()


# --------------------------------------------------------------------------- constraints
def _di_bounds(**kw):
    out = {"u_min": -1.0, "u_max": 1.0, "du_max": 0.3, "x_min": [-np.inf, -2.0],
           "x_max": [np.inf, 2.0]}  # fmt: skip
    out.update(kw)
    return out


def _closed_loop(mpc, x0, steps, *, fallback_du=0.3):
    x, up = np.asarray(x0, float), np.zeros(mpc.n_u)
    xs, us, slacks, infos = [x], [], [], []
    for _ in range(steps):
        u, info = mpc.solve(x, up, np.zeros(mpc.n_x))
        infos.append(info)
        slacks.append(mpc.last_slack.max() if u is not None else np.nan)
        if u is None:  # stand-in fallback: brake at the increment limit
            u = np.clip(up - fallback_du * np.sign(x[1]), -1.0, 1.0)
        x = A_DI @ x + B_DI @ u
        xs.append(x)
        us.append(u)
        up = u
    return np.array(xs), np.array(us), np.array(slacks), infos


def test_closed_loop_respects_hard_and_feasible_soft_bounds():
    mpc = IncrementalMPC(MPCSpec(A_DI, B_DI, horizon=20, Q=np.diag([1.0, 0.1]), Rd=1.0,
                                 max_iter=500, **_di_bounds()))  # fmt: skip
    xs, us, slacks, infos = _closed_loop(mpc, [10.0, 0.0], 150)
    assert all(i.ok for i in infos), {i.status for i in infos}
    # Hard bounds are exact (the output clip removes the solver's tolerance).
    assert np.abs(us).max() <= 1.0
    assert np.abs(np.diff(np.concatenate([[0.0], us[:, 0]]))).max() <= 0.3 + 1e-12
    # The soft velocity bound is feasible here and held to the solver tolerance.
    assert np.abs(xs[:, 1]).max() <= 2.0 + 1e-3
    assert np.abs(xs[:, 1]).max() >= 1.99  # it is actually active (cruise at the bound)
    # Slack is zero wherever the bound is inactive.
    inactive = np.abs(xs[:-1, 1]) < 1.9
    assert slacks[inactive].max() < 1e-6
    # And the regulation finishes.
    assert np.abs(xs[-1]).max() < 1e-3


def test_soft_bound_violated_not_infeasible_when_impossible():
    # v0 = 2.5 > v_max = 2 with |a| <= 1 and |da| <= 0.3 per step: x_1..x_5 must violate.
    # With the default slack_weight 1e4, OSQP needs > 2e4 iterations for this cold start
    # (the violated rows' multipliers are ~rho); 1e3 still exceeds the hard problem's
    # multipliers here (max ~460 in the feasible run) and solves in ~1.4e3.
    mpc = IncrementalMPC(MPCSpec(A_DI, B_DI, horizon=20, Q=np.diag([1.0, 0.1]), Rd=1.0,
                                 slack_weight=1e3, max_iter=3000, **_di_bounds()))  # fmt: skip
    u0, info = mpc.solve(np.array([0.0, 2.5]), np.zeros(1), np.zeros(2))
    assert info.ok and info.status in ("solved", "solved_inaccurate")
    np.testing.assert_allclose(u0, [-0.3], atol=1e-6)  # brake as hard as allowed
    eps = mpc.last_slack[:, 0]
    # Unavoidable violations of the predicted braking ramp, then back within bounds.
    v_pred = 2.5 + DT * np.cumsum(np.clip(-0.3 * np.arange(1, 21), -1.0, 0.0))
    # The exact QP (dense interior-point solve) has 0.47, 0.41, 0.32, 0.22. OSQP's relative
    # primal tolerance scales with the slack rows' activity (rho * eps), so the slacks are
    # only good to about 1e-2 here, and the plan tail to about 3e-2.
    assert eps[0] == pytest.approx(v_pred[0] - 2.0, abs=1e-2)
    np.testing.assert_allclose(eps[1:4], v_pred[1:4] - 2.0, atol=3e-2)
    assert eps[8:].max() < 1e-3

    xs, _, _, infos = _closed_loop(mpc, [0.0, 2.5], 60)
    statuses = {i.status for i in infos}
    assert "primal_infeasible" not in statuses and "infeasible" not in statuses
    assert xs[:, 1].max() == pytest.approx(2.5)
    assert np.all(np.diff(xs[:8, 1]) < 0.0)  # braking from the first step
    assert np.abs(xs[20:, 1]).max() <= 2.0 + 1e-3


def test_shared_slack_mode_also_holds_the_bound():
    mpc = IncrementalMPC(MPCSpec(A_DI, B_DI, horizon=20, Q=np.diag([1.0, 0.1]), Rd=1.0,
                                 slack_mode="shared", max_iter=500, **_di_bounds()))  # fmt: skip
    xs, _, _, infos = _closed_loop(mpc, [10.0, 0.0], 120)
    assert sum(not i.ok for i in infos) == 0
    assert np.abs(xs[:, 1]).max() <= 2.0 + 1e-3
    assert mpc.last_slack.shape == (1, 1)


def test_u_prev_outside_bounds_is_clipped_not_infeasible():
    mpc = IncrementalMPC(
        MPCSpec(A_DI, B_DI, horizon=10, Q=np.diag([1.0, 0.1]), Rd=1.0, **_di_bounds())
    )
    u0, info = mpc.solve(np.array([1.0, 0.0]), np.array([5.0]), np.zeros(2))
    assert info.ok
    assert -1.0 <= u0[0] <= 1.0 and u0[0] >= 1.0 - 0.3


# --------------------------------------------------------------------------- failures
def test_iteration_cap_returns_none_with_status():
    mpc = IncrementalMPC(MPCSpec(A_DI, B_DI, horizon=20, Q=np.diag([1.0, 0.1]), Rd=1.0, max_iter=1,
                                 check_termination=1, **_di_bounds()))  # fmt: skip
    u0, info = mpc.solve(np.array([10.0, 0.0]), np.zeros(1), np.zeros(2))
    assert u0 is None
    assert isinstance(info, SolveInfo) and not info.ok
    assert info.status == "max_iter_reached" and info.iterations == 1
    assert np.isnan(mpc.last_slack).all() and np.isnan(mpc.last_input_plan).all()


def test_time_limit_returns_none_with_status():
    mpc = IncrementalMPC(MPCSpec(A_DI, B_DI, horizon=20, Q=np.diag([1.0, 0.1]), Rd=1.0,
                                 time_limit_s=1e-9, max_iter=100_000, **_di_bounds()))  # fmt: skip
    u0, info = mpc.solve(np.array([10.0, 0.0]), np.zeros(1), np.zeros(2))
    assert u0 is None and not info.ok
    assert info.status == "time_limit_reached"


@pytest.mark.parametrize(
    "x0, u_prev, x_ref",
    [
        ([np.nan, 0.0], [0.0], [0.0, 0.0]),
        ([0.0, np.inf], [0.0], [0.0, 0.0]),
        ([0.0, 0.0], [np.nan], [0.0, 0.0]),
        ([0.0, 0.0], [0.0], [0.0, np.nan]),
        ([0.0, 0.0], [0.0], np.full((11, 2), np.inf)),
    ],
)
def test_non_finite_inputs_skip_the_solver(x0, u_prev, x_ref):
    mpc = IncrementalMPC(MPCSpec(A_DI, B_DI, horizon=10, Q=np.eye(2), Rd=1.0, **_di_bounds()))
    u0, info = mpc.solve(np.array(x0), np.array(u_prev), np.array(x_ref))
    assert u0 is None
    assert info == SolveInfo(status="non_finite", ok=False)
    # The controller still works on the next, finite step.
    u0, info = mpc.solve(np.array([1.0, 0.0]), np.zeros(1), np.zeros(2))
    assert info.ok and u0 is not None


# --------------------------------------------------------------------------- warm start
def _angle_loop(**kw):
    dt, tau = 0.01, 0.05
    a = np.array([[1.0, dt], [0.0, 1.0 - dt / tau]])
    b = np.array([[0.0], [dt / tau]])
    A, B = np.kron(np.eye(3), a), np.kron(np.eye(3), b)
    Q = np.kron(np.eye(3), np.diag([40.0, 1.0]))
    Rd, Ru = 0.05 * np.eye(3), 0.01 * np.eye(3)
    P = sla.solve_discrete_are(A, B, Q, Ru + Rd)
    return A, B, IncrementalMPC(MPCSpec(A, B, horizon=10, Q=Q, Rd=Rd, Ru=Ru, P=P, u_min=-4.0,
                                        u_max=4.0, du_max=1.0, x_min=np.tile([-0.6, -3.5], 3),
                                        x_max=np.tile([0.6, 3.5], 3), **kw))  # fmt: skip


def _angle_loop_iterations(mpc, A, B, steps=600):
    rng = np.random.default_rng(1)
    x, up, r, its = np.zeros(6), np.zeros(3), np.zeros(6), []
    for k in range(steps):
        if k % 100 == 0:
            r = np.zeros(6)
            r[::2] = rng.uniform(-0.5, 0.5, 3)
        u, info = mpc.solve(x, up, r)
        its.append(info.iterations)
        u = np.clip(up, -4, 4) if u is None else u
        x = A @ x + B @ u
        x[1::2] += 0.05 * rng.standard_normal(3)
        up = u
    return np.array(its)


def test_warm_start_reduces_iterations():
    A, B, warm = _angle_loop(check_termination=1)
    _, _, cold = _angle_loop(check_termination=1, warm_start=False)
    it_warm = _angle_loop_iterations(warm, A, B)
    it_cold = _angle_loop_iterations(cold, A, B)
    print(f"mean OSQP iterations: warm {it_warm.mean():.1f}, cold {it_cold.mean():.1f}")
    assert it_warm.mean() < 0.6 * it_cold.mean()


def test_reset_drops_the_warm_start():
    A, _, mpc = _angle_loop(check_termination=1)
    _, _, fresh = _angle_loop(check_termination=1)
    x0, r = np.array([0.3, 0.0, -0.2, 0.1, 0.0, 0.0]), np.zeros(6)
    mpc.solve(x0, np.zeros(3), r)
    mpc.solve(A @ x0, np.zeros(3), r)
    mpc.reset()
    u_a, info_a = mpc.solve(x0, np.zeros(3), r)
    u_b, info_b = fresh.solve(x0, np.zeros(3), r)
    assert info_a.iterations == info_b.iterations
    np.testing.assert_allclose(u_a, u_b, atol=1e-12)


# --------------------------------------------------------------------------- validation
def test_properties():
    _, _, mpc = _angle_loop()
    assert (mpc.n_x, mpc.n_u, mpc.horizon) == (6, 3, 10)
    np.testing.assert_array_equal(mpc.soft_states, np.arange(6))
    assert mpc.last_slack.shape == (10, 6)


@pytest.mark.parametrize(
    "override, name",
    [
        ({"horizon": 0}, "horizon"),
        ({"horizon": 2.5}, "horizon"),
        ({"u_min": 2.0}, "u_min"),
        ({"Q": np.diag([1.0, -1.0])}, "Q"),
        ({"Q": np.array([[1.0, 0.5], [0.0, 1.0]])}, "Q"),
        ({"P": -np.eye(2)}, "P"),
        ({"Rd": -1.0}, "Rd"),
        ({"Ru": np.eye(2)}, "Ru"),
        ({"B": np.ones((3, 1))}, "A"),
        ({"A": np.full((2, 2), np.nan)}, "A"),
        ({"du_max": 0.0}, "du_max"),
        ({"x_min": [0.0, 3.0], "x_max": [1.0, 2.0]}, "x_min"),
        ({"x_min": [0.0]}, "x_min"),
        ({"slack_weight": 0.0, "x_max": [np.inf, 1.0]}, "slack_weight"),
        ({"affine": [0.0, np.nan]}, "affine"),
        ({"slack_mode": "sometimes"}, "slack_mode"),
        ({"max_iter": 0}, "max_iter"),
        ({"Q": np.zeros((2, 2)), "Rd": 0.0}, "Rd/Ru"),
    ],
)
def test_invalid_arguments_raise_value_error_naming_them(override, name):
    kw = {"A": A_DI, "B": B_DI, "horizon": 5, "Q": np.eye(2), "Rd": 1.0, "u_min": -1.0,
          "u_max": 1.0}  # fmt: skip
    kw.update(override)
    A, B = kw.pop("A"), kw.pop("B")
    with pytest.raises(ValueError, match=name):
        IncrementalMPC(MPCSpec(A, B, **kw))


def test_skip_inactive_returns_the_qp_solution_and_osqp_runs_when_limits_bind():
    """The unconstrained-optimum shortcut is exact when no limit binds and steps aside when
    one does (same closed loop as always calling OSQP with tight tolerances)."""
    a = np.array([[1.0, 0.02], [0.0, 1.0]])
    b = np.array([[0.0002], [0.02]])
    kw = dict(
        horizon=12,
        Q=np.diag([10.0, 1.0]),
        Rd=np.array([[0.01]]),
        Ru=np.array([[0.1]]),
        u_min=[-2.0],
        u_max=[2.0],
        du_max=[0.5],
        eps_abs=1e-9,
        eps_rel=1e-9,
        max_iter=20000,
    )
    fast = IncrementalMPC(MPCSpec(a, b, **kw))
    slow = IncrementalMPC(MPCSpec(a, b, skip_inactive=False, **kw))
    statuses = set()
    for x0 in ([0.01, 0.0], [0.05, -0.02], [3.0, 0.0]):
        u_f, info_f = fast.solve(np.array(x0), np.zeros(1), np.zeros(2))
        u_s, info_s = slow.solve(np.array(x0), np.zeros(1), np.zeros(2))
        fast.reset()
        slow.reset()
        statuses.add(info_f.status)
        assert info_f.ok and info_s.ok
        assert u_f == pytest.approx(u_s, abs=1e-6)
    assert "unconstrained_optimum" in statuses  # small errors: no limit binds
    assert statuses - {"unconstrained_optimum"}  # 3 m error: the du limit binds, OSQP ran


# --------------------------------------------------------------------------- spec
_SPEC_KW = {"horizon": 5, "Q": np.eye(2), "Rd": 1.0, "u_min": -1.0, "u_max": 1.0}


@pytest.mark.parametrize(
    "override, message",
    [
        ({"horizon": 0}, "horizon: must be >= 1, got 0"),
        ({"horizon": True}, "horizon: expected an int"),
        ({"max_iter": 0}, "max_iter: must be >= 1, got 0"),
        ({"check_termination": 0}, "check_termination: must be >= 1, got 0"),
        ({"time_limit_s": -1.0}, "time_limit_s: must be >= 0, got -1.0"),
        ({"du_max": -0.1}, "du_max: must be > 0"),
        ({"u_min": 2.0}, "u_min: exceeds u_max"),
        ({"x_min": [0.0, 3.0], "x_max": [1.0, 2.0]}, "x_min: exceeds x_max"),
        ({"x_min": [0.0]}, "x_min: expected shape (2,), got (1,)"),
        ({"eps_abs": 0.0, "eps_rel": 0.0}, "eps_abs/eps_rel: must be >= 0 and not both zero"),
        ({"slack_mode": "sometimes"}, "slack_mode: expected 'per_step' or 'shared'"),
        ({"slack_weight": 0.0, "x_max": [np.inf, 1.0]}, "slack_weight: must be > 0"),
        ({"slack_quad_weight": -1.0, "x_max": [np.inf, 1.0]}, "slack_quad_weight: must be >= 0"),
        ({"Q": np.diag([1.0, -1.0])}, "Q: not positive semi-definite"),
        ({"Rd": [1.0, 2.0]}, "Rd: expected 1 diagonal entries, got 2"),
        ({"affine": [0.0, np.nan]}, "affine: non-finite entries"),
    ],
)
def test_spec_rejects_a_bad_value_naming_the_field_and_range(override, message):
    kw = {**_SPEC_KW, **override}
    with pytest.raises(ValueError, match="^" + re.escape(message)):
        MPCSpec(A_DI, B_DI, **kw)


def test_spec_is_frozen_normalised_and_owns_its_arrays():
    u_max = np.array([1.0])
    spec = MPCSpec(A_DI, B_DI, horizon=4, Q=[1.0, 0.1], Rd=0.5, u_min=-1.0, u_max=u_max,
                   x_max=[np.inf, 2.0], slack_weight=100.0)  # fmt: skip
    np.testing.assert_array_equal(spec.Q, np.diag([1.0, 0.1]))
    np.testing.assert_array_equal(spec.P, spec.Q)  # default terminal weight
    np.testing.assert_array_equal(spec.Rd, [[0.5]])
    np.testing.assert_array_equal(spec.Ru, [[0.0]])
    np.testing.assert_array_equal(spec.slack_quad_weight, [10.0, 10.0])  # 0.1 * rho
    np.testing.assert_array_equal(spec.affine, [0.0, 0.0])
    np.testing.assert_array_equal(spec.soft_states, [1])
    assert (spec.n_x, spec.n_u, spec.du_max, dict(spec.osqp_settings)) == (2, 1, None, {})
    with pytest.raises(dataclasses.FrozenInstanceError):
        spec.horizon = 5
    with pytest.raises(ValueError, match="read-only"):
        spec.u_max[0] = 2.0
    u_max[0] = 3.0  # the caller's array is copied, not aliased, and stays writable
    assert spec.u_max[0] == 1.0


def test_condense_reports_a_singular_hessian():
    spec = MPCSpec(A_DI, B_DI, **{**_SPEC_KW, "Q": np.zeros((2, 2)), "Rd": 0.0})
    with pytest.raises(ValueError, match=r"^Rd/Ru: condensed Hessian is singular"):
        condense(spec)


# --------------------------------------------------------------------------- condensing
def _rollout(A, B, x0, u_prev, w, dU):
    """States x_1..x_N and inputs u_0..u_{N-1} by simulating the incremental model."""
    m = B.shape[1]
    x, u, xs, us = x0.copy(), u_prev.copy(), [], []
    for du in dU.reshape(-1, m):
        u = u + du
        x = A @ x + B @ u + w
        xs.append(x)
        us.append(u)
    return np.concatenate(xs), np.concatenate(us)


def _random_spec(slack_mode="per_step"):
    A, B, Q = _random_system()
    return MPCSpec(A, B, horizon=7, Q=Q, Rd=0.3 * np.eye(2), Ru=0.05 * np.eye(2), P=2.0 * Q,
                   u_min=[-1.0, -3.0], u_max=[2.0, 3.0], du_max=0.5, x_min=[-1.0, -np.inf, -2.0],
                   x_max=[1.0, np.inf, np.inf], slack_mode=slack_mode)  # fmt: skip


@pytest.mark.parametrize("slack_mode", ["per_step", "shared"])
def test_condensed_prediction_reproduces_a_simulated_rollout(slack_mode):
    spec = _random_spec(slack_mode)
    qp = condense(spec)
    n, m, N = 3, 2, spec.horizon
    rng = np.random.default_rng(5)
    for _ in range(5):
        x0, up, w = rng.normal(size=n), rng.normal(size=m), 0.1 * rng.normal(size=n)
        dU = rng.normal(size=N * m)
        X, U = _rollout(spec.A, spec.B, x0, up, w, dU)
        np.testing.assert_allclose(qp.Phi @ x0 + qp.Gu @ up + qp.Omega @ w + qp.S @ dU, X,
                                   rtol=0, atol=1e-12 * max(1.0, np.abs(X).max()))  # fmt: skip
        np.testing.assert_allclose(np.tile(up, N) + qp.T @ dU, U, rtol=0, atol=1e-12)
        np.testing.assert_allclose(qp.Gamma @ np.tile(up, N) + qp.Gamma @ (qp.T @ dU),
                                   X - qp.Phi @ x0 - qp.Omega @ w, atol=1e-12)  # fmt: skip
        # The soft rows' free response is the rollout with zero increments.
        v = np.concatenate([x0, up, np.zeros(n + m), w])
        X0, _ = _rollout(spec.A, spec.B, x0, up, w, np.zeros(N * m))
        np.testing.assert_allclose(qp.Mc @ v, X0.reshape(N, n)[:, qp.soft_states].ravel(),
                                   atol=1e-12)  # fmt: skip
    # Pure: the same spec condenses to the same arrays, which nobody can write to.
    again = condense(spec)
    for f in dataclasses.fields(qp):
        a, b = getattr(qp, f.name), getattr(again, f.name)
        if isinstance(a, np.ndarray):
            assert not a.flags.writeable
            np.testing.assert_array_equal(a, b)
    assert qp.n_var == qp.nz + qp.neps and qp.n_con == qp.A_con.shape[0]
    assert qp.neps == (N if slack_mode == "per_step" else 1) * 2


def test_condensed_cost_matches_the_simulated_cost():
    """J(D z) - J(0) = z'Hz + q'z, with q the linear term the step data maps to."""
    spec = _random_spec()
    qp = condense(spec)
    n, m, N = 3, 2, spec.horizon
    rng = np.random.default_rng(6)
    x0, up, w = rng.normal(size=n), rng.normal(size=m), 0.1 * rng.normal(size=n)
    R, Ur = rng.normal(size=(N, n)), rng.normal(size=(N, m))

    def cost(dU):
        X, U = _rollout(spec.A, spec.B, x0, up, w, dU)
        E, Eu, D = (X - R.ravel()).reshape(N, n), (U - Ur.ravel()).reshape(N, m), dU.reshape(N, m)
        J = sum(e @ (spec.P if k == N - 1 else spec.Q) @ e for k, e in enumerate(E))
        return J + sum(d @ spec.Rd @ d + e @ spec.Ru @ e for d, e in zip(D, Eu, strict=True))

    v = np.concatenate([x0, up, np.zeros(n + m), w])  # trajectory references: r, u_ref = 0
    q = qp.Mq @ v + qp.MR @ R.ravel() + qp.MUR @ Ur.ravel()
    for _ in range(5):
        z = rng.normal(size=qp.nz)
        expected = cost(np.tile(qp.scale, N) * z) - cost(np.zeros(N * m))
        assert z @ qp.H @ z + q @ z == pytest.approx(expected, rel=1e-10, abs=1e-10)
    # The unconstrained optimum of that QP.
    np.testing.assert_allclose(qp.neg_inv_2H @ q, np.linalg.solve(-2.0 * qp.H, q), atol=1e-12)
