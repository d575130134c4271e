"""H-infinity state-feedback synthesis: the optimal level by bisection and the design.

What this module owns: `gamma_optimal` (bisection on the feasibility of the game Riccati
equation), `synthesize` (the gain at ``margin * gamma_opt`` or a given gamma, with its
achieved closed-loop norm and the LQR norm for reporting) and its result `HinfDesign`.
Conventions: the package docstring.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from hmmpc_offboard.control.hinf.checks import (
    _check_dt,
    _check_gamma,
    _check_plant,
    _check_weights,
    _sqrtm_psd,
)
from hmmpc_offboard.control.hinf.norm import hinf_norm
from hmmpc_offboard.control.hinf.riccati import _gain, game_care, game_dare, lqr
from hmmpc_offboard.errors import DesignError

__all__ = ["HinfDesign", "gamma_optimal", "synthesize"]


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


def _design_level(gamma: float | None, margin: float, g_opt: float, dt: float | None) -> float:
    """`synthesize`'s gamma: ``margin * g_opt`` when None, else ``gamma`` itself, refused
    (DesignError) below ``g_opt``."""
    if gamma is None:
        return margin * g_opt
    if gamma < g_opt:
        raise DesignError(
            f"gamma={gamma:.6g} is below gamma_opt={g_opt:.6g} "
            f"({'discrete' if dt is not None else 'continuous'} design): no state feedback "
            "achieves it; use gamma >= 1.05 * gamma_opt or gamma=None"
        )
    return gamma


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
    gamma = _design_level(gamma, margin, g_opt, dt)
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
