"""Input checks shared by the H-infinity design and the norm computations.

What this module owns: the conversion of array_like plant, system, weight, gamma and sample
time arguments into checked float arrays (bad shapes or weights raise ValueError naming the
argument and the expected shape), the tolerances the design's acceptance checks use, and
the symmetric square root of a PSD weight. Pure: numpy in, numpy out.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: Relative tolerance on the smallest eigenvalue of X (``>= -PSD_TOL * ||X||``).
PSD_TOL = 1e-9
#: Relative tolerance on the Riccati residual.
RESIDUAL_TOL = 1e-8
#: Relative tolerance on the asymmetry of X returned by scipy.
SYM_TOL = 1e-8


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
