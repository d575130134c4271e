"""H-infinity static state feedback (game Riccati equations) and an independent H-inf norm.

What this module owns
---------------------
The corrected H-infinity design of docs/paper-notes.md#h-infinity (Doyle, Glover, Khargonekar,
Francis 1989 for continuous time; the discrete full-information game for the sampled loop),
the bisection for the optimal attenuation level ``gamma_opt``, the plain LQR limit
(``gamma -> inf``, for the LQR ablation), and an H-inf norm computed independently of the
Riccati equations (Hamiltonian bisection, Bruinsma-Steinbuch) plus a dense frequency sweep
used as a cross-check. Pure maths: numpy/scipy in, numpy/floats out; no I/O, no clocks.

Convention (continuous time, ``dt_s=None``)
--------------------------------------------
Plant and performance output::

    x' = A x + B u + E d,        z = [Q^1/2 x; R^1/2 u],        u = -K x

``A`` is (n, n), ``B`` is (n, m), ``E`` is (n, q), ``Q`` is (n, n) symmetric PSD, ``R`` is
(m, m) symmetric PD. The closed loop from ``d`` to ``z`` is ``(A - B K, E, [Q^1/2; -R^1/2 K],
0)`` and the design guarantees ``||T_zd||_inf < gamma``. ``K = R^-1 B' X`` where ``X >= 0`` is
the stabilising solution of the game ARE::

    A'X + XA - X (B R^-1 B' - gamma^-2 E E') X + Q = 0

with ``A - (B R^-1 B' - gamma^-2 E E') X`` Hurwitz.

Convention (discrete time, ``dt_s`` given)
------------------------------------------
``A, B, E`` are then the *discrete* matrices (e.g. zero-order-hold discretisation at
``dt_s``): ``x[k+1] = A x[k] + B u[k] + E d[k]``, ``z[k] = [Q^1/2 x[k]; R^1/2 u[k]]``,
``u[k] = -K x[k]``, and the norm is the l2-induced (discrete H-inf) norm. With
``G = [B E]`` and ``R~ = blkdiag(R, -gamma^2 I)``, ``X`` is the stabilising solution of the
game DARE::

    X = A'XA - A'XG (R~ + G'XG)^-1 G'XA + Q

accepted only if ``X >= 0``, ``gamma^2 I - E'XE > 0`` and the saddle-point closed loop
``A - G F`` is Schur, where ``F = (R~ + G'XG)^-1 G'XA`` (the saddle point is
``[u; d] = -F x``). The control gain is the first block row ``K = F[:m]``; equivalently
``K = (R + B' Xb B)^-1 B' Xb A`` with ``Xb = X + X E (gamma^2 I - E'XE)^-1 E'X``
(the controller does not need to measure ``d``). The worst-case disturbance is
``d = -F[m:] x``.

``gamma_opt`` is an infimum and is not attained: :func:`gamma_optimal` returns the smallest
*feasible* gamma found by bisection, i.e. an upper estimate within ``rtol``.

Failures to find a stabilising solution raise :class:`hmmpc_offboard.errors.DesignError`;
malformed inputs (shapes, non-symmetric weights) raise ``ValueError``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla

from hmmpc_offboard.errors import DesignError

__all__ = [
    "HinfDesign",
    "game_care",
    "game_dare",
    "gamma_optimal",
    "hinf_norm",
    "hinf_norm_sweep",
    "lqr",
    "synthesize",
]

#: Relative tolerance on the smallest eigenvalue of X (``>= -PSD_TOL * ||X||``).
PSD_TOL = 1e-9
#: Relative tolerance on the Riccati residual.
RESIDUAL_TOL = 1e-8
#: Relative tolerance on the asymmetry of X returned by scipy.
SYM_TOL = 1e-8


# --------------------------------------------------------------------------------------
# input validation helpers
# --------------------------------------------------------------------------------------


def _mat(name: str, M: Any, shape: tuple[int | None, int | None], hint: str) -> np.ndarray:
    """Convert to a 2-D float array and check its shape (``None`` = free dimension)."""
    arr = np.asarray(M, dtype=float)
    if arr.ndim == 1 and shape[1] == 1 and shape[0] is not None and arr.shape[0] == shape[0]:
        arr = arr.reshape(-1, 1)
    if arr.ndim == 0 and shape == (1, 1):
        arr = arr.reshape(1, 1)
    ok = arr.ndim == 2 and all(s is None or s == a for s, a in zip(shape, arr.shape, strict=True))
    if not ok:
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want} ({hint}), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite entries")
    return arr


def _check_square(A: Any) -> np.ndarray:
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] == 0:
        raise ValueError(f"A must be square with shape (n, n), got {A.shape}")
    return _mat("A", A, A.shape, "n = number of states")


def _check_plant(
    A: Any, B: Any, E: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, int, int]:
    A = _check_square(A)
    n = A.shape[0]
    B = _mat("B", B, (n, None), f"n = {n} rows like A, m = number of inputs")
    E = _mat("E", E, (n, None), f"n = {n} rows like A, q = number of disturbances")
    if B.shape[1] == 0 or E.shape[1] == 0:
        raise ValueError(f"B and E need at least one column, got B {B.shape}, E {E.shape}")
    return A, B, E, n, B.shape[1], E.shape[1]


def _check_weights(Q: Any, R: Any, n: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    Q = _mat("Q", Q, (n, n), f"n = {n} states")
    R = _mat("R", R, (m, m), f"m = {m} inputs, columns of B")
    for name, W in (("Q", Q), ("R", R)):
        if not np.allclose(W, W.T, rtol=1e-10, atol=1e-12 * max(1.0, np.abs(W).max())):
            raise ValueError(f"{name} must be symmetric")
    qmin = np.linalg.eigvalsh(Q).min()
    if qmin < -PSD_TOL * max(1.0, np.abs(Q).max()):
        raise ValueError(f"Q must be positive semidefinite (smallest eigenvalue {qmin:.3g})")
    rmin = np.linalg.eigvalsh(R).min()
    if rmin <= 0.0:
        raise ValueError(f"R must be positive definite (smallest eigenvalue {rmin:.3g})")
    return 0.5 * (Q + Q.T), 0.5 * (R + R.T)


def _check_gamma(gamma: float) -> float:
    g = float(gamma)
    if not np.isfinite(g) or g <= 0.0:
        raise ValueError(f"gamma must be a positive finite number, got {gamma!r}")
    return g


def _check_dt(dt_s: float | None) -> float | None:
    if dt_s is None:
        return None
    dt = float(dt_s)
    if not np.isfinite(dt) or dt <= 0.0:
        raise ValueError(f"dt_s must be None (continuous) or a positive sample time, got {dt_s!r}")
    return dt


def _sqrtm_psd(W: np.ndarray) -> np.ndarray:
    """Symmetric square root of a symmetric PSD matrix (negative rounding clipped to 0)."""
    w, V = np.linalg.eigh(0.5 * (W + W.T))
    return (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T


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


# --------------------------------------------------------------------------------------
# game Riccati equations
# --------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------
# LQR and gamma_opt
# --------------------------------------------------------------------------------------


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


def _feasible(
    A: np.ndarray,
    B: np.ndarray,
    E: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    g: float,
    dt: float | None,
) -> bool:
    try:
        if dt is None:
            game_care(A, B, E, Q, R, g)
        else:
            game_dare(A, B, E, Q, R, g)
    except DesignError:
        return False
    return True


def _perf_system(
    A: np.ndarray, B: np.ndarray, E: np.ndarray, Q: np.ndarray, R: np.ndarray, K: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Closed loop d -> z: (A - BK, E, [Q^1/2; -R^1/2 K], 0)."""
    Cz = np.vstack([_sqrtm_psd(Q), -_sqrtm_psd(R) @ K])
    return A - B @ K, E, Cz, np.zeros((Cz.shape[0], E.shape[1]))


