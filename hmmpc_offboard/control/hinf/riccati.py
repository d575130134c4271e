"""Game Riccati equations (continuous CARE, discrete DARE) and the LQR limit.

What this module owns: the stabilising solutions of the H-infinity game ARE and game DARE
with every acceptance check (X symmetric PSD, the closed loop stable, ``gamma^2 I - E'XE >
0`` in discrete time, residual ~0), the discrete saddle point and the control gain taken
from it, and plain LQR (``gamma -> inf``). Conventions: the package docstring. Failures to
find a stabilising solution raise `~hmmpc_offboard.errors.DesignError`.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg as sla

from hmmpc_offboard.control.hinf.checks import (
    PSD_TOL,
    RESIDUAL_TOL,
    SYM_TOL,
    _check_dt,
    _check_gamma,
    _check_plant,
    _check_square,
    _check_weights,
    _mat,
)
from hmmpc_offboard.errors import DesignError

__all__ = ["game_care", "game_dare", "lqr"]


def _accept_x(X: np.ndarray, what: str, gamma: float) -> np.ndarray:
    """Symmetry and PSD checks shared by the continuous and discrete solvers."""
    xnorm = max(np.linalg.norm(X, 2), np.finfo(float).tiny)
    asym = np.linalg.norm(X - X.T, 2) / xnorm
    if asym > SYM_TOL:
        raise DesignError(
            f"{what} at gamma={gamma:.6g}: X is not symmetric (relative asymmetry {asym:.2e});"
            " gamma is probably below gamma_opt: increase gamma or call gamma_optimal()"
        )
    X = 0.5 * (X + X.T)
    xmin = np.linalg.eigvalsh(X).min()
    if xmin < -PSD_TOL * xnorm:
        raise DesignError(
            f"{what} at gamma={gamma:.6g}: check 'X >= 0' failed (smallest eigenvalue "
            f"{xmin:.3g}, ||X|| = {xnorm:.3g}): gamma is below gamma_opt; increase gamma "
            "or call gamma_optimal()"
        )
    return X


def _solve_game_are(
    kind: str, A: Any, B: Any, E: Any, Q: Any, R: Any, gamma: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]:
    """Checked inputs and the symmetric PSD solution X of the game ARE (``kind`` CARE |
    DARE): scipy's Riccati solver on the stacked input [B E] with weight diag(R, -gamma^2 I).
    The stability checks that make X the stabilising solution are the caller's."""
    A, B, E, n, m, q = _check_plant(A, B, E)
    Q, R = _check_weights(Q, R, n, m)
    g = _check_gamma(gamma)
    G = np.hstack([B, E])
    Rt = sla.block_diag(R, -(g**2) * np.eye(q))
    solve = sla.solve_continuous_are if kind == "CARE" else sla.solve_discrete_are
    hint = "gamma_optimal()" if kind == "CARE" else "gamma_optimal(..., dt_s=...)"
    try:
        X = solve(A, G, Q, Rt)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(
            f"game {kind} at gamma={g:.6g} has no stabilising solution (scipy: {exc}); "
            f"gamma is below gamma_opt or (A, B) is not stabilisable: increase gamma or "
            f"call {hint}"
        ) from exc
    if not np.all(np.isfinite(X)):
        raise DesignError(f"game {kind} at gamma={g:.6g}: scipy returned a non-finite X")
    return A, B, E, Q, R, g, _accept_x(X, f"game {kind}", g)


