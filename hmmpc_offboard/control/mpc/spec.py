"""`MPCSpec`: the frozen, validated problem statement of an `IncrementalMPC`.

What this module owns: the fields of the problem (model, horizon, weights, bounds, slack
layout, OSQP settings), their validation (a wrong value raises ValueError naming the field
and the allowed range) and their normalised storage (read-only float arrays of the full
shape that never alias the caller's). The maths the fields enter is in docs/mpc.md. Pure:
numpy in, numpy out.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import KW_ONLY, dataclass
from types import MappingProxyType
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["MPCSpec"]


def _matrix(name: str, value: ArrayLike, shape: tuple[int, int]) -> np.ndarray:
    """Return ``value`` as a finite float matrix of ``shape``; scalars/vectors mean diagonals."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0 and shape[0] == shape[1]:
        arr = float(arr) * np.eye(shape[0])
    elif arr.ndim == 1 and shape[0] == shape[1]:
        if arr.shape[0] != shape[0]:
            raise ValueError(f"{name}: expected {shape[0]} diagonal entries, got {arr.shape[0]}")
        arr = np.diag(arr)
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: non-finite entries")
    return arr


def _psd(name: str, value: ArrayLike, n: int) -> np.ndarray:
    """Return a symmetric positive semi-definite ``(n, n)`` weight or raise ValueError."""
    M = _matrix(name, value, (n, n))
    scale = max(1.0, float(np.max(np.abs(M))))
    if not np.allclose(M, M.T, rtol=0.0, atol=1e-9 * scale):
        raise ValueError(f"{name}: not symmetric")
    M = 0.5 * (M + M.T)
    if np.linalg.eigvalsh(M)[0] < -1e-9 * scale:
        raise ValueError(f"{name}: not positive semi-definite")
    return M


def _vector(
    name: str, value: ArrayLike | None, n: int, default: float, *, allow_inf: bool
) -> np.ndarray:
    """Return ``value`` broadcast to a float ``(n,)`` vector (``default`` when None)."""
    if value is None:
        return np.full(n, default)
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(n, float(arr))
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {arr.shape}")
    if np.any(np.isnan(arr)) or (not allow_inf and not np.all(np.isfinite(arr))):
        raise ValueError(f"{name}: non-finite entries")
    return arr


def _blocks(value: Any, N: int) -> tuple[int, ...] | None:
    """``value`` as a tuple of positive ints summing to ``N`` (None stays None)."""
    if value is None:
        return None
    rule = f"blocks: expected positive ints summing to horizon ({N})"
    try:
        items = tuple(value)
    except TypeError:
        raise ValueError(f"{rule}, got {value!r}") from None
    if not items or any(
        isinstance(b, bool) or not isinstance(b, int | np.integer) or b < 1 for b in items
    ):
        raise ValueError(f"{rule}, got {value!r}")
    out = tuple(int(b) for b in items)
    if sum(out) != N:
        raise ValueError(f"{rule}, got {out!r} (sum {sum(out)})")
    return out


