"""The Dryden shaping filters, discretised exactly: `DrydenDiscretisation`.

Each axis' filter is a spectral factor of its one-sided PSD (`DrydenParams.psd_u` etc.),
realised in a state basis whose stationary covariance is the identity and discretised
exactly (matrix exponential, Van Loan for the noise covariance) at the internal sample time
``dt_s``. So the output variance is sigma^2 from the first sample, does not depend on
``dt_s``, and a state carried across an (h, V) change stays a sample of the new stationary
distribution.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov

from sim_bridge.wind.dryden_scales import DrydenParams
from sim_bridge.wind.protocol import _frozen


def _unit_realisations() -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """State-space realisations (A, B, C) of the shaping filters for sigma = 1, L/V = 1 s.

    Driven by unit-intensity white noise, so the one-sided PSD is |G|^2 / pi and G carries
    the sqrt(pi) that H (MIL-HDBK-1797 form, with 1/sqrt(pi)) leaves out:
    G_u = sqrt(2) / (1 + s), G_vw = sqrt(2) (1 + 2 sqrt(3) s) / (1 + 2 s)^2. The basis is
    chosen so the stationary state covariance is I; then for time scale tau the filter is
    (A / tau, B / sqrt(tau), sigma C) in the same basis, and a state carried across an
    (h, V) change stays a sample of the new stationary distribution.
    """
    first = (np.array([[-1.0]]), np.array([[math.sqrt(2.0)]]), np.array([[1.0]]))
    # Controllable canonical form of (sqrt(6)/2 s + sqrt(2)/4) / (s^2 + s + 1/4).
    a = np.array([[0.0, 1.0], [-0.25, -1.0]])
    b = np.array([[0.0], [1.0]])
    c = np.array([[math.sqrt(2.0) / 4.0, math.sqrt(6.0) / 2.0]])
    p = solve_continuous_lyapunov(a, -b @ b.T)
    t = np.linalg.cholesky(p)
    ti = np.linalg.inv(t)
    second = (ti @ a @ t, ti @ b, c @ t)
    return first, second


_UNIT_U, _UNIT_VW = _unit_realisations()


def _van_loan(a: np.ndarray, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact discretisation of dx = A x dt + dW, E[dW dW^T] = Q dt: (Ad, Qd)."""
    n = a.shape[0]
    m = np.zeros((2 * n, 2 * n))
    m[:n, :n] = -a * dt
    m[:n, n:] = q * dt
    m[n:, n:] = a.T * dt
    e = expm(m)
    ad = e[n:, n:].T
    qd = ad @ e[:n, n:]
    return ad, 0.5 * (qd + qd.T)


def _sqrt_psd(q: np.ndarray) -> np.ndarray:
    """A square root S with S S^T = Q; eigen-based because Qd of the second-order filters
    has eigenvalues ~dt and ~dt^3 and Cholesky can fail on rounding at small dt."""
    lam, vec = np.linalg.eigh(q)
    return vec * np.sqrt(np.clip(lam, 0.0, None))


@dataclasses.dataclass(frozen=True, eq=False)
class DrydenDiscretisation:
    """The exact discrete-time Dryden filter bank at one (h, V, dt).

    State x (5,) = [u (1), v (2), w (2)], stationary covariance I. One internal step is
    ``x <- ad @ x + ld @ n`` with ``n ~ N(0, I_5)``; outputs are ``c_axes @ x`` (u, v, w) and
    ``c_ned @ x`` (NED). ``qd = ld @ ld.T`` is the Van Loan noise covariance.
    """

    params: DrydenParams
    dt_s: float
    ad: np.ndarray
    qd: np.ndarray
    ld: np.ndarray
    c_axes: np.ndarray
    c_ned: np.ndarray

    #: state slices of the u, v and w filters
    AXIS_STATES = (slice(0, 1), slice(1, 3), slice(3, 5))


def _discretise(params: DrydenParams, dt_s: float, r_ned_axes: np.ndarray) -> DrydenDiscretisation:
    ad = np.zeros((5, 5))
    qd = np.zeros((5, 5))
    ld = np.zeros((5, 5))
    c_axes = np.zeros((3, 5))
    v = params.airspeed_m_s
    axes = (
        (_UNIT_U, params.L_u_m, params.sigma_u_m_s),
        (_UNIT_VW, params.L_v_m, params.sigma_v_m_s),
        (_UNIT_VW, params.L_w_m, params.sigma_w_m_s),
    )
    for i, ((a, b, c), length, sigma) in enumerate(axes):
        s = DrydenDiscretisation.AXIS_STATES[i]
        tau = length / v
        ad_i, qd_i = _van_loan(a / tau, (b @ b.T) / tau, dt_s)
        ad[s, s] = ad_i
        qd[s, s] = qd_i
        ld[s, s] = _sqrt_psd(qd_i)
        c_axes[i, s] = sigma * c[0]
    c_ned = np.ascontiguousarray(r_ned_axes @ c_axes)
    return DrydenDiscretisation(
        params=params,
        dt_s=dt_s,
        ad=_frozen(ad),
        qd=_frozen(qd),
        ld=_frozen(ld),
        c_axes=_frozen(c_axes),
        c_ned=_frozen(c_ned),
    )