def game_care(A: Any, B: Any, E: Any, Q: Any, R: Any, gamma: float) -> np.ndarray:
    """Stabilising solution of the continuous-time H-inf game ARE.

    Solves ``A'X + XA - X (B R^-1 B' - gamma^-2 E E') X + Q = 0`` with
    ``scipy.linalg.solve_continuous_are(A, [B E], Q, blkdiag(R, -gamma^2 I))`` and accepts
    the result only if (1) X is symmetric positive semidefinite, (2) the closed loop
    ``A - (B R^-1 B' - gamma^-2 E E') X`` is Hurwitz and (3) the relative residual is ~0.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
        Control input matrix.
    E : array_like, shape (n, q)
        Disturbance input matrix.
    Q : array_like, shape (n, n)
        State weight, symmetric PSD.
    R : array_like, shape (m, m)
        Input weight, symmetric PD.
    gamma : float
        Attenuation level, > 0.

    Returns
    -------
    X : ndarray, shape (n, n)
        Symmetric PSD stabilising solution; the gain is ``K = R^-1 B' X``.

    Raises
    ------
    DesignError
        No stabilising PSD solution at this gamma (gamma below gamma_opt, or (A, B)
        not stabilisable); the message names the failed check.
    ValueError
        Bad shapes or weights.
    """
    A, B, E, Q, R, g, X = _solve_game_are("CARE", A, B, E, Q, R, gamma)

    S = B @ np.linalg.solve(R, B.T) - (E @ E.T) / g**2
    Acl = A - S @ X
    lam = np.linalg.eigvals(Acl)
    if lam.real.max() >= 0.0:
        raise DesignError(
            f"game CARE at gamma={g:.6g}: check 'A - (B R^-1 B' - gamma^-2 E E') X Hurwitz' "
            f"failed (max real part {lam.real.max():.3g}): gamma is below gamma_opt or (A, B) "
            "is not stabilisable"
        )
    res = A.T @ X + X @ A - X @ S @ X + Q
    XB = X @ B
    XE = X @ E
    scale = (
        2.0 * np.linalg.norm(A.T @ X)
        + np.linalg.norm(XB @ np.linalg.solve(R, XB.T))
        + np.linalg.norm(XE @ XE.T) / g**2
        + np.linalg.norm(Q)
    )
    rel = np.linalg.norm(res) / max(scale, np.finfo(float).tiny)
    if rel > RESIDUAL_TOL:
        raise DesignError(
            f"game CARE at gamma={g:.6g}: residual check failed (relative residual {rel:.2e} "
            f"> {RESIDUAL_TOL:g}); the problem is ill-conditioned this close to gamma_opt: "
            "increase gamma"
        )
    return X


