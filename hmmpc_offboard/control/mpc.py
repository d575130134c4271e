r"""Linear incremental (delta-u) MPC solved as a condensed QP with OSQP.

What this module owns
---------------------
`IncrementalMPC`: the constrained receding-horizon law used by every MPC loop of the
package (position, angle, angular velocity). It is pure maths: numpy/scipy/osqp in, numpy
out, no clocks, no I/O. Timing comes from OSQP's own ``info`` fields. It never raises on a
solver outcome: a failed step returns ``None`` plus a `~hmmpc_offboard.types.SolveInfo`
saying why, and the caller applies its fallback law (the H-infinity gain, never zero).

Model
-----
Discrete, linear, with an optional known constant affine term ``w`` (gravity, a trim
offset, an estimated disturbance), and the input written in increments (Wang 2009):

.. math::

    x_{k+1} = A x_k + B u_k + w, \qquad u_k = u_{k-1} + \Delta u_k, \qquad
    u_{-1} = u_\text{prev}.

Stacking :math:`X = [x_1; \dots; x_N]`, :math:`\Delta U = [\Delta u_0; \dots;
\Delta u_{N-1}]`, :math:`U = [u_0; \dots; u_{N-1}]`:

.. math::

    U = \mathbf{1} u_\text{prev} + T \Delta U, \qquad
    X = \Phi x_0 + G_u u_\text{prev} + \Omega w + S \Delta U, \qquad S = \Gamma T,

with :math:`\Phi = [A; A^2; \dots; A^N]`, :math:`\Gamma_{ij} = A^{i-j} B` (block lower
triangular), :math:`T` the block lower-triangular matrix of identities (running sum),
:math:`G_u = \Gamma \mathbf{1}` and :math:`\Omega_i = \sum_{j \le i} A^j`.

Cost
----
.. math::

    J = \sum_{k=1}^{N-1} e_k^\top Q e_k + e_N^\top P e_N
        + \sum_{k=0}^{N-1} \left( \Delta u_k^\top R_d \Delta u_k
        + (u_k - u^\text{ref}_k)^\top R_u (u_k - u^\text{ref}_k) \right)
        + \rho^\top \sum \epsilon,
    \qquad e_k = x_k - r_k.

``P`` is the terminal weight *replacing* ``Q`` at :math:`k = N` (default ``P = Q``, i.e.
uniform weighting). With this convention, ``Rd = 0``, ``Ru = R`` and ``P`` the DARE
solution of :math:`(A, B, Q, R)`, the unconstrained first move equals the LQR law
:math:`u_0 = -K x_0` for every horizon (the tail cost is exact), which the tests check. For
the H-infinity receding-horizon form pass the game-ARE solution :math:`X` as ``P``.

Constraints
-----------
* hard input bounds :math:`u_\min \le u_k \le u_\max`,
* hard increment bounds :math:`|\Delta u_k| \le \Delta u_\max` (optional),
* soft state bounds on the selected states (those with a finite ``x_min`` or ``x_max``):
  :math:`x_\min - \epsilon_k \le C x_k \le x_\max + \epsilon_k`, :math:`\epsilon_k \ge 0`,
  with the exact L1 penalty :math:`\rho^\top \epsilon_k` (linear cost, no quadratic term):
  if :math:`\rho` exceeds the multipliers of the hard-bounded problem the soft solution is
  the hard one whenever the latter is feasible, and otherwise the violation is minimised
  instead of the QP going infeasible (hard state bounds go infeasible under gusts).

Slack layout (``slack_mode``): ``"per_step"`` (default) has one slack per constrained state
dimension *and* step, so every predicted violation is penalised on its own and the optimiser
returns into the bounds as fast as the inputs allow. ``"shared"`` has one slack per
dimension for the whole horizon (fewer variables); its penalty is then on the *worst*
violation only, so once a violation is unavoidable (e.g. :math:`x_0` already out of bounds
after a gust) every other step may violate up to that amount for free. Per step costs
:math:`N n_s` extra variables, measured at a few percent of the solve time.

Condensed QP
------------
Decision :math:`z = [\Delta\tilde U; \epsilon]` with the inputs scaled by their half range,
:math:`\Delta u = D \Delta\tilde u`, :math:`D = \operatorname{diag}((u_\max - u_\min)/2)`
(1 for an unbounded or zero-range input), so the QP is well conditioned whatever the units.

.. math::

    \min_z \tfrac12 z^\top \begin{bmatrix} 2H & 0 \\ 0 & 0 \end{bmatrix} z
    + \begin{bmatrix} 2 g \\ \rho \end{bmatrix}^\top z, \quad
    H = \tilde S^\top \bar Q \tilde S + \tilde T^\top \bar R_u \tilde T + \bar D \bar R_d \bar D,

with :math:`\tilde S = S \bar D`, :math:`\tilde T = T \bar D`, :math:`\bar Q =
\operatorname{blkdiag}(Q, \dots, Q, P)`, and the gradient affine in the step data,

.. math::

    g = \tilde S^\top \bar Q (\Phi x_0 + G_u u_\text{prev} + \Omega w - R)
        + \tilde T^\top \bar R_u (\mathbf{1} u_\text{prev} - U^\text{ref}).

``H`` and the constraint matrix are constant, so the OSQP problem is set up (and its KKT
matrix factorised) once in ``__init__``; each `IncrementalMPC.solve` does two small
mat-vecs (gradient, free state response), fills the bound vectors in place, calls
``update(q=, l=, u=)``, warm-starts with the shifted previous solution (primal and dual)
and solves.

Conventions and guarantees
--------------------------
* ``x_ref``: ``(n,)`` constant, ``(N, n)`` for :math:`r_1 \dots r_N`, or ``(N + 1, n)``
  for :math:`r_0 \dots r_N` (row 0 unused: :math:`x_0` is not controllable).
* ``u_prev`` is clipped into :math:`[u_\min, u_\max]` before use, so the QP is always
  feasible (zero increments are then admissible; the state bounds are soft). If the caller
  applied an out-of-bounds input (another law), the increment bound holds relative to the
  clipped value.
* The returned :math:`u_0` is clipped into :math:`[u_\min, u_\max] \cap [u_\text{prev} -
  \Delta u_\max, u_\text{prev} + \Delta u_\max]`: OSQP satisfies constraints only to its
  tolerance (about ``eps_abs`` in scaled units), the clip makes the hard bounds exact.
* A step returns ``None`` unless OSQP reports ``solved`` or ``solved_inaccurate`` and the
  solution is finite. ``max_iter_reached``/``time_limit_reached`` iterates are kept only as
  the next warm start.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import ArrayLike

from hmmpc_offboard.types import SolveInfo

__all__ = ["IncrementalMPC", "UnconstrainedGain"]

_OSQP_INF = 1e30
_OK_STATUS = frozenset(
    {int(osqp.SolverStatus.OSQP_SOLVED), int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)}
)
_KEEP_ITERATE_STATUS = frozenset(
    {int(osqp.SolverStatus.OSQP_MAX_ITER_REACHED), int(osqp.SolverStatus.OSQP_TIME_LIMIT_REACHED)}
)
_STATUS_NAME = {
    int(v): v.name.removeprefix("OSQP_").lower() for v in osqp.SolverStatus.__members__.values()
}


class UnconstrainedGain(NamedTuple):
    r"""Closed-form first move when no constraint is active.

    :math:`u_0 = K_x x_0 + K_u u_\text{prev} + K_r r + K_{u,\text{ref}} u_\text{ref} + K_w w`
    for a constant state reference ``r`` and constant input reference.
    """

    Kx: np.ndarray
    Ku: np.ndarray
    Kr: np.ndarray
    Kuref: np.ndarray
    Kw: np.ndarray


def _matrix(name: str, value: ArrayLike, shape: tuple[int, int]) -> np.ndarray:
    """Return ``value`` as a finite float matrix of ``shape``; scalars/vectors mean diagonals."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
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
    if n and np.linalg.eigvalsh(M)[0] < -1e-9 * scale:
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