def gamma_optimal(
    A: Any,
    B: Any,
    E: Any,
    Q: Any,
    R: Any,
    *,
    dt_s: float | None = None,
    rtol: float = 1e-6,
) -> float:
    """Optimal attenuation level by bisection on the feasibility of the game Riccati equation.

    The bracket is found automatically: the upper end starts at 1.01 x the closed-loop norm
    of the LQR gain (always feasible in exact arithmetic) and grows by 2x until the game
    equation is accepted; the lower end halves until it is rejected. Then geometric
    bisection until ``hi / lo - 1 <= rtol``.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    E : array_like, shape (n, q)
    Q : array_like, shape (n, n)
    R : array_like, shape (m, m)
    dt_s : float or None
        ``None``: continuous game ARE; otherwise A, B, E are discrete and the game DARE
        (with its extra ``gamma^2 I - E'XE > 0`` check) is used.
    rtol : float
        Relative width of the final bracket.

    Returns
    -------
    float
        The smallest gamma found feasible (the infimum is not attained, so this is an upper
        estimate of gamma_opt within ``rtol``).

    Raises
    ------
    DesignError
        (A, B) not stabilisable, E = 0 (no disturbance channel: use :func:`lqr`), or no
        feasible gamma found.
    """
    A, B, E, n, m, _ = _check_plant(A, B, E)
    Q, R = _check_weights(Q, R, n, m)
    dt = _check_dt(dt_s)
    if not (0.0 < rtol < 1.0):
        raise ValueError(f"rtol must be in (0, 1), got {rtol!r}")
    if not np.any(E):
        raise DesignError(
            "E = 0: the disturbance does not enter the plant, gamma_opt = 0 and the H-inf "
            "design degenerates to LQR; use lqr()"
        )
    K0, _ = lqr(A, B, Q, R, dt_s=dt)  # raises DesignError if not stabilisable
    hi = 1.01 * hinf_norm(*_perf_system(A, B, E, Q, R, K0), dt_s=dt)
    hi = max(hi, np.finfo(float).eps)
    for _ in range(60):
        if _feasible(A, B, E, Q, R, hi, dt):
            break
        hi *= 2.0
    else:
        raise DesignError(
            f"no feasible gamma found up to {hi:.3g} although the LQR gain stabilises: the "
            "game Riccati equation is numerically ill-posed; rescale the model or weights"
        )
    lo = hi / 2.0
    for _ in range(200):
        if not _feasible(A, B, E, Q, R, lo, dt):
            break
        hi = lo
        lo /= 2.0
    else:
        return hi
    while hi / lo - 1.0 > rtol:
        mid = np.sqrt(lo * hi)
        if _feasible(A, B, E, Q, R, mid, dt):
            hi = mid
        else:
            lo = mid
    return float(hi)