def _readonly(arr: np.ndarray) -> np.ndarray:
    """A read-only copy of ``arr`` with its memory layout kept (a spec never aliases the
    caller's arrays, and nothing can write through it)."""
    out = arr.copy(order="K")
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class MPCSpec:
    r"""The problem statement of an `IncrementalMPC`, validated and frozen.

    Every field accepts what its description says (array_like, scalars meaning diagonals or
    constant vectors); ``__post_init__`` validates it and stores it normalised: float
    ``numpy`` arrays of the full shape, read-only, never aliasing the caller's arrays;
    ``P`` defaults to ``Q``, ``Ru`` to zero, ``slack_quad_weight`` to
    ``0.1 * slack_weight``, ``affine`` to zero, ``osqp_settings`` to an empty read-only
    mapping. Equality is identity (the fields are arrays).

    Parameters
    ----------
    A, B : array_like
        Discrete model, ``(n, n)`` and ``(n, m)``.
    horizon : int
        Prediction horizon ``N >= 1`` (steps).
    blocks : sequence of int, optional
        Move blocking (docs/mpc.md#move-blocking): the block lengths, positive ints summing
        to ``horizon``. The input is held constant within a block, so the decision is one
        increment per block (at its first step). None (the default): one block per step.
    Q : array_like
        Stage state weight ``(n, n)`` (or diagonal ``(n,)``/scalar), PSD, on ``k = 1..N-1``.
    Rd : array_like
        Input-increment weight ``(m, m)`` (or diagonal), PSD.
    Ru : array_like, optional
        Input weight about ``u_ref``, PSD; default zero.
    P : array_like, optional
        Terminal weight on ``x_N`` (replaces ``Q`` there), PSD; default ``Q``.
    u_min, u_max : array_like
        Hard input bounds ``(m,)`` or scalar; ``+-inf`` is allowed per component.
    du_max : array_like, optional
        Hard bound on ``|u_k - u_{k-1}|`` per step, ``(m,)`` or scalar, ``> 0``; ``inf``
        allowed. None means no increment bound (no constraint rows). With ``blocks``, the
        move into block ``b >= 1`` may be ``du_max (L_{b-1} + L_b) / 2`` (the ramp between
        the block centres); the first move keeps ``du_max``.
    x_min, x_max : array_like, optional
        Soft state bounds ``(n,)``; ``-inf``/``+inf`` (or None) leaves a side free. States
        with at least one finite side get slacks.
    slack_weight : float or array_like
        Exact L1 penalty ``rho > 0`` per unit of violation and step, scalar or ``(n,)``
        (entries of unbounded states are ignored). Must exceed the constraint multipliers
        for exactness.
    slack_quad_weight : float or array_like, optional
        Quadratic slack weight ``rho_2 >= 0``; default ``0.1 * slack_weight``. It does not
        affect exactness, only the solver's convergence (docs/mpc.md#constraints).
    slack_mode : {"per_step", "shared"}
        One slack per constrained state and step, or one per state for the whole horizon.
    affine : array_like, optional
        Constant affine term ``w`` ``(n,)`` added at every prediction step; default zero.
        `IncrementalMPC.solve` can override it per call.
    eps_abs, eps_rel : float
        OSQP tolerances (scaled-input units).
    max_iter : int
        OSQP iteration cap.
    time_limit_s : float
        OSQP time limit in seconds; ``0`` disables it.
    check_termination : int
        OSQP checks convergence every this many iterations. OSQP's own default, 25, wastes
        iterations on small warm-started problems.
    warm_start : bool
        Warm-start each solve with the shifted previous solution; False solves cold.
    osqp_settings : mapping, optional
        Extra OSQP settings passed to ``setup`` (expert use; they override the above).
    skip_inactive : bool
        Before calling OSQP, evaluate the unconstrained optimum (one precomputed mat-vec) and
        return it when it satisfies every constraint row with zero slack: it is then the
        exact QP solution (status ``"unconstrained_optimum"``, 0 iterations). False always
        calls OSQP (tests compare the two).

    Raises
    ------
    ValueError
        On inconsistent shapes, non-finite model data, non-PSD weights, ``u_min > u_max``,
        ``horizon < 1``, or a non-positive bound or setting; the message starts with the
        field's name and says the allowed range. A singular condensed Hessian (``"Rd/Ru:
        ..."``) needs the condensed problem, so `condense` raises it.
    """

    A: np.ndarray
    B: np.ndarray
    _: KW_ONLY
    horizon: int
    blocks: tuple[int, ...] | None = None
    Q: np.ndarray
    Rd: np.ndarray
    Ru: np.ndarray | None = None
    P: np.ndarray | None = None
    u_min: np.ndarray
    u_max: np.ndarray
    du_max: np.ndarray | None = None
    x_min: np.ndarray | None = None
    x_max: np.ndarray | None = None
    slack_weight: np.ndarray | float = 1e4
    slack_quad_weight: np.ndarray | float | None = None
    slack_mode: Literal["per_step", "shared"] = "per_step"
    affine: np.ndarray | None = None
    eps_abs: float = 1e-3
    eps_rel: float = 1e-3
    max_iter: int = 200
    time_limit_s: float = 0.0
    check_termination: int = 5
    warm_start: bool = True
    osqp_settings: Mapping[str, Any] | None = None
    skip_inactive: bool = True

    def __post_init__(self) -> None:
        # The order the constructor always checked in: with several wrong fields, the same
        # one is reported.
        values = self._checked_model()
        n, m = values["B"].shape
        values |= self._checked_inputs(m)
        values |= self._checked_states(n)
        values |= self._checked_solver()
        sel = np.flatnonzero(np.isfinite(values["x_min"]) | np.isfinite(values["x_max"]))
        if sel.size and np.any(values["slack_weight"][sel] <= 0.0):
            raise ValueError("slack_weight: must be > 0 on the soft-bounded states")
        if sel.size and np.any(values["slack_quad_weight"][sel] < 0.0):
            raise ValueError("slack_quad_weight: must be >= 0")
        for name, value in values.items():
            if isinstance(value, np.ndarray):
                value = _readonly(value)
            object.__setattr__(self, name, value)

    def _checked_model(self) -> dict[str, Any]:
        B = np.asarray(self.B, dtype=float)
        if B.ndim != 2 or B.shape[0] < 1 or B.shape[1] < 1:
            raise ValueError(f"B: expected a 2-D (n, m) matrix, got shape {B.shape}")
        n, m = B.shape
        A = _matrix("A", self.A, (n, n))
        B = _matrix("B", B, (n, m))
        horizon = self.horizon
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer):
            raise ValueError(f"horizon: expected an int, got {horizon!r}")
        N = int(horizon)
        if N < 1:
            raise ValueError(f"horizon: must be >= 1, got {N}")
        blocks = _blocks(self.blocks, N)
        Q = _psd("Q", self.Q, n)
        P = Q if self.P is None else _psd("P", self.P, n)
        Rd = _psd("Rd", self.Rd, m)
        Ru = np.zeros((m, m)) if self.Ru is None else _psd("Ru", self.Ru, m)
        return {"A": A, "B": B, "horizon": N, "blocks": blocks, "Q": Q, "P": P, "Rd": Rd, "Ru": Ru}

    def _checked_inputs(self, m: int) -> dict[str, Any]:
        umin = _vector("u_min", self.u_min, m, -np.inf, allow_inf=True)
        umax = _vector("u_max", self.u_max, m, np.inf, allow_inf=True)
        if np.any(umin > umax):
            raise ValueError("u_min: exceeds u_max")
        if np.any(umin == np.inf) or np.any(umax == -np.inf):
            raise ValueError("u_min/u_max: empty input range")
        dumax = None
        if self.du_max is not None:
            dumax = _vector("du_max", self.du_max, m, np.inf, allow_inf=True)
            if np.any(dumax <= 0.0):
                raise ValueError("du_max: must be > 0")
        return {"u_min": umin, "u_max": umax, "du_max": dumax}

    def _checked_states(self, n: int) -> dict[str, Any]:
        xmin = _vector("x_min", self.x_min, n, -np.inf, allow_inf=True)
        xmax = _vector("x_max", self.x_max, n, np.inf, allow_inf=True)
        if np.any(xmin == np.inf) or np.any(xmax == -np.inf):
            raise ValueError("x_min/x_max: empty state range")
        if np.any(xmin > xmax):
            raise ValueError("x_min: exceeds x_max")
        rho = _vector("slack_weight", self.slack_weight, n, 0.0, allow_inf=False)
        if self.slack_quad_weight is None:
            rho2 = 0.1 * rho
        else:
            rho2 = _vector("slack_quad_weight", self.slack_quad_weight, n, 0.0, allow_inf=False)
        w = _vector("affine", self.affine, n, 0.0, allow_inf=False)
        return {
            "x_min": xmin,
            "x_max": xmax,
            "slack_weight": rho,
            "slack_quad_weight": rho2,
            "affine": w,
        }

    def _checked_solver(self) -> dict[str, Any]:
        mode = self.slack_mode
        if mode not in ("per_step", "shared"):
            raise ValueError(f"slack_mode: expected 'per_step' or 'shared', got {mode!r}")
        eps_abs, eps_rel = self.eps_abs, self.eps_rel
        if not (eps_abs >= 0.0 and eps_rel >= 0.0 and eps_abs + eps_rel > 0.0):
            raise ValueError("eps_abs/eps_rel: must be >= 0 and not both zero")
        if int(self.max_iter) < 1:
            raise ValueError(f"max_iter: must be >= 1, got {self.max_iter}")
        if not self.time_limit_s >= 0.0:
            raise ValueError(f"time_limit_s: must be >= 0, got {self.time_limit_s}")
        if int(self.check_termination) < 1:
            raise ValueError(f"check_termination: must be >= 1, got {self.check_termination}")
        return {
            "eps_abs": float(eps_abs),
            "eps_rel": float(eps_rel),
            "max_iter": int(self.max_iter),
            "time_limit_s": float(self.time_limit_s),
            "check_termination": int(self.check_termination),
            "warm_start": bool(self.warm_start),
            "osqp_settings": MappingProxyType(dict(self.osqp_settings or {})),
            "skip_inactive": bool(self.skip_inactive),
        }

    @property
    def n_x(self) -> int:
        """State dimension ``n``."""
        return int(self.B.shape[0])

    @property
    def n_u(self) -> int:
        """Input dimension ``m``."""
        return int(self.B.shape[1])

    @property
    def soft_states(self) -> np.ndarray:
        """Indices of the states with at least one finite soft bound, ascending."""
        return np.flatnonzero(np.isfinite(self.x_min) | np.isfinite(self.x_max))