def _dare_saddle(
    A: np.ndarray, B: np.ndarray, E: np.ndarray, X: np.ndarray, R: np.ndarray, g: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return (F, M, G) with ``M = R~ + G'XG`` and ``F = M^-1 G'XA``."""
    q = E.shape[1]
    G = np.hstack([B, E])
    Rt = sla.block_diag(R, -(g**2) * np.eye(q))
    M = Rt + G.T @ X @ G
    F = np.linalg.solve(M, G.T @ X @ A)
    return F, M, G


def game_dare(Ad: Any, Bd: Any, Ed: Any, Q: Any, R: Any, gamma: float) -> np.ndarray:
    """Stabilising solution of the discrete-time H-inf game DARE.

    Solves ``X = A'XA - A'XG (R~ + G'XG)^-1 G'XA + Q`` with ``G = [Bd Ed]`` and
    ``R~ = blkdiag(R, -gamma^2 I)`` (``scipy.linalg.solve_discrete_are``), then checks
    (1) X symmetric PSD, (2) ``gamma^2 I - Ed' X Ed > 0``, (3) the saddle-point closed loop
    ``Ad - G F`` is Schur stable with ``F = (R~ + G'XG)^-1 G'XA``, (4) relative residual ~0.
    The control gain is ``K = F[:m]`` (see the module docstring), obtainable with
    :func:`synthesize` or as ``(R + B' Xb B)^-1 B' Xb A``,
    ``Xb = X + X E (gamma^2 I - E'XE)^-1 E'X``.

    Parameters
    ----------
    Ad : array_like, shape (n, n)
        Discrete state matrix.
    Bd : array_like, shape (n, m)
    Ed : array_like, shape (n, q)
    Q : array_like, shape (n, n)
        Per-sample state weight, symmetric PSD.
    R : array_like, shape (m, m)
        Per-sample input weight, symmetric PD.
    gamma : float
        Attenuation level (l2-induced), > 0.

    Returns
    -------
    X : ndarray, shape (n, n)

    Raises
    ------
    DesignError
        A check failed; the message names it and the gamma.
    ValueError
        Bad shapes or weights.
    """
    A, B, E, Q, R, g, X = _solve_game_are("DARE", Ad, Bd, Ed, Q, R, gamma)
    q = E.shape[1]

    W = g**2 * np.eye(q) - E.T @ X @ E
    wmin = np.linalg.eigvalsh(0.5 * (W + W.T)).min()
    if wmin <= 0.0:
        raise DesignError(
            f"game DARE at gamma={g:.6g}: check 'gamma^2 I - E'XE > 0' failed (smallest "
            f"eigenvalue {wmin:.3g}): gamma is below the discrete gamma_opt; increase gamma"
        )
    F, _, G = _dare_saddle(A, B, E, X, R, g)
    rho = np.abs(np.linalg.eigvals(A - G @ F)).max()
    if rho >= 1.0:
        raise DesignError(
            f"game DARE at gamma={g:.6g}: check 'A - G F Schur' failed (spectral radius "
            f"{rho:.6g}): gamma is below gamma_opt or (A, B) is not stabilisable"
        )
    AXG = A.T @ X @ G
    corr = AXG @ F
    res = A.T @ X @ A - X - corr + Q
    scale = (
        np.linalg.norm(A.T @ X @ A) + np.linalg.norm(X) + np.linalg.norm(corr) + np.linalg.norm(Q)
    )
    rel = np.linalg.norm(res) / max(scale, np.finfo(float).tiny)
    if rel > RESIDUAL_TOL:
        raise DesignError(
            f"game DARE at gamma={g:.6g}: residual check failed (relative residual {rel:.2e} "
            f"> {RESIDUAL_TOL:g}); ill-conditioned this close to gamma_opt: increase gamma"
        )
    return X


def _gain(
    A: np.ndarray,
    B: np.ndarray,
    E: np.ndarray,
    R: np.ndarray,
    X: np.ndarray,
    g: float,
    dt: float | None,
) -> np.ndarray:
    if dt is None:
        return np.linalg.solve(R, B.T @ X)
    F, _, _ = _dare_saddle(A, B, E, X, R, g)
    return F[: B.shape[1], :]


def lqr(
    A: Any, B: Any, Q: Any, R: Any, *, dt_s: float | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """LQR gain and Riccati solution: the ``gamma -> inf`` limit of the H-inf design.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    Q : array_like, shape (n, n)
    R : array_like, shape (m, m)
    dt_s : float or None
        ``None``: continuous, ``K = R^-1 B' X``. Otherwise A, B are discrete and
        ``K = (R + B'XB)^-1 B'XA``.

    Returns
    -------
    K : ndarray, shape (m, n)
        ``u = -K x``.
    X : ndarray, shape (n, n)

    Raises
    ------
    DesignError
        No stabilising solution ((A, B) not stabilisable or (Q, A) has unobservable modes
        on the stability boundary).
    """
    A = _check_square(A)
    n = A.shape[0]
    B = _mat("B", B, (n, None), f"n = {n} rows like A, m = number of inputs")
    m = B.shape[1]
    Q, R = _check_weights(Q, R, n, m)
    dt = _check_dt(dt_s)
    try:
        if dt is None:
            X = sla.solve_continuous_are(A, B, Q, R)
        else:
            X = sla.solve_discrete_are(A, B, Q, R)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise DesignError(
            f"LQR Riccati equation has no stabilising solution (scipy: {exc}); check that "
            "(A, B) is stabilisable"
        ) from exc
    X = 0.5 * (X + X.T)
    if dt is None:
        K = np.linalg.solve(R, B.T @ X)
        bad = np.linalg.eigvals(A - B @ K).real.max() >= 0.0
    else:
        K = np.linalg.solve(R + B.T @ X @ B, B.T @ X @ A)
        bad = np.abs(np.linalg.eigvals(A - B @ K)).max() >= 1.0
    if bad or not np.all(np.isfinite(K)):
        raise DesignError("LQR closed loop A - B K is not stable: (A, B) is not stabilisable")
    return K, X