# --------------------------------------------------------------------------------------
# H-inf norm
# --------------------------------------------------------------------------------------


def _check_system(
    A: Any, B: Any, C: Any, D: Any
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    A = _check_square(A)
    n = A.shape[0]
    B = _mat("B", B, (n, None), f"n = {n} rows like A")
    C = _mat("C", C, (None, n), f"n = {n} columns like A")
    p, m = C.shape[0], B.shape[1]
    D = np.zeros((p, m)) if D is None else _mat("D", D, (p, m), "rows of C, columns of B")
    return A, B, C, D


def _check_stable(A: np.ndarray, dt: float | None) -> None:
    lam = np.linalg.eigvals(A)
    if dt is None:
        worst = lam.real.max()
        if worst >= -1e-12 * max(1.0, np.abs(lam).max()):
            raise ValueError(
                f"hinf_norm needs a stable system: A has an eigenvalue with real part "
                f"{worst:.3g} >= 0 (the H-inf norm of an unstable system is not defined here)"
            )
    else:
        rho = np.abs(lam).max()
        if rho >= 1.0 - 1e-12:
            raise ValueError(
                f"hinf_norm needs a stable discrete system: spectral radius of A is {rho:.6g} >= 1"
            )


def _tustin_to_continuous(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dt: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Inverse bilinear map z = (1 + s/a)/(1 - s/a), a = 2/dt; preserves the H-inf norm.

    ``Gc(j w) = Gd(exp(j theta))`` with ``w = a tan(theta / 2)``.
    """
    a = 2.0 / dt
    n = A.shape[0]
    P = np.linalg.inv(A + np.eye(n))
    Ac = a * P @ (A - np.eye(n))
    Bc = np.sqrt(2.0 * a) * P @ B
    Cc = np.sqrt(2.0 * a) * C @ P
    Dc = D - C @ P @ B
    return Ac, Bc, Cc, Dc


def _sigma_max_c(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, w: np.ndarray
) -> np.ndarray:
    """Largest singular value of C (j w I - A)^-1 B + D for each w (continuous)."""
    return _sigma_max_at(A, B, C, D, 1j * np.asarray(w, dtype=float))


def _sigma_max_at(
    A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, pts: np.ndarray
) -> np.ndarray:
    """Largest singular value of C (p I - A)^-1 B + D at complex points ``pts``."""
    pts = np.atleast_1d(pts)
    n = A.shape[0]
    out = np.empty(pts.shape[0])
    eye = np.eye(n)
    chunk = max(1, 200_000 // max(1, n * n))
    for i in range(0, pts.shape[0], chunk):
        p = pts[i : i + chunk]
        M = p[:, None, None] * eye[None, :, :] - A[None, :, :]
        Bs = np.broadcast_to(B.astype(complex), (p.shape[0], *B.shape))
        Gm = C[None, :, :] @ np.linalg.solve(M, Bs) + D[None, :, :]
        out[i : i + chunk] = np.linalg.svd(Gm, compute_uv=False)[:, 0]
    return out


def _hinf_norm_c(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, tol: float) -> float:
    """Bruinsma-Steinbuch two-step (quadratically convergent) Hamiltonian algorithm."""
    p, m = D.shape
    if not np.any(B) or not np.any(C):
        return float(np.linalg.norm(D, 2))
    lam = np.linalg.eigvals(A)
    # initial lower bound: D, DC gain, and every pole frequency
    cand = np.concatenate([[0.0], np.abs(lam), np.abs(lam.imag)])
    sig = _sigma_max_c(A, B, C, D, cand)
    i_best = int(np.argmax(sig))
    lb = max(float(np.linalg.norm(D, 2)), float(sig[i_best]))
    if lb <= 0.0:
        lb = np.finfo(float).eps * np.linalg.norm(B, 2) * np.linalg.norm(C, 2)
    for _ in range(100):
        g = (1.0 + 2.0 * tol) * lb
        Rm = D.T @ D - g**2 * np.eye(m)
        Sm = D @ D.T - g**2 * np.eye(p)
        RiDt = np.linalg.solve(Rm, D.T)
        RiBt = np.linalg.solve(Rm, B.T)
        H = np.block(
            [
                [A - B @ RiDt @ C, -g * B @ RiBt],
                [g * C.T @ np.linalg.solve(Sm, C), -A.T + C.T @ D @ RiBt],
            ]
        )
        ev = np.linalg.eigvals(H)
        hscale = 1.0 + np.linalg.norm(H, 1)
        on_axis = np.abs(ev.real) <= 1e-7 * hscale
        w = np.sort(np.abs(ev[on_axis].imag))
        # keep distinct frequencies
        if w.size:
            w = w[np.concatenate([[True], np.diff(w) > 1e-12 * (1.0 + w[1:])])]
        if w.size == 0:
            return float(0.5 * (lb + g))
        if w.size == 1:
            mids = w
        else:
            mids = np.concatenate([0.5 * (w[:-1] + w[1:]), w])
        smid = _sigma_max_c(A, B, C, D, mids)
        new_lb = float(smid.max())
        if new_lb <= g:
            # crossings only tangential / spurious near-axis eigenvalues: g is an upper bound
            return float(0.5 * (max(lb, new_lb) + g))
        lb = new_lb
    raise RuntimeError("hinf_norm: Hamiltonian bisection did not converge in 100 iterations")


def hinf_norm(
    A: Any, B: Any, C: Any, D: Any, *, dt_s: float | None = None, tol: float = 1e-6
) -> float:
    """H-infinity norm of a stable LTI system, by Hamiltonian bisection.

    Continuous time: Bruinsma-Steinbuch algorithm (imaginary-axis eigenvalues of the
    Hamiltonian ``H(gamma)`` are the frequencies where a singular value of ``G(j w)`` equals
    gamma; the lower bound is raised to the peak over the midpoints of those frequencies
    until no crossing remains). Discrete time: the system is mapped to continuous time by
    the bilinear (Tustin) transform, which preserves the norm, then the same algorithm.

    Parameters
    ----------
    A : array_like, shape (n, n)
        Must be Hurwitz (continuous) or Schur (discrete).
    B : array_like, shape (n, m)
    C : array_like, shape (p, n)
    D : array_like, shape (p, m), or None for zero
    dt_s : float or None
        ``None``: continuous; otherwise the sample time of the discrete system.
    tol : float
        Relative accuracy of the returned value.

    Returns
    -------
    float
        ``sup_w sigma_max(G(j w))`` (continuous) or ``sup_theta sigma_max(G(e^{j theta}))``.

    Raises
    ------
    ValueError
        Unstable or marginally stable A, or bad shapes.
    """
    A, B, C, D = _check_system(A, B, C, D)
    dt = _check_dt(dt_s)
    _check_stable(A, dt)
    if not (0.0 < tol < 0.1):
        raise ValueError(f"tol must be in (0, 0.1), got {tol!r}")
    if dt is not None:
        A, B, C, D = _tustin_to_continuous(A, B, C, D, dt)
    return _hinf_norm_c(A, B, C, D, tol)


def hinf_norm_sweep(
    A: Any,
    B: Any,
    C: Any,
    D: Any,
    *,
    dt_s: float | None = None,
    n: int = 4000,
    refine: int = 3,
) -> float:
    """Peak singular value over a dense logarithmic frequency grid (a lower bound).

    Independent of any Riccati/Hamiltonian machinery; meant as a cross-check. The grid spans
    three decades below the slowest and above the fastest pole (capped at Nyquist
    ``pi / dt_s`` in discrete time), includes ``w = 0``, the pole frequencies and, in
    discrete time, Nyquist; then ``refine`` rounds of local grids around the five best
    local maxima. Every returned value is an actual ``sigma_max(G)``, so it never exceeds
    the true norm.

    Parameters
    ----------
    A : array_like, shape (nx, nx)
        Stable.
    B : array_like, shape (nx, m)
    C : array_like, shape (p, nx)
    D : array_like, shape (p, m), or None
    dt_s : float or None
        Sample time for a discrete system, ``None`` for continuous.
    n : int
        Number of logarithmically spaced grid points.
    refine : int
        Rounds of local refinement (0 = plain grid).

    Returns
    -------
    float
    """
    A, B, C, D = _check_system(A, B, C, D)
    dt = _check_dt(dt_s)
    _check_stable(A, dt)
    if n < 2:
        raise ValueError(f"n must be >= 2, got {n}")
    lam = np.linalg.eigvals(A)
    if dt is None:
        wp = np.concatenate([np.abs(lam), np.abs(lam.imag)])
        w_nyq = np.inf
    else:
        lc = np.log(lam.astype(complex)) / dt
        wp = np.concatenate([np.abs(lc), np.abs(lc.imag)])
        w_nyq = np.pi / dt
    wp = wp[(wp > 0) & np.isfinite(wp)]
    w_lo = wp.min() * 1e-3 if wp.size else 1e-3
    w_hi = wp.max() * 1e3 if wp.size else 1e3
    w_hi = min(w_hi, w_nyq)
    w_lo = min(w_lo, w_hi * 1e-3)
    grid = np.geomspace(w_lo, w_hi, n)
    extra = [0.0, *wp[wp <= w_nyq]]
    if dt is not None:
        extra.append(w_nyq)
    w = np.unique(np.concatenate([grid, extra]))

    def sig(wv: np.ndarray) -> np.ndarray:
        pts = 1j * wv if dt is None else np.exp(1j * wv * dt)
        return _sigma_max_at(A, B, C, D, pts)

    s = sig(w)
    best = float(s.max())
    if dt is None:
        best = max(best, float(np.linalg.norm(D, 2)))  # w -> inf
    for _ in range(refine):
        # local maxima of the current grid, best five
        idx = np.flatnonzero(
            (s >= np.concatenate([[-np.inf], s[:-1]])) & (s >= np.concatenate([s[1:], [-np.inf]]))
        )
        idx = idx[np.argsort(s[idx])[::-1][:5]]
        new_w = []
        for i in idx:
            a = w[max(i - 1, 0)]
            b = w[min(i + 1, w.size - 1)]
            new_w.append(np.linspace(a, b, 201))
        w = np.unique(np.concatenate([w, *new_w]))
        s = sig(w)
        best = max(best, float(s.max()))
    return best


# --------------------------------------------------------------------------------------
# design
# --------------------------------------------------------------------------------------


@dataclass(frozen=True)
class HinfDesign:
    """Result of :func:`synthesize`.

    Attributes
    ----------
    K : ndarray, shape (m, n)
        State-feedback gain, ``u = -K x``.
    X : ndarray, shape (n, n)
        Stabilising solution of the game ARE (continuous) or game DARE (discrete).
    gamma : float
        Design attenuation level.
    gamma_opt : float
        Bisected optimal level (upper estimate of the infimum).
    achieved_norm : float
        ``||T_zd||_inf`` of the closed loop ``(A - B K, E, [Q^1/2; -R^1/2 K], 0)`` from
        :func:`hinf_norm`; ``< gamma``.
    closed_loop_poles : ndarray, shape (n,), complex
        Eigenvalues of ``A - B K`` (s-plane if continuous, z-plane if discrete).
    dt_s : float or None
        Sample time, ``None`` = continuous design.
    lqr_norm : float
        The same norm for the plain LQR gain with the same weights (for reporting).
    """

    K: np.ndarray
    X: np.ndarray
    gamma: float
    gamma_opt: float
    achieved_norm: float
    closed_loop_poles: np.ndarray
    dt_s: float | None
    lqr_norm: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict: arrays as nested lists, poles as ``[[re, im], ...]``."""
        return {
            "K": np.asarray(self.K, dtype=float).tolist(),
            "X": np.asarray(self.X, dtype=float).tolist(),
            "gamma": float(self.gamma),
            "gamma_opt": float(self.gamma_opt),
            "achieved_norm": float(self.achieved_norm),
            "closed_loop_poles": [[float(p.real), float(p.imag)] for p in self.closed_loop_poles],
            "dt_s": None if self.dt_s is None else float(self.dt_s),
            "lqr_norm": float(self.lqr_norm),
        }


def synthesize(
    A: Any,
    B: Any,
    E: Any,
    Q: Any,
    R: Any,
    *,
    gamma: float | None = None,
    margin: float = 1.1,
    dt_s: float | None = None,
) -> HinfDesign:
    """H-infinity state-feedback design ``u = -K x`` with ``||T_zd||_inf < gamma``.

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    E : array_like, shape (n, q)
    Q : array_like, shape (n, n)
        Symmetric PSD.
    R : array_like, shape (m, m)
        Symmetric PD.
    gamma : float or None
        Design level. ``None``: ``margin * gamma_opt``.
    margin : float
        Factor over gamma_opt when ``gamma`` is None; must be > 1.
    dt_s : float or None
        ``None``: continuous design; otherwise A, B, E are the discrete matrices at this
        sample time and the game DARE is used.

    Returns
    -------
    HinfDesign

    Raises
    ------
    ValueError
        Bad shapes / weights, ``margin <= 1``.
    DesignError
        ``gamma < gamma_opt`` or no stabilising solution at ``gamma``.
    """
    A, B, E, n, m, _ = _check_plant(A, B, E)
    Q, R = _check_weights(Q, R, n, m)
    dt = _check_dt(dt_s)
    if gamma is None and not (np.isfinite(margin) and margin > 1.0):
        raise ValueError(f"margin must be > 1 (design at margin * gamma_opt), got {margin!r}")
    if gamma is not None:
        gamma = _check_gamma(gamma)
    g_opt = gamma_optimal(A, B, E, Q, R, dt_s=dt)
    if gamma is None:
        gamma = margin * g_opt
    elif gamma < g_opt:
        raise DesignError(
            f"gamma={gamma:.6g} is below gamma_opt={g_opt:.6g} "
            f"({'discrete' if dt is not None else 'continuous'} design): no state feedback "
            "achieves it; use gamma >= 1.05 * gamma_opt or gamma=None"
        )
    try:
        X = game_care(A, B, E, Q, R, gamma) if dt is None else game_dare(A, B, E, Q, R, gamma)
    except DesignError as exc:
        raise DesignError(f"{exc} (gamma_opt={g_opt:.6g})") from exc
    K = _gain(A, B, E, R, X, gamma, dt)
    poles = np.linalg.eigvals(A - B @ K)
    unstable = poles.real.max() >= 0.0 if dt is None else np.abs(poles).max() >= 1.0
    if unstable:
        raise DesignError(
            f"gamma={gamma:.6g} (gamma_opt={g_opt:.6g}): check 'A - B K stable' failed; "
            "increase gamma"
        )
    achieved = hinf_norm(*_perf_system(A, B, E, Q, R, K), dt_s=dt)
    K_lqr, _ = lqr(A, B, Q, R, dt_s=dt)
    lqr_norm = hinf_norm(*_perf_system(A, B, E, Q, R, K_lqr), dt_s=dt)
    return HinfDesign(
        K=K,
        X=X,
        gamma=float(gamma),
        gamma_opt=float(g_opt),
        achieved_norm=float(achieved),
        closed_loop_poles=poles,
        dt_s=dt,
        lqr_norm=float(lqr_norm),
    )
