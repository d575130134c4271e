"""Tests of hmmpc_offboard.control.hinf (reference numbers: docs/paper-notes.md#h-infinity)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.signal import cont2discrete

from hmmpc_offboard.control import hinf
from hmmpc_offboard.control.hinf import (
    HinfDesign,
    game_care,
    game_dare,
    gamma_optimal,
    hinf_norm,
    hinf_norm_sweep,
    lqr,
    synthesize,
)
from hmmpc_offboard.errors import DesignError

J = 0.0034
DT = 0.004
A = np.array([[0.0, 1.0], [0.0, 0.0]])
B = np.array([[0.0], [1.0 / J]])
Q = np.diag([100.0, 1.0])
R = np.array([[100.0]])
E_ANGLE = np.array([[1.0], [0.0]])


def _zoh(Ac: np.ndarray, Bc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n, m = Bc.shape
    Ad, Bd, *_ = cont2discrete((Ac, Bc, np.eye(n), np.zeros((n, m))), DT, method="zoh")
    return Ad, Bd


def _perf(Acl_src, Bm, E, K):
    Cz = np.vstack([sla.sqrtm(Q).real, -sla.sqrtm(R).real @ K])
    return Acl_src - Bm @ K, E, Cz, np.zeros((Cz.shape[0], E.shape[1]))


def _random_stable(rng: np.random.Generator, discrete: bool):
    n, m, p = (int(v) for v in rng.integers(1, 6, size=3))
    Am = rng.standard_normal((n, n))
    if discrete:
        Am *= rng.uniform(0.3, 0.97) / np.abs(np.linalg.eigvals(Am)).max()
    else:
        Am -= (np.linalg.eigvals(Am).real.max() + rng.uniform(0.05, 1.0)) * np.eye(n)
    Bm = rng.standard_normal((n, m))
    Cm = rng.standard_normal((p, n))
    Dm = rng.standard_normal((p, m)) * rng.integers(0, 2)
    return Am, Bm, Cm, Dm


# ---------------------------------------------------------------- continuous reference


def test_gamma_opt_matched_disturbance_is_sqrt_r():
    g = gamma_optimal(A, B, B, Q, R)
    assert g == pytest.approx(10.0, abs=1e-3)
    assert g >= 10.0  # the infimum is not attained: bisection returns a feasible level


def test_design_at_10_5_reference_numbers():
    d = synthesize(A, B, B, Q, R, gamma=10.5)
    np.testing.assert_allclose(d.K, [[3.2797, 0.58944]], rtol=5e-5)
    assert d.achieved_norm == pytest.approx(10.467, abs=5e-4)
    assert d.achieved_norm <= d.gamma
    assert d.lqr_norm == pytest.approx(14.88, abs=5e-3)
    assert d.gamma_opt == pytest.approx(10.0, abs=1e-3)
    assert d.dt_s is None
    assert np.all(d.closed_loop_poles.real < 0)
    # achieved norm cross-checked by the independent sweep
    sweep = hinf_norm_sweep(*_perf(A, B, B, d.K))
    assert sweep == pytest.approx(d.achieved_norm, rel=1e-3)
    assert sweep <= d.achieved_norm * (1 + 1e-9)


def test_game_care_solution_checks():
    g = 10.5
    X = game_care(A, B, B, Q, R, g)
    np.testing.assert_allclose(X, X.T)
    assert np.linalg.eigvalsh(X).min() > 0
    S = B @ np.linalg.solve(R, B.T) - B @ B.T / g**2
    res = A.T @ X + X @ A - X @ S @ X + Q
    assert np.linalg.norm(res) < 1e-9 * np.linalg.norm(Q)
    assert np.linalg.eigvals(A - S @ X).real.max() < 0


def test_gamma_opt_angle_row_injection():
    g = gamma_optimal(A, B, E_ANGLE, Q, R)
    assert round(g, 3) == pytest.approx(1.051)
    d = synthesize(A, B, E_ANGLE, Q, R)  # default margin 1.1
    assert d.gamma == pytest.approx(1.1 * d.gamma_opt)
    assert d.achieved_norm <= d.gamma


def test_default_margin_and_to_dict_is_json():
    d = synthesize(A, B, B, Q, R, margin=1.05)
    assert isinstance(d, HinfDesign)
    assert d.gamma == pytest.approx(1.05 * d.gamma_opt)
    assert d.gamma_opt <= d.achieved_norm <= d.gamma
    out = d.to_dict()
    text = json.dumps(out)
    back = json.loads(text)
    assert back["K"] == d.K.tolist()
    assert back["dt_s"] is None
    assert len(back["closed_loop_poles"]) == 2
    assert all(len(p) == 2 for p in back["closed_loop_poles"])
    with pytest.raises(AttributeError):
        d.gamma = 1.0  # frozen


# ---------------------------------------------------------------- failures


def test_below_gamma_opt_raises_design_error():
    with pytest.raises(DesignError, match=r"gamma=9\.9.*gamma_opt=10"):
        synthesize(A, B, B, Q, R, gamma=9.9)
    # scipy returns an indefinite X with a Hurwitz closed loop here: the PSD check must catch it
    with pytest.raises(DesignError, match="X >= 0"):
        game_care(A, B, B, Q, R, 9.99)
    with pytest.raises(DesignError, match=r"gamma=1\.05"):
        game_care(A, B, E_ANGLE, Q, R, 1.05)
    with pytest.raises(DesignError):
        game_care(A, B, B, Q, R, 1.0)  # Hamiltonian has imaginary-axis eigenvalues


def test_unstabilisable_raises_design_error():
    B0 = np.zeros((2, 1))
    with pytest.raises(DesignError):
        synthesize(A, B0, E_ANGLE, Q, R)
    with pytest.raises(DesignError):
        game_care(A, B0, E_ANGLE, Q, R, 100.0)
    with pytest.raises(DesignError):
        lqr(A, B0, Q, R)
    Ad, Bd = _zoh(A, B)
    with pytest.raises(DesignError):
        game_dare(Ad, np.zeros_like(Bd), Bd, Q, R, 100.0)


def test_zero_disturbance_channel_raises():
    with pytest.raises(DesignError, match="lqr"):
        gamma_optimal(A, B, np.zeros((2, 1)), Q, R)


@pytest.mark.parametrize(
    ("args", "name"),
    [
        ((np.zeros((2, 3)), B, B, Q, R), "A"),
        ((A, np.zeros((3, 1)), B, Q, R), "B"),
        ((A, B, np.zeros((3, 1)), Q, R), "E"),
        ((A, B, B, np.eye(3), R), "Q"),
        ((A, B, B, Q, np.eye(2)), "R"),
    ],
)
def test_bad_shapes_raise_value_error(args, name):
    with pytest.raises(ValueError, match=rf"^{name} must"):
        synthesize(*args)


def test_bad_weights_and_margin_raise_value_error():
    with pytest.raises(ValueError, match="margin"):
        synthesize(A, B, B, Q, R, margin=1.0)
    with pytest.raises(ValueError, match="Q must be symmetric"):
        synthesize(A, B, B, np.array([[1.0, 1.0], [0.0, 1.0]]), R)
    with pytest.raises(ValueError, match="R must be positive definite"):
        synthesize(A, B, B, Q, np.array([[0.0]]))
    with pytest.raises(ValueError, match="gamma"):
        game_care(A, B, B, Q, R, -1.0)
    with pytest.raises(ValueError, match="dt_s"):
        synthesize(A, B, B, Q, R, dt_s=0.0)


# ---------------------------------------------------------------- H-inf norm


@pytest.mark.parametrize("seed", range(6))
def test_hinf_norm_matches_sweep_random_continuous(seed):
    sys = _random_stable(np.random.default_rng(seed), discrete=False)
    ham = hinf_norm(*sys)
    sweep = hinf_norm_sweep(*sys)
    assert ham == pytest.approx(sweep, rel=1e-3)
    assert sweep <= ham * (1 + 2e-6)  # the sweep is a lower bound (up to tol)


@pytest.mark.parametrize("seed", range(6))
def test_hinf_norm_matches_sweep_random_discrete(seed):
    sys = _random_stable(np.random.default_rng(100 + seed), discrete=True)
    ham = hinf_norm(*sys, dt_s=0.01)
    sweep = hinf_norm_sweep(*sys, dt_s=0.01)
    assert ham == pytest.approx(sweep, rel=1e-3)
    assert sweep <= ham * (1 + 2e-6)


@pytest.mark.parametrize("zeta", [0.05, 0.002])
def test_hinf_norm_lightly_damped_second_order(zeta):
    wn = 30.0
    Am = np.array([[0.0, 1.0], [-(wn**2), -2 * zeta * wn]])
    Bm = np.array([[0.0], [wn**2]])
    Cm = np.array([[1.0, 0.0]])
    peak = 1.0 / (2 * zeta * np.sqrt(1 - zeta**2))
    assert hinf_norm(Am, Bm, Cm, None) == pytest.approx(peak, rel=1e-5)
    assert hinf_norm_sweep(Am, Bm, Cm, None, n=4000) == pytest.approx(peak, rel=1e-3)
    # a coarse plain grid that misses the resonance shows why the sweep must be dense
    w = np.geomspace(1e-2, 1e4, 200)
    coarse = max(abs(wn**2 / ((1j * x) ** 2 + 2j * zeta * wn * x + wn**2)) for x in w)
    if zeta < 0.01:
        assert coarse < 0.9 * peak


def test_tustin_map_preserves_frequency_response():
    Am, Bm, Cm, Dm = _random_stable(np.random.default_rng(7), discrete=True)
    dt = 0.02
    Ac, Bc, Cc, Dc = hinf._tustin_to_continuous(Am, Bm, Cm, Dm, dt)
    for theta in (0.1, 1.0, 2.5):
        z = np.exp(1j * theta)
        s = 1j * (2 / dt) * np.tan(theta / 2)
        Gd = Cm @ np.linalg.solve(z * np.eye(len(Am)) - Am, Bm) + Dm
        Gc = Cc @ np.linalg.solve(s * np.eye(len(Ac)) - Ac, Bc) + Dc
        np.testing.assert_allclose(Gc, Gd, rtol=1e-9, atol=1e-12)


def test_hinf_norm_rejects_unstable():
    with pytest.raises(ValueError, match="stable"):
        hinf_norm(A, B, np.eye(2), None)  # double integrator: marginally stable
    with pytest.raises(ValueError, match="stable"):
        hinf_norm(np.array([[1.2]]), [[1.0]], [[1.0]], [[0.0]], dt_s=0.01)
    with pytest.raises(ValueError, match="stable"):
        hinf_norm_sweep(np.array([[0.5]]), [[1.0]], [[1.0]], None)


# ---------------------------------------------------------------- discrete


def test_discrete_double_integrator():
    Ad, Bd = _zoh(A, B)
    g_c = gamma_optimal(A, B, B, Q, R)
    g_d = gamma_optimal(Ad, Bd, Bd, Q, R, dt_s=DT)
    assert abs(g_d / g_c - 1) < 0.05
    d = synthesize(Ad, Bd, Bd, Q, R, dt_s=DT)
    assert d.dt_s == DT
    assert np.abs(np.linalg.eigvals(Ad - Bd @ d.K)).max() < 1.0
    assert np.abs(d.closed_loop_poles).max() < 1.0
    assert d.achieved_norm <= d.gamma
    W = d.gamma**2 * np.eye(1) - Bd.T @ d.X @ Bd
    assert np.linalg.eigvalsh(W).min() > 0
    assert np.linalg.eigvalsh(d.X).min() >= 0
    sweep = hinf_norm_sweep(*_perf(Ad, Bd, Bd, d.K), dt_s=DT)
    assert sweep == pytest.approx(d.achieved_norm, rel=1e-3)
    assert d.lqr_norm > d.achieved_norm


def test_discrete_gain_equals_eliminated_form_and_dare_residual():
    Ad, Bd = _zoh(A, B)
    g = 10.5
    X = game_dare(Ad, Bd, Bd, Q, R, g)
    d = synthesize(Ad, Bd, Bd, Q, R, gamma=g, dt_s=DT)
    W = g**2 * np.eye(1) - Bd.T @ X @ Bd
    Xb = X + X @ Bd @ np.linalg.solve(W, Bd.T @ X)
    K_alt = np.linalg.solve(R + Bd.T @ Xb @ Bd, Bd.T @ Xb @ Ad)
    np.testing.assert_allclose(d.K, K_alt, rtol=1e-8)
    G = np.hstack([Bd, Bd])
    Rt = sla.block_diag(R, -(g**2) * np.eye(1))
    res = Ad.T @ X @ Ad - X - Ad.T @ X @ G @ np.linalg.solve(Rt + G.T @ X @ G, G.T @ X @ Ad) + Q
    assert np.linalg.norm(res) < 1e-8 * np.linalg.norm(X)


def test_discrete_below_gamma_opt_fails_e_x_e_check():
    Ad, Bd = _zoh(A, B)
    # continuous gamma_opt (10) is infeasible for the sampled loop (discrete gamma_opt ~10.27)
    with pytest.raises(DesignError, match="gamma"):
        game_dare(Ad, Bd, Bd, Q, R, 10.1)
    with pytest.raises(DesignError, match="gamma_opt="):
        synthesize(Ad, Bd, Bd, Q, R, gamma=10.1, dt_s=DT)


# ---------------------------------------------------------------- LQR limit


def test_lqr_matches_scipy_and_is_the_gamma_to_inf_limit():
    K, X = lqr(A, B, Q, R)
    X_ref = sla.solve_continuous_are(A, B, Q, R)
    np.testing.assert_allclose(X, X_ref, rtol=1e-10)
    np.testing.assert_allclose(K, np.linalg.solve(R, B.T @ X_ref), rtol=1e-10)
    for E in (B, E_ANGLE):
        d = synthesize(A, B, E, Q, R, gamma=1e4)
        np.testing.assert_allclose(d.K, K, rtol=1e-4)
    # monotone approach: larger gamma, closer to LQR
    errs = [np.linalg.norm(synthesize(A, B, B, Q, R, gamma=g).K - K) for g in (11.0, 20.0, 100.0)]
    assert errs[0] > errs[1] > errs[2]


def test_discrete_lqr_matches_scipy_and_limit():
    Ad, Bd = _zoh(A, B)
    K, _ = lqr(Ad, Bd, Q, R, dt_s=DT)
    X_ref = sla.solve_discrete_are(Ad, Bd, Q, R)
    np.testing.assert_allclose(K, np.linalg.solve(R + Bd.T @ X_ref @ Bd, Bd.T @ X_ref @ Ad))
    d = synthesize(Ad, Bd, Bd, Q, R, gamma=1e4, dt_s=DT)
    np.testing.assert_allclose(d.K, K, rtol=1e-4)


def test_module_is_pure():
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(hinf))
    mods = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            mods.add(node.module.split(".")[0])
    assert not mods & {"time", "socket", "asyncio", "os", "io"}