def _shift_index(offset: int, steps: int, width: int) -> np.ndarray:
    """Indices that shift a block of ``steps`` stacked ``width``-vectors one step forward,
    repeating the last step."""
    k = np.minimum(np.arange(steps) + 1, steps - 1)
    return (offset + (k[:, None] * width + np.arange(width)[None, :])).reshape(-1)


class IncrementalMPC:
    r"""Constrained incremental MPC, condensed, solved by OSQP (see the module docstring).

    Parameters
    ----------
    A, B : array_like
        Discrete model, ``(n, n)`` and ``(n, m)``.
    horizon : int
        Prediction horizon ``N >= 1`` (steps).
    Q : array_like
        Stage state weight ``(n, n)`` (or diagonal ``(n,)``/scalar), PSD, on ``k = 1..N-1``.
    Rd : array_like
        Input-increment weight ``(m, m)`` (or diagonal), PSD.
    Ru : array_like, optional
        Input weight about ``u_ref``, PSD; default zero.
    P : array_like, optional
        Terminal weight on ``x_N`` (replaces ``Q`` there), PSD; default ``Q``.
    u_min, u_max : array_like
        Hard input bounds ``(m,)`` or scalar; ``+-inf`` allowed per component.
    du_max : array_like, optional
        Hard bound on ``|u_k - u_{k-1}|`` per step, ``(m,)`` or scalar, ``> 0``; ``inf`` allowed.
    x_min, x_max : array_like, optional
        Soft state bounds ``(n,)``; ``-inf``/``+inf`` (or None) leaves a side free. States with
        at least one finite side get slacks.
    slack_weight : float or array_like
        Exact L1 penalty ``rho > 0`` per unit of violation (per step for ``"per_step"``),
        scalar or ``(n,)``. Must exceed the constraint multipliers for exactness.
    slack_mode : {"per_step", "shared"}
        One slack per constrained state and step, or one per state for the whole horizon.
    affine : array_like, optional
        Constant affine term ``w`` ``(n,)`` added to every prediction step; default zero.
        `solve` can override it per call.
    eps_abs, eps_rel : float
        OSQP tolerances (scaled-input units).
    max_iter : int
        OSQP iteration cap.
    time_limit_s : float
        OSQP time limit in seconds; ``0`` disables it.
    check_termination : int
        OSQP checks convergence every this many iterations (OSQP's default is 25, which
        costs extra iterations on small warm-started problems).
    warm_start : bool
        Warm-start each solve with the shifted previous solution; False solves cold.

    Raises
    ------
    ValueError
        On inconsistent shapes, non-finite model data, non-PSD weights, ``u_min > u_max``,
        ``horizon < 1``, a non-positive bound or setting, or a singular condensed Hessian.
    """

    def __init__(
        self,
        A: ArrayLike,
        B: ArrayLike,
        *,
        horizon: int,
        Q: ArrayLike,
        Rd: ArrayLike,
        Ru: ArrayLike | None = None,
        P: ArrayLike | None = None,
        u_min: ArrayLike,
        u_max: ArrayLike,
        du_max: ArrayLike | None = None,
        x_min: ArrayLike | None = None,
        x_max: ArrayLike | None = None,
        slack_weight: ArrayLike = 1e4,
        slack_mode: Literal["per_step", "shared"] = "per_step",
        affine: ArrayLike | None = None,
        eps_abs: float = 1e-3,
        eps_rel: float = 1e-3,
        max_iter: int = 200,
        time_limit_s: float = 0.0,
        check_termination: int = 5,
        warm_start: bool = True,
        osqp_settings: dict | None = None,
        _decision: str = "du",
    ) -> None:
        B_arr = np.asarray(B, dtype=float)
        if B_arr.ndim != 2 or B_arr.shape[0] < 1 or B_arr.shape[1] < 1:
            raise ValueError(f"B: expected a 2-D (n, m) matrix, got shape {B_arr.shape}")
        n, m = B_arr.shape
        A_arr = _matrix("A", A, (n, n))
        B_arr = _matrix("B", B_arr, (n, m))
        if isinstance(horizon, bool) or not isinstance(horizon, int | np.integer):
            raise ValueError(f"horizon: expected an int, got {horizon!r}")
        N = int(horizon)
        if N < 1:
            raise ValueError(f"horizon: must be >= 1, got {N}")
        Q_ = _psd("Q", Q, n)
        P_ = Q_ if P is None else _psd("P", P, n)
        Rd_ = _psd("Rd", Rd, m)
        Ru_ = np.zeros((m, m)) if Ru is None else _psd("Ru", Ru, m)

        umin = _vector("u_min", u_min, m, -np.inf, allow_inf=True)
        umax = _vector("u_max", u_max, m, np.inf, allow_inf=True)
        if np.any(umin > umax):
            raise ValueError("u_min: exceeds u_max")
        if np.any(umin == np.inf) or np.any(umax == -np.inf):
            raise ValueError("u_min/u_max: empty input range")
        if du_max is None:
            dumax = None
        else:
            dumax = _vector("du_max", du_max, m, np.inf, allow_inf=True)
            if np.any(dumax <= 0.0):
                raise ValueError("du_max: must be > 0")
        xmin = _vector("x_min", x_min, n, -np.inf, allow_inf=True)
        xmax = _vector("x_max", x_max, n, np.inf, allow_inf=True)
        if np.any(xmin == np.inf) or np.any(xmax == -np.inf):
            raise ValueError("x_min/x_max: empty state range")
        if np.any(xmin > xmax):
            raise ValueError("x_min: exceeds x_max")
        rho = _vector("slack_weight", slack_weight, n, 0.0, allow_inf=False)
        w = _vector("affine", affine, n, 0.0, allow_inf=False)
        if slack_mode not in ("per_step", "shared"):
            raise ValueError(f"slack_mode: expected 'per_step' or 'shared', got {slack_mode!r}")
        if not (eps_abs >= 0.0 and eps_rel >= 0.0 and eps_abs + eps_rel > 0.0):
            raise ValueError("eps_abs/eps_rel: must be >= 0 and not both zero")
        if int(max_iter) < 1:
            raise ValueError(f"max_iter: must be >= 1, got {max_iter}")
        if not time_limit_s >= 0.0:
            raise ValueError(f"time_limit_s: must be >= 0, got {time_limit_s}")
        if int(check_termination) < 1:
            raise ValueError(f"check_termination: must be >= 1, got {check_termination}")

        sel = np.flatnonzero(np.isfinite(xmin) | np.isfinite(xmax))
        ns = sel.size
        if ns and np.any(rho[sel] <= 0.0):
            raise ValueError("slack_weight: must be > 0 on the soft-bounded states")

        # Input scaling: decision is du / s with s the half range.
        rng = 0.5 * (umax - umin)
        s = np.where(np.isfinite(rng) & (rng > 0.0), rng, 1.0)

        # --- prediction matrices -----------------------------------------------------------
        powers = [np.eye(n)]
        for _ in range(N):
            powers.append(A_arr @ powers[-1])
        Phi = np.vstack(powers[1:])
        Gamma = np.zeros((N * n, N * m))
        for i in range(N):
            for j in range(i + 1):
                Gamma[i * n : (i + 1) * n, j * m : (j + 1) * m] = powers[i - j] @ B_arr
        Omega = np.vstack(list(np.cumsum(np.stack(powers[:N]), axis=0)))
        ones_m = np.kron(np.ones((N, 1)), np.eye(m))
        ones_n = np.kron(np.ones((N, 1)), np.eye(n))
        T = np.kron(np.tril(np.ones((N, N))), np.eye(m))
        Dbar = np.kron(np.eye(N), np.diag(s))
        Gu = Gamma @ ones_m
        St = Gamma @ T @ Dbar
        Tt = T @ Dbar
        Qbar = np.kron(np.eye(N), Q_)
        Qbar[(N - 1) * n :, (N - 1) * n :] = P_
        Rub = np.kron(np.eye(N), Ru_)
        Rdb = np.kron(np.eye(N), Rd_)

        H = St.T @ Qbar @ St + Tt.T @ Rub @ Tt + Dbar @ Rdb @ Dbar
        H = 0.5 * (H + H.T)
        eig = np.linalg.eigvalsh(H)
        if eig[0] <= 1e-12 * max(1.0, eig[-1]):
            raise ValueError(
                "Rd/Ru: condensed Hessian is singular (need Rd or Ru positive definite, "
                "or Q/P and B such that every input increment is penalised)"
            )
        StQ = St.T @ Qbar
        TtR = Tt.T @ Rub
        # Gradient (times 2, OSQP's 1/2 z'Pz convention) in the step data
        # v = [x0, u_prev, r, u_ref, w].
        Mq = 2.0 * np.hstack(
            [StQ @ Phi, StQ @ Gu + TtR @ ones_m, -StQ @ ones_n, -TtR @ ones_m, StQ @ Omega]
        )
        self._MR = np.ascontiguousarray(-2.0 * StQ)  # trajectory reference (N n)
        self._MUR = np.ascontiguousarray(-2.0 * TtR)  # trajectory input reference (N m)
        C = np.kron(np.eye(N), np.eye(n)[sel]) if ns else np.zeros((0, N * n))
        Mc = np.hstack([C @ Phi, C @ Gu, np.zeros((N * ns, n + m)), C @ Omega])

        # --- constraint matrix (fixed) -----------------------------------------------------
        nz = N * m
        neps = (N * ns if slack_mode == "per_step" else ns) if ns else 0
        nvar = nz + neps
        blocks: list[np.ndarray] = []
        lo: list[np.ndarray] = []
        hi: list[np.ndarray] = []
        shift_y: list[np.ndarray] = []
        row = 0
        if dumax is not None:
            blocks.append(np.hstack([np.eye(nz), np.zeros((nz, neps))]))
            lim = np.tile(np.minimum(dumax / s, _OSQP_INF), N)
            lo.append(-lim)
            hi.append(lim)
            shift_y.append(_shift_index(row, N, m))
            row += nz
        row_u = row
        blocks.append(np.hstack([T, np.zeros((nz, neps))]))
        lo.append(np.zeros(nz))
        hi.append(np.zeros(nz))
        shift_y.append(_shift_index(row, N, m))
        row += nz
        row_xl = row_xu = row_eps = row
        if ns:
            Sx = C @ St
            E = np.eye(N * ns) if slack_mode == "per_step" else np.kron(np.ones((N, 1)), np.eye(ns))
            row_xl = row
            blocks.append(np.hstack([Sx, E]))
            lo.append(np.zeros(N * ns))
            hi.append(np.full(N * ns, _OSQP_INF))
            shift_y.append(_shift_index(row, N, ns))
            row += N * ns
            row_xu = row
            blocks.append(np.hstack([Sx, -E]))
            lo.append(np.full(N * ns, -_OSQP_INF))
            hi.append(np.zeros(N * ns))
            shift_y.append(_shift_index(row, N, ns))
            row += N * ns
            row_eps = row
            blocks.append(np.hstack([np.zeros((neps, nz)), np.eye(neps)]))
            lo.append(np.zeros(neps))
            hi.append(np.full(neps, _OSQP_INF))
            if slack_mode == "per_step":
                shift_y.append(_shift_index(row, N, ns))
            else:
                shift_y.append(np.arange(row, row + neps))
            row += neps
        n_con = row
        Adense = np.vstack(blocks)
        self._decision = _decision
        if _decision == "u":
            Ti = np.linalg.inv(T)
            H = Ti.T @ H @ Ti
            H = 0.5 * (H + H.T)
            Mq = Ti.T @ Mq
            self._MR = np.ascontiguousarray(Ti.T @ self._MR)
            self._MUR = np.ascontiguousarray(Ti.T @ self._MUR)
            Adense[:, :nz] = Adense[:, :nz] @ Ti
            Adense[np.abs(Adense) < 1e-14] = 0.0
        Acon = sp.csc_matrix(Adense)
        Pfull = np.zeros((nvar, nvar))
        Pfull[:nz, :nz] = 2.0 * H
        Pqp = sp.triu(sp.csc_matrix(Pfull), format="csc")
        q_eps = np.tile(rho[sel], N) if slack_mode == "per_step" else rho[sel].copy()

        # --- per-step buffers (filled in place by solve) ------------------------------------
        self._v = np.zeros(2 * n + 2 * m + n)
        self._q = np.concatenate([np.zeros(nz), q_eps])
        self._l = np.concatenate(lo)
        self._u = np.concatenate(hi)
        self._c = np.zeros(N * ns)
        self._tmp_m = np.zeros(m)
        self._z = np.zeros(nvar)
        self._y = np.zeros(n_con)
        self._ws_x = np.zeros(nvar)
        self._ws_y = np.zeros(n_con)
        self._shift_x = np.concatenate(
            [_shift_index(0, N, m)]
            + (
                [_shift_index(nz, N, ns) if slack_mode == "per_step" else np.arange(nz, nvar)]
                if ns
                else []
            )
        ).astype(np.intp)
        self._shift_y = np.concatenate(shift_y).astype(np.intp)
        self._lu_view = self._l[row_u : row_u + nz].reshape(N, m)
        self._uu_view = self._u[row_u : row_u + nz].reshape(N, m)
        self._l_x = self._l[row_xl : row_xl + N * ns]
        self._u_x = self._u[row_xu : row_xu + N * ns]
        self._xmin_t = np.tile(np.maximum(xmin[sel], -_OSQP_INF), N)
        self._xmax_t = np.tile(np.minimum(xmax[sel], _OSQP_INF), N)
        self._Mq = np.ascontiguousarray(Mq)
        self._Mc = np.ascontiguousarray(Mc)
        self._q_g = self._q[:nz]

        # --- stored problem data ------------------------------------------------------------
        self._A, self._B = A_arr, B_arr
        self._n, self._m, self._N, self._ns, self._nz, self._neps = n, m, N, ns, nz, neps
        self._sel = sel
        self._slack_mode = slack_mode
        self._s = s
        self._inv_s = 1.0 / s
        self._umin, self._umax = umin, umax
        self._umin_s = np.maximum(umin / s, -_OSQP_INF)
        self._umax_s = np.minimum(umax / s, _OSQP_INF)
        self._dumax = np.full(m, np.inf) if dumax is None else dumax
        self._w = w
        self._H = H
        self._row_eps = row_eps
        self._warm = bool(warm_start)
        self._have_ws = False
        # Slices of the step-data vector v = [x0, u_prev, r, u_ref, w].
        self._sl_x = slice(0, n)
        self._sl_u = slice(n, n + m)
        self._sl_r = slice(n + m, 2 * n + m)
        self._sl_ur = slice(2 * n + m, 2 * n + 2 * m)
        self._sl_w = slice(2 * n + 2 * m, 3 * n + 2 * m)

        settings = {
            "verbose": False,
            "polishing": False,
            "warm_starting": self._warm,
            "eps_abs": float(eps_abs),
            "eps_rel": float(eps_rel),
            "max_iter": int(max_iter),
            "check_termination": int(check_termination),
        }
        if time_limit_s > 0.0:
            settings["time_limit"] = float(time_limit_s)
        settings.update(osqp_settings or {})
        self._solver = osqp.OSQP()
        self._solver.setup(Pqp, self._q.copy(), Acon, self._l.copy(), self._u.copy(), **settings)

    # ------------------------------------------------------------------------------------
    @property
    def n_x(self) -> int:
        """State dimension ``n``."""
        return self._n

    @property
    def n_u(self) -> int:
        """Input dimension ``m``."""
        return self._m

    @property
    def horizon(self) -> int:
        """Prediction horizon ``N``."""
        return self._N

    @property
    def soft_states(self) -> np.ndarray:
        """Indices of the soft-bounded states (order of the slack columns)."""
        return self._sel.copy()

    @property
    def last_slack(self) -> np.ndarray:
        """Slacks of the last successful solve: ``(N, n_s)`` (``"per_step"``) or ``(1, n_s)``
        (``"shared"``), in state units, clipped at zero."""
        eps = np.maximum(self._z[self._nz :], 0.0)
        return eps.reshape(-1, self._ns) if self._ns else np.zeros((1, 0))

    @property
    def last_input_plan(self) -> np.ndarray:
        """Absolute input sequence ``(N, m)`` of the last successful solve (unclipped)."""
        du = self._z[: self._nz].reshape(self._N, self._m) * self._s
        return self._v[self._sl_u] + np.cumsum(du, axis=0)

    def reset(self) -> None:
        """Drop the warm start: the next solve starts from zero primal and dual iterates."""
        self._z.fill(0.0)
        self._y.fill(0.0)
        self._have_ws = False

    def unconstrained_gain(self) -> UnconstrainedGain:
        r"""Closed-form first move of the problem without any constraint.

        Returns
        -------
        UnconstrainedGain
            Matrices with :math:`u_0 = K_x x_0 + K_u u_\text{prev} + K_r r + K_{u,\text{ref}}
            u_\text{ref} + K_w w` (constant references). `solve` returns the same value when
            no bound is active and ``u_prev`` lies within the input bounds.
        """
        n, m = self._n, self._m
        # z* = -H^-1 g, g = Mq v / 2; u0 = u_prev + s * z*[:m].
        K = -(self._s[:, None] * np.linalg.solve(self._H, 0.5 * self._Mq)[:m])
        Ku = K[:, self._sl_u] + np.eye(m)
        return UnconstrainedGain(
            Kx=K[:, self._sl_x].copy(),
            Ku=Ku,
            Kr=K[:, self._sl_r].copy(),
            Kuref=K[:, self._sl_ur].copy(),
            Kw=K[:, self._sl_w].copy() if n else np.zeros((m, 0)),
        )

    # ------------------------------------------------------------------------------------
    def solve(
        self,
        x0: ArrayLike,
        u_prev: ArrayLike,
        x_ref: ArrayLike,
        u_ref: ArrayLike | None = None,
        *,
        affine: ArrayLike | None = None,
    ) -> tuple[np.ndarray | None, SolveInfo]:
        """Solve one receding-horizon step.

        Parameters
        ----------
        x0 : array_like
            Current state ``(n,)``.
        u_prev : array_like
            Input applied at the previous step ``(m,)`` (clipped into the input bounds).
        x_ref : array_like
            State reference: ``(n,)`` constant, ``(N, n)`` for steps ``1..N`` or ``(N+1, n)``
            for steps ``0..N``.
        u_ref : array_like, optional
            Input reference for the ``Ru`` term: ``(m,)`` or ``(N, m)``; default zero.
        affine : array_like, optional
            Affine term ``w`` ``(n,)`` for this step; default the constructor's.

        Returns
        -------
        u0 : numpy.ndarray or None
            First absolute input ``(m,)`` (not the increment), or None when OSQP did not
            return a usable solution (see ``info.status``).
        info : SolveInfo
            Status string, ``ok``, OSQP iterations and OSQP-reported update+solve time.

        Raises
        ------
        ValueError
            On wrongly shaped inputs only; never on solver outcomes or non-finite data.
        """
        n, m, N = self._n, self._m, self._N
        v = self._v
        x0 = np.asarray(x0, dtype=float)
        u_prev = np.asarray(u_prev, dtype=float)
        x_ref = np.asarray(x_ref, dtype=float)
        if x0.shape != (n,):
            raise ValueError(f"x0: expected shape ({n},), got {x0.shape}")
        if u_prev.shape != (m,):
            raise ValueError(f"u_prev: expected shape ({m},), got {u_prev.shape}")
        v[: self._sl_x.stop] = x0
        up = v[self._sl_u]
        np.maximum(u_prev, self._umin, out=up)
        np.minimum(up, self._umax, out=up)  # NaN propagates to the finiteness check
        R_traj = None
        if x_ref.ndim == 1:
            if x_ref.shape != (n,):
                raise ValueError(f"x_ref: expected shape ({n},), (N, n) or (N+1, n)")
            v[self._sl_r] = x_ref
        else:
            if x_ref.shape == (N + 1, n):
                x_ref = x_ref[1:]
            elif x_ref.shape != (N, n):
                raise ValueError(f"x_ref: expected shape ({n},), ({N}, {n}) or ({N + 1}, {n})")
            v[self._sl_r] = 0.0
            R_traj = np.ascontiguousarray(x_ref).reshape(-1)
        U_traj = None
        if u_ref is None:
            v[self._sl_ur] = 0.0
        else:
            u_ref = np.asarray(u_ref, dtype=float)
            if u_ref.shape == (m,):
                v[self._sl_ur] = u_ref
            elif u_ref.shape == (N, m):
                v[self._sl_ur] = 0.0
                U_traj = np.ascontiguousarray(u_ref).reshape(-1)
            else:
                raise ValueError(f"u_ref: expected shape ({m},) or ({N}, {m})")
        if affine is None:
            v[self._sl_w] = self._w
        else:
            affine = np.asarray(affine, dtype=float)
            if affine.shape != (n,):
                raise ValueError(f"affine: expected shape ({n},), got {affine.shape}")
            v[self._sl_w] = affine
        if not (
            np.isfinite(v).all()
            and (R_traj is None or np.isfinite(R_traj).all())
            and (U_traj is None or np.isfinite(U_traj).all())
        ):
            return None, SolveInfo(status="non_finite", ok=False)

        # Linear term and bounds (in place).
        q_g = self._q_g
        np.dot(self._Mq, v, out=q_g)
        if R_traj is not None:
            q_g += self._MR @ R_traj
        if U_traj is not None:
            q_g += self._MUR @ U_traj
        t = self._tmp_m
        np.multiply(up, self._inv_s, out=t)
        np.subtract(self._umin_s, t, out=self._lu_view)
        np.subtract(self._umax_s, t, out=self._uu_view)
        if self._ns:
            c = self._c
            np.dot(self._Mc, v, out=c)
            np.subtract(self._xmin_t, c, out=self._l_x)
            np.subtract(self._xmax_t, c, out=self._u_x)

        solver = self._solver
        solver.update(q=self._q, l=self._l, u=self._u)
        if self._warm:
            if self._have_ws:
                np.take(self._z, self._shift_x, out=self._ws_x)
                if self._decision == "u":
                    self._ws_x[: self._nz].reshape(N, m)[:] -= self._z[:m]
                else:
                    self._ws_x[(N - 1) * m : N * m] = 0.0
                np.take(self._y, self._shift_y, out=self._ws_y)
                solver.warm_start(x=self._ws_x, y=self._ws_y)
            else:
                solver.warm_start(x=self._z, y=self._y)  # zeros after reset()
        res = solver.solve(raise_error=False)
        info = res.info
        status_val = int(info.status_val)
        iters = int(info.iter)
        t_s = float(info.solve_time + info.update_time)
        x = res.x
        if status_val in _OK_STATUS:
            z = self._z
            z[:] = x
            u0 = up + self._s * z[:m]
            if not np.isfinite(u0).all():
                self.reset()
                return None, SolveInfo(
                    status="non_finite_solution", ok=False, iterations=iters, solve_time_s=t_s
                )
            self._y[:] = res.y
            self._have_ws = True
            dum = self._dumax
            lo = np.maximum(self._umin, up - dum)
            hi = np.minimum(self._umax, up + dum)
            np.minimum(np.maximum(u0, lo, out=u0), hi, out=u0)
            return u0, SolveInfo(
                status=_STATUS_NAME[status_val], ok=True, iterations=iters, solve_time_s=t_s
            )
        if status_val in _KEEP_ITERATE_STATUS and np.isfinite(x).all() and np.isfinite(res.y).all():
            self._z[:] = x
            self._y[:] = res.y
            self._have_ws = True
        else:
            self.reset()
        return None, SolveInfo(
            status=_STATUS_NAME.get(status_val, f"osqp_status_{status_val}"),
            ok=False,
            iterations=iters,
            solve_time_s=t_s,
        )
