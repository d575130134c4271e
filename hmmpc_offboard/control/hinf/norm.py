"""The H-infinity norm of a stable LTI system, independent of the Riccati equations.

What this module owns: `hinf_norm` (Hamiltonian bisection, Bruinsma-Steinbuch; a discrete
system goes through the norm-preserving Tustin map) and `hinf_norm_sweep`, a dense
frequency sweep that is an independent lower bound (the cross-check `hmmpc design`
reports). Continuous time for ``dt_s=None``, else discrete at ``dt_s``. Pure: numpy in,
floats out.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from hmmpc_offboard.control.hinf.checks import _check_dt, _check_square, _mat

__all__ = ["hinf_norm", "hinf_norm_sweep"]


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


def _sweep_grid(A: np.ndarray, dt: float | None, n: int) -> np.ndarray:
    """`hinf_norm_sweep`'s initial grid (rad/s, ascending, unique): ``n`` logarithmic points
    from three decades below the slowest to three above the fastest pole (capped at Nyquist
    ``pi / dt`` in discrete time), plus ``w = 0``, the pole frequencies and Nyquist."""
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
    return np.unique(np.concatenate([grid, extra]))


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
    w = _sweep_grid(A, dt, n)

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
