r"""Linear incremental (delta-u) MPC solved as a condensed QP with OSQP.

What this module owns
---------------------
The constrained receding-horizon law that every MPC loop of the package uses (position,
angle, angular velocity), in three layers:

* `MPCSpec`, the frozen, validated problem statement (model, horizon, weights, bounds,
  slack layout, OSQP settings). A wrong value raises ValueError naming the field.
* `condense`, a pure function from a spec to the `CondensedQP`: prediction matrices, the
  condensed Hessian, the constraint matrix and the affine maps from the step data to the
  QP's linear term and bounds. numpy in, numpy out; no solver object, no state.
* `IncrementalMPC`, which sets OSQP up once from the condensed QP and solves one step per
  `IncrementalMPC.solve` call.

The module is pure maths: numpy/scipy/osqp in, numpy out, no clocks and no I/O; timing
comes from OSQP's own ``info`` fields. It never raises on a solver outcome. A failed step
returns ``None`` plus a `~hmmpc_offboard.types.SolveInfo` that says why, and the caller
applies its fallback law (the H-infinity gain, never zero). Units are the caller's: the
module never converts, and every vector is in the frame of the model ``(A, B)``.

Model
-----
The model is discrete and linear, with an optional known constant affine term ``w``
(gravity, a trim offset, an estimated disturbance). The input is written in increments
(Wang 2009):

.. math::

    x_{k+1} = A x_k + B u_k + w, \qquad u_k = u_{k-1} + \Delta u_k, \qquad
    u_{-1} = u_\text{prev}.

Stacking :math:`X = [x_1; \dots; x_N]`, :math:`\Delta U = [\Delta u_0; \dots;
\Delta u_{N-1}]` and :math:`U = [u_0; \dots; u_{N-1}]` gives

.. math::

    U = \mathbf{1} u_\text{prev} + T \Delta U, \qquad
    X = \Phi x_0 + G_u u_\text{prev} + \Omega w + S \Delta U, \qquad S = \Gamma T,

where :math:`\Phi = [A; A^2; \dots; A^N]`, :math:`\Gamma_{ij} = A^{i-j} B` (block lower
triangular), :math:`T` is the block lower-triangular matrix of identities (a running sum),
:math:`G_u = \Gamma \mathbf{1}` and :math:`\Omega_i = \sum_{j \le i} A^j`.

Cost
----
.. math::

    J = \sum_{k=1}^{N-1} e_k^\top Q e_k + e_N^\top P e_N
        + \sum_{k=0}^{N-1} \left( \Delta u_k^\top R_d \Delta u_k
        + (u_k - u^\text{ref}_k)^\top R_u (u_k - u^\text{ref}_k) \right)
        + \sum_{k,i} \left( \rho_i \epsilon_{k,i} + \rho_{2,i} \epsilon_{k,i}^2 \right),
    \qquad e_k = x_k - r_k.

``P`` is the terminal weight and *replaces* ``Q`` at :math:`k = N`. The default is
``P = Q``, which weights every step alike. Under this convention, with ``Rd = 0``,
``Ru = R`` and ``P`` the DARE solution of :math:`(A, B, Q, R)`, the unconstrained first move
equals the LQR law :math:`u_0 = -K x_0` for every horizon, because the tail cost is exact;
the tests check this. For the H-infinity receding-horizon form, pass the game-ARE solution
:math:`X` as ``P``.

Constraints
-----------
* Hard input bounds :math:`u_\min \le u_k \le u_\max`.
* Hard increment bounds :math:`|\Delta u_k| \le \Delta u_\max` (optional).
* Soft state bounds on the selected states (those with a finite ``x_min`` or ``x_max``):
  :math:`x_\min - \epsilon_k \le C x_k \le x_\max + \epsilon_k`, :math:`\epsilon_k \ge 0`.
  Hard state bounds would make the QP infeasible under gusts.

The slack penalty is the exact L1 term :math:`\rho^\top \epsilon` plus a small quadratic
:math:`\rho_2 \epsilon^2` (default :math:`\rho_2 = 0.1 \rho`). The quadratic has zero slope
at :math:`\epsilon = 0`, so it leaves exactness intact: once :math:`\rho` exceeds the
multipliers of the hard-bounded problem, the soft solution *is* the hard one whenever the
hard problem is feasible. Otherwise the violation is minimised instead of the QP going
infeasible. The quadratic makes the QP strictly convex in :math:`\epsilon`. Its measured
effect is small; it removed the few inaccurate "solved" steps of the pure L1 form when
:math:`x_0` starts far outside a bound. Pass ``slack_quad_weight=0`` for the pure L1 form.

Inside the QP, each slack is carried in *penalty units*, :math:`\hat\epsilon = \rho
\epsilon`: a linear cost of 1, and :math:`1/\rho` in the state rows. This matters a lot.
In state units, the :math:`\rho = 10^4` cost and the equally large multipliers of the slack
rows dominate OSQP's cost scaling and its relative dual tolerance. In the angle-loop test
with the reference beyond a bound, OSQP then hit the 200-iteration cap on 908 of 1500
steps. With the duality-gap check off it stopped instead, reporting "solved" up to 20-40 %
of the input range away from the exact QP solution (checked against a dense interior-point
solve). In penalty units the same run had 0 cap hits (23 of 1500 with gusts added) and
errors below 4 % of the range.

Slack layout (``slack_mode``): ``"per_step"`` (the default) has one slack per constrained
state dimension *and* step. Every predicted violation is penalised on its own, so the
optimiser returns into the bounds as fast as the inputs allow. ``"shared"`` has one slack
per dimension for the whole horizon, which means fewer variables, but its penalty is on the
*worst* violation only. Once a violation is unavoidable (e.g. :math:`x_0` already out of
bounds after a gust), every other step may then violate up to that amount for free. In the
angle-loop benchmark, ``"shared"`` needed the same iterations and was about 15 % faster per
solve (100 vs 116 us median).

Known limitation: when a state starts far outside a soft bound, the violated rows'
multipliers are at least :math:`\rho`, and ADMM needs many iterations to reach them. With
:math:`\rho = 10^4`, a double integrator starting 25 % above its velocity bound took more
than :math:`2 \cdot 10^4` iterations cold. With :math:`\rho = 10^3` (still exact there; the
hard problem's multipliers peak near 460) it took about 1400. Under ``max_iter`` such
steps return None, and the caller's fallback law flies them. Choose :math:`\rho` a few times
the largest multiplier of the hard-bounded problem rather than as large as possible.

Condensed QP
------------
The decision is :math:`z = [\Delta\tilde U; \hat\epsilon]`, with the inputs scaled by their
half range: :math:`\Delta u = D \Delta\tilde u`, :math:`D = \operatorname{diag}((u_\max -
u_\min)/2)` (1 for an unbounded or zero-range input). This keeps the QP well conditioned
whatever the units.

.. math::

    \min_z \tfrac12 z^\top \begin{bmatrix} 2H & 0 \\ 0 & 2\operatorname{diag}(\rho_2/\rho^2)
    \end{bmatrix} z + \begin{bmatrix} 2 g \\ \mathbf{1} \end{bmatrix}^\top z, \quad
    H = \tilde S^\top \bar Q \tilde S + \tilde T^\top \bar R_u \tilde T + \bar D \bar R_d \bar D,

where :math:`\tilde S = S \bar D`, :math:`\tilde T = T \bar D`, and :math:`\bar Q =
\operatorname{blkdiag}(Q, \dots, Q, P)`. The gradient is affine in the step data:

.. math::

    g = \tilde S^\top \bar Q (\Phi x_0 + G_u u_\text{prev} + \Omega w - R)
        + \tilde T^\top \bar R_u (\mathbf{1} u_\text{prev} - U^\text{ref}).

``H`` and the constraint matrix are constant. `condense` builds them once, with the maps
from the step data to ``g`` and to the bounds; `IncrementalMPC` then sets up OSQP, which
factorises the KKT matrix, once in its ``__init__``. Each `IncrementalMPC.solve` does two
small mat-vecs (the gradient and the free state response), fills the bound vectors in
place, updates ``q``, ``l`` and ``u``, warm-starts with the shifted previous solution
(primal and dual), and solves. The hot path talks to OSQP's compiled solver object directly
when it is available (osqp >= 1.0). The Python wrapper's ``update``/``solve`` cost about
17 us per step in bookkeeping that this loop does not need. Older versions fall back to the
public API.

Fast path. Most steps of a well-tuned loop have no active constraint, and then the QP's
solution is the unconstrained optimum, linear in the step data. `IncrementalMPC` folds it
into one matrix at construction (`AffineBoundTest`): each step first does one mat-vec over
``[1; v; R]`` that gives the first input and every constraint row, and one dot that shows
them all inside their bounds (or one comparison when that does not settle it). Only a step
that fails this test runs the general path above, unchanged. The answer is the general
path's up to rounding (products of matrices formed once instead of per step); the warm
start an accepted step leaves is formed lazily, exactly as the general path forms it.

Conventions and guarantees
--------------------------
* ``x_ref`` is ``(n,)`` for a constant reference, ``(N, n)`` for :math:`r_1 \dots r_N`, or
  ``(N + 1, n)`` for :math:`r_0 \dots r_N` (row 0 is unused: :math:`x_0` is not a decision).
* ``u_prev`` is clipped into :math:`[u_\min, u_\max]` before use. The QP is then always
  feasible (zero increments are admissible and the state bounds are soft). If the caller
  applied an out-of-bounds input (another law's), the increment bound holds relative to the
  clipped value.
* The returned :math:`u_0` is clipped into :math:`[u_\min, u_\max] \cap [u_\text{prev} -
  \Delta u_\max, u_\text{prev} + \Delta u_\max]`. OSQP satisfies constraints only to its
  tolerance (about ``eps_abs`` in scaled units); the clip makes the hard bounds exact.
* A step returns ``None`` unless OSQP reports ``solved`` or ``solved_inaccurate``, the
  solution is finite, and its input plan keeps the input bounds to within 5 % of the half
  range (status ``"inaccurate_plan"`` otherwise). The last check exists because OSQP's
  relative primal tolerance scales with the largest row activity. A large slack (a state
  far outside its bound) can make "solved" accept a plan that is plainly wrong. The
  iterates of ``max_iter_reached``/``time_limit_reached`` are kept, but only as the next
  warm start.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping, Sequence
from dataclasses import KW_ONLY, dataclass, fields
from types import MappingProxyType
from typing import Any, Literal, NamedTuple

import numpy as np
import osqp
import scipy.sparse as sp
from numpy.typing import ArrayLike

from hmmpc_offboard.types import SolveInfo

__all__ = [
    "AffineBoundTest",
    "CondensedQP",
    "IncrementalMPC",
    "MPCSpec",
    "UnconstrainedGain",
    "condense",
]

_OSQP_INF = 1e30
# Largest input-bound violation (in half-range units) tolerated in a plan OSQP calls solved.
_PLAN_TOL = 0.05
_STATUS = getattr(osqp, "SolverStatus", None)
if _STATUS is not None:  # osqp >= 1.0
    _OK_STATUS = frozenset({int(_STATUS.OSQP_SOLVED), int(_STATUS.OSQP_SOLVED_INACCURATE)})
    _KEEP_ITERATE_STATUS = frozenset(
        {int(_STATUS.OSQP_MAX_ITER_REACHED), int(_STATUS.OSQP_TIME_LIMIT_REACHED)}
    )
    _STATUS_NAME = {
        int(v): v.name.removeprefix("OSQP_").lower() for v in _STATUS.__members__.values()
    }
else:  # pragma: no cover - osqp 0.6 status values
    _OK_STATUS = frozenset({1, 2})
    _KEEP_ITERATE_STATUS = frozenset({-2, -6})
    _STATUS_NAME = {
        1: "solved",
        2: "solved_inaccurate",
        -2: "max_iter_reached",
        -6: "time_limit_reached",
        -3: "primal_infeasible",
        3: "primal_infeasible_inaccurate",
        -4: "dual_infeasible",
        4: "dual_infeasible_inaccurate",
        -5: "sigint",
        -7: "non_cvx",
        -10: "unsolved",
    }


def _all_finite(a: np.ndarray, zeros: np.ndarray | None = None) -> bool:
    """``np.isfinite(a).all()`` in one BLAS call, ~3x cheaper on these small vectors:
    0 * x is 0 for every finite x and NaN for inf and NaN, so the dot with zeros is finite
    exactly when every element is (no overflow is possible). ``zeros``: a preallocated
    zero vector of ``a``'s length (saves the allocation)."""
    return math.isfinite(float(np.dot(a, np.zeros(a.shape[0]) if zeros is None else zeros)))


# Frozen: one instance serves every step on which the unconstrained optimum is feasible.
_UNCONSTRAINED = SolveInfo(status="unconstrained_optimum", ok=True)

# `AffineBoundTest`: a sum of squares of the normalised rows at most this puts every row
# inside its bounds with a margin (|z| <= sqrt(1 - 1e-9) < 1 - 4e-10) far above rounding.
_SOS_MAX = 1.0 - 1e-9
# Bounds of the row of ones (the data's sum): finite data passes, NaN and inf fail. Its
# normalised entries (1e-150) keep products with any datum above 1e-158 normal (no subnormal
# arithmetic, which is slow on x86).
_SUM_BOUND = 1e150


class AffineBoundTest:
    r"""Rows ``y = W d`` of a step's data ``d`` tested against constant bounds, with one
    mat-vec: the per-tick fast paths of `IncrementalMPC` and `PrestabilisedMPC`.

    ``d[0]`` is the constant 1 (column 0 carries the rows' constant terms). ``y`` holds,
    in order, the ``head`` rows (outputs the caller reads, ``head_lo <= y <= head_hi``),
    a row of ones (the sum of the data, finite exactly when every datum is, up to
    overflow) and the test ``rows`` (``lo <= y <= hi``). A row with two finite bounds is
    stored normalised, ``(W d - c) / r`` with ``c`` and ``r`` the bounds' centre and half
    width, so that its test is ``|z| <= 1``. When every row is normalised a sum of squares
    ``z . z <= 1 - 1e-9`` (one dot) passes them all with a margin, NaN and inf failing it;
    otherwise (or when it does not hold) every row of ``y`` is compared with its bounds
    (one comparison into a preallocated mask). The head rows are compared only then, so
    they must follow from the test rows (as the first input follows from the input rows).
    Normalising is exact up to rounding: the decision is that of the raw rows except for a
    row within rounding of its bound.
    """

    def __init__(
        self,
        head: np.ndarray,
        head_lo: np.ndarray,
        head_hi: np.ndarray,
        rows: np.ndarray,
        lo: np.ndarray,
        hi: np.ndarray,
    ) -> None:
        nd = rows.shape[1]
        rows = np.vstack([np.ones((1, nd)), rows])
        lo = np.concatenate([[-_SUM_BOUND], np.asarray(lo, float)])
        hi = np.concatenate([[_SUM_BOUND], np.asarray(hi, float)])
        both = np.isfinite(lo) & np.isfinite(hi) & (hi > lo)
        lo_f, hi_f = np.where(both, lo, 0.0), np.where(both, hi, 0.0)
        c = 0.5 * (lo_f + hi_f)
        r = np.where(both, 0.5 * (hi_f - lo_f), 1.0)
        rows = rows.copy()
        rows[:, 0] -= c
        rows /= r[:, None]
        lo = np.where(both, -1.0, lo)
        hi = np.where(both, 1.0, hi)
        self.w = np.ascontiguousarray(np.vstack([head, rows]))
        self.sos = bool(both.all())
        h, k = head.shape[0], self.w.shape[0]
        # [lo, y, hi] in one buffer: lo <= y <= hi is its first two thirds against its last
        # two, elementwise.
        self._lyh = np.concatenate([head_lo, lo, np.zeros(k), head_hi, hi])
        self.y = self._lyh[k : 2 * k]
        self.head = self.y[:h]
        self._z = self.y[h:]
        self._ly, self._yh = self._lyh[: 2 * k], self._lyh[k:]
        self._ok = np.zeros(2 * k, bool)
        self._k2 = 2 * k

    def columns(self, n_cols: int) -> np.ndarray:
        """The matrix for data of the first ``n_cols`` entries only (the others zero)."""
        return np.ascontiguousarray(self.w[:, :n_cols])

    def passes(self, w: np.ndarray, d: np.ndarray) -> bool:
        """Fill ``y = w d`` (``w``: `w` or a `columns` matrix) and test it."""
        w.dot(d, out=self.y)
        if self.sos:
            z = self._z
            if z.dot(z) <= _SOS_MAX:
                return True
        return np.count_nonzero(np.less_equal(self._ly, self._yh, out=self._ok)) == self._k2


class UnconstrainedGain(NamedTuple):
    r"""Closed-form first move when no constraint is active.

    :math:`u_0 = K_x x_0 + K_u u_\text{prev} + K_r r + K_{u,\text{ref}} u_\text{ref} + K_w w`
    for a constant state reference ``r`` and a constant input reference.
    """

    Kx: np.ndarray
    Ku: np.ndarray
    Kr: np.ndarray
    Kuref: np.ndarray
    Kw: np.ndarray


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


def _shift_index(offset: int, steps: int, width: int) -> np.ndarray:
    """Indices that shift ``steps`` stacked ``width``-vectors one step forward (last repeated)."""
    k = np.minimum(np.arange(steps) + 1, steps - 1)
    return (offset + (k[:, None] * width + np.arange(width)[None, :])).reshape(-1)


def _readonly(arr: np.ndarray) -> np.ndarray:
    """A read-only copy of ``arr`` with its memory layout kept (a spec never aliases the
    caller's arrays, and nothing can write through it)."""
    out = arr.copy(order="K")
    out.flags.writeable = False
    return out


# ---------------------------------------------------------------------------------- spec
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
        allowed. None means no increment bound (no constraint rows).
    x_min, x_max : array_like, optional
        Soft state bounds ``(n,)``; ``-inf``/``+inf`` (or None) leaves a side free. States
        with at least one finite side get slacks.
    slack_weight : float or array_like
        Exact L1 penalty ``rho > 0`` per unit of violation and step, scalar or ``(n,)``
        (entries of unbounded states are ignored). Must exceed the constraint multipliers
        for exactness.
    slack_quad_weight : float or array_like, optional
        Quadratic slack weight ``rho_2 >= 0``; default ``0.1 * slack_weight``. It does not
        affect exactness, only the solver's convergence (see the module docstring).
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
        Q = _psd("Q", self.Q, n)
        P = Q if self.P is None else _psd("P", self.P, n)
        Rd = _psd("Rd", self.Rd, m)
        Ru = np.zeros((m, m)) if self.Ru is None else _psd("Ru", self.Ru, m)
        return {"A": A, "B": B, "horizon": N, "Q": Q, "P": P, "Rd": Rd, "Ru": Ru}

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


# ------------------------------------------------------------------------ condensed QP
@dataclass(frozen=True, eq=False)
class CondensedQP:
    r"""The condensed QP of an `MPCSpec` (module docstring, "Condensed QP"); all arrays
    read-only.

    Step data is the vector :math:`v = [x_0; u_\text{prev}; r; u_\text{ref}; w]` of length
    ``3 n + 2 m``. The QP variable is :math:`z = [\Delta\tilde U; \hat\epsilon]`
    (``nz = N m`` scaled increments, then ``neps`` slacks in penalty units). Constraint rows
    are ``[du bounds] [u bounds] [soft lower] [soft upper] [slack >= 0]``, the first block
    present only with ``du_max``.
    """

    n: int
    m: int
    N: int
    nz: int
    neps: int
    row_u: int  # first row of the input-bound block
    row_x: int  # first row of the soft-lower block
    soft_states: np.ndarray  # (ns,) indices of the soft-bounded states
    scale: np.ndarray  # (m,) input scaling D's diagonal: du = scale * du_tilde
    slack_scale: np.ndarray  # (neps,) rho per slack: eps_hat = slack_scale * eps
    # Prediction (unscaled increments): X = Phi x0 + Gu u_prev + Omega w + S dU,
    # U = 1 u_prev + T dU.
    Phi: np.ndarray  # (N n, n)
    Gamma: np.ndarray  # (N n, N m)
    Omega: np.ndarray  # (N n, n)
    Gu: np.ndarray  # (N n, m)
    T: np.ndarray  # (N m, N m)
    S: np.ndarray  # (N n, N m)
    H: np.ndarray  # (nz, nz) condensed Hessian in scaled increments
    P_qp: np.ndarray  # (nz + neps, nz + neps) OSQP's P, both triangles
    A_con: np.ndarray  # (n_con, nz + neps) constraint matrix
    q0: np.ndarray  # OSQP's q before any step: zero on increments, one on slacks
    l0: np.ndarray  # (n_con,) bounds before any step (step-dependent rows zero)
    u0: np.ndarray  # (n_con,)
    Mq: np.ndarray  # (nz, 3n+2m): q[:nz] = Mq v (+ MR R, + MUR U_ref for trajectories)
    MR: np.ndarray  # (nz, N n) state-reference trajectory term
    MUR: np.ndarray  # (nz, N m) input-reference trajectory term
    Mc: np.ndarray  # (N ns, 3n+2m): free response of the soft-bounded states
    neg_inv_2H: np.ndarray  # (nz, nz): unconstrained optimum z = neg_inv_2H q[:nz]
    shift_x: np.ndarray  # gather indices of the one-step-shifted primal warm start
    shift_y: np.ndarray  # gather indices of the one-step-shifted dual warm start
    umin_s: np.ndarray  # (m,) input bounds over scale, clipped at OSQP's infinity
    umax_s: np.ndarray
    xmin_t: np.ndarray  # (N ns,) soft bounds tiled over the horizon, OSQP's infinity
    xmax_t: np.ndarray

    @property
    def n_soft(self) -> int:
        """Number of soft-bounded states ``ns``."""
        return int(self.soft_states.size)

    @property
    def n_var(self) -> int:
        """QP variables ``nz + neps``."""
        return self.nz + self.neps

    @property
    def n_con(self) -> int:
        """Constraint rows."""
        return int(self.A_con.shape[0])


def _prediction(A: np.ndarray, B: np.ndarray, N: int) -> tuple[np.ndarray, ...]:
    """``Phi, Gamma, Omega`` of the module docstring."""
    n, m = B.shape
    powers = [np.eye(n)]
    for _ in range(N):
        powers.append(A @ powers[-1])
    Phi = np.vstack(powers[1:])
    Gamma = np.zeros((N * n, N * m))
    for i in range(N):
        for j in range(i + 1):
            Gamma[i * n : (i + 1) * n, j * m : (j + 1) * m] = powers[i - j] @ B
    Omega = np.cumsum(np.stack(powers[:N]), axis=0).reshape(N * n, n)
    return Phi, Gamma, Omega


def _constraint_rows(
    spec: MPCSpec, T: np.ndarray, Sx: np.ndarray, s: np.ndarray, sig: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int, int]:
    """Constraint matrix, its initial bounds, the dual shift indices, and the first rows of
    the input-bound and soft-lower blocks. ``Sx`` is the soft states' increment response."""
    N, m, ns = spec.horizon, spec.n_u, spec.soft_states.size
    nz, neps = N * m, sig.size
    blocks: list[np.ndarray] = []
    lo: list[np.ndarray] = []
    hi: list[np.ndarray] = []
    shift_y: list[np.ndarray] = []
    row = 0
    if spec.du_max is not None:
        blocks.append(np.hstack([np.eye(nz), np.zeros((nz, neps))]))
        lim = np.tile(np.minimum(spec.du_max / s, _OSQP_INF), N)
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
    row_x = row
    if ns:
        if spec.slack_mode == "per_step":
            E = np.eye(N * ns)
        else:
            E = np.kron(np.ones((N, 1)), np.eye(ns))
        E = E / sig[None, :]
        for sign, lo_b, hi_b in ((1.0, 0.0, _OSQP_INF), (-1.0, -_OSQP_INF, 0.0)):
            blocks.append(np.hstack([Sx, sign * E]))
            lo.append(np.full(N * ns, lo_b))
            hi.append(np.full(N * ns, hi_b))
            shift_y.append(_shift_index(row, N, ns))
            row += N * ns
        blocks.append(np.hstack([np.zeros((neps, nz)), np.eye(neps)]))
        lo.append(np.zeros(neps))
        hi.append(np.full(neps, _OSQP_INF))
        if spec.slack_mode == "per_step":
            shift_y.append(_shift_index(row, N, ns))
        else:
            shift_y.append(np.arange(row, row + neps))
        row += neps
    shift = np.concatenate(shift_y).astype(np.intp)
    return np.vstack(blocks), np.concatenate(lo), np.concatenate(hi), shift, row_u, row_x


def _qp_layout(
    spec: MPCSpec, T: np.ndarray, Sx: np.ndarray, H: np.ndarray, s: np.ndarray
) -> dict[str, Any]:
    """The `CondensedQP` fields that depend on the variable and row layout."""
    N, m, sel = spec.horizon, spec.n_u, spec.soft_states
    ns, nz = sel.size, N * m
    per_step = spec.slack_mode == "per_step"
    neps = (N * ns if per_step else ns) if ns else 0
    reps = N if per_step else 1
    # Slack variables in penalty units, eps_hat = rho * eps (see the module docstring).
    sig = np.tile(spec.slack_weight[sel], reps)
    A_con, l0, u0, shift_y, row_u, row_x = _constraint_rows(spec, T, Sx, s, sig)
    P_qp = np.zeros((nz + neps, nz + neps))
    P_qp[:nz, :nz] = 2.0 * H
    P_qp[nz:, nz:] = np.diag(2.0 * np.tile(spec.slack_quad_weight[sel], reps) / sig**2)
    shift_x = [_shift_index(0, N, m)]
    if ns:
        shift_x.append(_shift_index(nz, N, ns) if per_step else np.arange(nz, nz + neps))
    return {
        "nz": nz,
        "neps": neps,
        "row_u": row_u,
        "row_x": row_x,
        "slack_scale": sig,
        "P_qp": P_qp,
        "A_con": A_con,
        "q0": np.concatenate([np.zeros(nz), np.ones(neps)]),
        "l0": l0,
        "u0": u0,
        "shift_x": np.concatenate(shift_x).astype(np.intp),
        "shift_y": shift_y,
    }


def _hessian(
    spec: MPCSpec, St: np.ndarray, Tt: np.ndarray, Dbar: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Condensed Hessian ``H`` and the cost factors ``St' Qbar``, ``Tt' Rubar``."""
    N, n = spec.horizon, spec.n_x
    Qbar = np.kron(np.eye(N), spec.Q)
    Qbar[(N - 1) * n :, (N - 1) * n :] = spec.P
    Rub = np.kron(np.eye(N), spec.Ru)
    Rdb = np.kron(np.eye(N), spec.Rd)
    H = St.T @ Qbar @ St + Tt.T @ Rub @ Tt + Dbar @ Rdb @ Dbar
    H = 0.5 * (H + H.T)
    eig = np.linalg.eigvalsh(H)
    if eig[0] <= 1e-12 * max(1.0, eig[-1]):
        raise ValueError(
            "Rd/Ru: condensed Hessian is singular (need Rd or Ru positive definite, "
            "or Q/P and B such that every input increment is penalised)"
        )
    return H, St.T @ Qbar, Tt.T @ Rub


def condense(spec: MPCSpec) -> CondensedQP:
    """Build the condensed QP of ``spec`` (pure: numpy in, numpy out, read-only arrays).

    Raises
    ------
    ValueError
        ``"Rd/Ru: ..."`` when the condensed Hessian is singular (some input increment is
        not penalised at all).
    """
    n, m, N = spec.n_x, spec.n_u, spec.horizon
    sel = spec.soft_states
    # Input scaling: the decision is du / s with s the half range.
    rng = 0.5 * (spec.u_max - spec.u_min)
    s = np.where(np.isfinite(rng) & (rng > 0.0), rng, 1.0)

    Phi, Gamma, Omega = _prediction(spec.A, spec.B, N)
    ones_m = np.kron(np.ones((N, 1)), np.eye(m))
    ones_n = np.kron(np.ones((N, 1)), np.eye(n))
    T = np.kron(np.tril(np.ones((N, N))), np.eye(m))
    Dbar = np.kron(np.eye(N), np.diag(s))
    Gu = Gamma @ ones_m
    S = Gamma @ T
    St = S @ Dbar
    Tt = T @ Dbar
    H, StQ, TtR = _hessian(spec, St, Tt, Dbar)
    # Gradient times 2 (OSQP's 1/2 z'Pz convention), affine in the step data
    # v = [x0, u_prev, r, u_ref, w].
    Mq = 2.0 * np.hstack(
        [StQ @ Phi, StQ @ Gu + TtR @ ones_m, -StQ @ ones_n, -TtR @ ones_m, StQ @ Omega]
    )
    C = np.kron(np.eye(N), np.eye(n)[sel])
    Mc = np.hstack([C @ Phi, C @ Gu, np.zeros((N * sel.size, n + m)), C @ Omega])
    qp = CondensedQP(
        n=n,
        m=m,
        N=N,
        soft_states=sel,
        scale=s,
        Phi=Phi,
        Gamma=Gamma,
        Omega=Omega,
        Gu=Gu,
        T=T,
        S=S,
        H=H,
        Mq=np.ascontiguousarray(Mq),
        MR=np.ascontiguousarray(-2.0 * StQ),
        MUR=np.ascontiguousarray(-2.0 * TtR),
        Mc=np.ascontiguousarray(Mc),
        neg_inv_2H=-np.linalg.inv(2.0 * H),
        umin_s=np.maximum(spec.u_min / s, -_OSQP_INF),
        umax_s=np.minimum(spec.u_max / s, _OSQP_INF),
        xmin_t=np.tile(np.maximum(spec.x_min[sel], -_OSQP_INF), N),
        xmax_t=np.tile(np.minimum(spec.x_max[sel], _OSQP_INF), N),
        **_qp_layout(spec, T, C @ St, H, s),
    )
    return _lock_arrays(qp)


def _lock_arrays(qp: CondensedQP) -> CondensedQP:
    """Make every array of ``qp`` read-only (condense built them all: no caller's data)."""
    for f in fields(qp):
        value = getattr(qp, f.name)
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    return qp


# ----------------------------------------------------------------------------- solver
class _OSQPResult(NamedTuple):
    status_val: int
    iterations: int
    time_s: float
    x: np.ndarray
    y: np.ndarray


class IncrementalMPC:
    r"""Constrained incremental MPC, condensed, solved by OSQP (see the module docstring).

    Parameters
    ----------
    spec : MPCSpec
        The validated problem; `condense` turns it into the QP that OSQP is set up with,
        once, here.

    Raises
    ------
    ValueError
        When the condensed Hessian is singular (``"Rd/Ru: ..."``, from `condense`); every
        other wrong value is refused when the `MPCSpec` is built.
    TypeError
        When ``spec`` is not an `MPCSpec`.
    """

    def __init__(self, spec: MPCSpec) -> None:
        if not isinstance(spec, MPCSpec):
            raise TypeError(f"spec: expected an MPCSpec, got {type(spec).__name__}")
        self._spec = spec
        qp = condense(spec)
        self._init_buffers(spec, qp)
        self._init_solver(spec, qp)
        self._init_fast(qp)

    def _init_buffers(self, spec: MPCSpec, qp: CondensedQP) -> None:
        """Per-step buffers (filled in place by solve) and the problem data solve reads."""
        n, m, N, ns, nz = qp.n, qp.m, qp.N, qp.n_soft, qp.nz
        nv = 3 * n + 2 * m
        # The fast path's data [1; v; R] (`_init_fast`): a constant 1, the step data v and a
        # state-reference trajectory R.
        self._vr = np.zeros(1 + nv + N * n)
        self._vr[0] = 1.0
        self._d_v = self._vr[: 1 + nv]
        self._v = self._vr[1 : 1 + nv]
        self._r_buf = self._vr[1 + nv :]
        self._pack_v = struct.Struct(f"{nv}d").pack_into
        self._v_zeros = np.zeros(3 * n + 2 * m)  # for `_all_finite`
        self._up_view = self._v[n : n + m]  # u_prev inside v
        self._q = qp.q0.copy()
        # [l, A z, u] in one buffer: the shortcut's feasibility test `l <= A z <= u` is then
        # one comparison of its first two thirds against its last two.
        nc = qp.n_con
        self._lzu = np.concatenate([qp.l0, np.zeros(nc), qp.u0])
        self._l = self._lzu[:nc]
        self._u = self._lzu[2 * nc :]
        self._q_g = self._q[:nz]
        self._c = np.zeros(N * ns)
        self._tmp_m = np.zeros(m)
        self._z = np.zeros(qp.n_var)
        self._y = np.zeros(qp.n_con)
        self._ws_x = np.zeros(qp.n_var)
        self._ws_y = np.zeros(qp.n_con)
        self._shift_x = qp.shift_x
        self._shift_y = qp.shift_y
        self._lu_view = self._l[qp.row_u : qp.row_u + nz].reshape(N, m)
        self._uu_view = self._u[qp.row_u : qp.row_u + nz].reshape(N, m)
        self._l_x = self._l[qp.row_x : qp.row_x + N * ns]
        self._u_x = self._u[qp.row_x + N * ns : qp.row_x + 2 * N * ns]
        self._xmin_t, self._xmax_t = qp.xmin_t, qp.xmax_t
        self._Mq, self._Mc, self._MR, self._MUR = qp.Mq, qp.Mc, qp.MR, qp.MUR
        self._n, self._m, self._N, self._ns, self._nz = n, m, N, ns, nz
        self._sel = qp.soft_states
        self._sig = qp.slack_scale
        self._per_step = spec.slack_mode == "per_step"
        self._last_ok = False
        self._s = qp.scale
        self._inv_s = 1.0 / qp.scale
        self._umin, self._umax = spec.u_min, spec.u_max
        self._umin_s, self._umax_s = qp.umin_s, qp.umax_s
        self._dumax = np.full(m, np.inf) if spec.du_max is None else spec.du_max
        self._has_du = spec.du_max is not None
        self._w = spec.affine
        self._H = qp.H
        # The unconstrained optimum and the constraint rows it must satisfy: when no
        # constraint would be active it IS the QP's solution (convex QP, KKT with zero
        # multipliers), and OSQP's ~20-90 us are not spent. Most ticks of a well-tuned loop
        # are like that.
        self._skip = spec.skip_inactive
        self._neg_inv_P = qp.neg_inv_2H
        self._az = self._lzu[nc : 2 * nc]
        self._lz, self._zu_u = self._lzu[: 2 * nc], self._lzu[nc:]
        self._zu = np.zeros(nz)
        self._az_ok = np.zeros(2 * nc, bool)
        # The shortcut's first input and its clip on Python floats (m is 3 or 4): the same
        # IEEE operations as the array expressions in `_clip_output`, without ~8 ufunc calls.
        self._s_l = np.broadcast_to(np.asarray(self._s, float), (m,)).tolist()
        self._umin_l = np.broadcast_to(np.asarray(self._umin, float), (m,)).tolist()
        self._umax_l = np.broadcast_to(np.asarray(self._umax, float), (m,)).tolist()
        self._dumax_l = np.broadcast_to(np.asarray(self._dumax, float), (m,)).tolist()
        self._warm = spec.warm_start
        self._have_ws = False
        # Slices of the step-data vector v = [x0, u_prev, r, u_ref, w].
        self._sl_x = slice(0, n)
        self._sl_u = slice(n, n + m)
        self._sl_r = slice(n + m, 2 * n + m)
        self._sl_ur = slice(2 * n + m, 2 * n + 2 * m)
        self._sl_w = slice(2 * n + 2 * m, 3 * n + 2 * m)

    def _init_solver(self, spec: MPCSpec, qp: CondensedQP) -> None:
        """Set OSQP up once (this factorises the KKT matrix)."""
        Acon = sp.csc_matrix(qp.A_con)
        Pqp = sp.triu(sp.csc_matrix(qp.P_qp), format="csc")
        self._A_du = np.ascontiguousarray(Acon.toarray()[:, : qp.nz])
        new_api = _STATUS is not None
        settings: dict[str, Any] = {
            "verbose": False,
            "polishing" if new_api else "polish": False,
            "warm_starting" if new_api else "warm_start": self._warm,
            "eps_abs": spec.eps_abs,
            "eps_rel": spec.eps_rel,
            "max_iter": spec.max_iter,
            "check_termination": spec.check_termination,
            # The QP is feasible and bounded by construction (clipped u_prev, soft state
            # bounds, positive-definite Hessian), so an infeasibility certificate can only be
            # a false alarm on a large slack; keep the detection from firing on one.
            "eps_prim_inf": 1e-12,
            "eps_dual_inf": 1e-12,
        }
        if spec.time_limit_s > 0.0:
            settings["time_limit"] = spec.time_limit_s
        settings.update(spec.osqp_settings)
        self._osqp = osqp.OSQP()
        self._osqp.setup(Pqp, self._q.copy(), Acon, self._l.copy(), self._u.copy(), **settings)
        raw = getattr(self._osqp, "_solver", None)
        self._raw = (
            raw
            if all(
                hasattr(raw, a)
                for a in ("update_data_vec", "warm_start", "solve", "info", "solution")
            )
            else None
        )

    def _init_fast(self, qp: CondensedQP) -> None:
        r"""The unconstrained step folded into one matrix, for the per-tick fast path.

        With the data ``d = [1; v; R]`` (``R`` a state-reference trajectory, zero when the
        reference is constant) the unconstrained optimum is :math:`z^* = -(2H)^{-1} (M_q v
        + M_R R) = G d`, and every quantity `_unconstrained_step` tests or returns is
        linear in ``d``:

        * ``u0 = u_prev + s z*[:m]`` (the output, before its clip);
        * the increment rows ``z*`` against their constant bounds;
        * the input rows ``T z*`` against ``u_min/s - u_prev/s .. u_max/s - u_prev/s``,
          i.e. ``T z* + u_prev/s`` against constant bounds;
        * the soft rows ``S_x z*`` against ``x_min - c .. x_max - c`` with ``c = M_c v``,
          i.e. ``S_x z* + M_c v`` against constant bounds (the lower and upper blocks have
          the same rows; the slack rows are ``0 <= 0`` with zero slack).

        So one `AffineBoundTest` (one mat-vec, then one dot or one comparison) decides the
        step: the same decision and the same ``u0`` as the general path up to rounding
        (the matrices are products formed once instead of per step). A step it does not
        accept (a bound active, non-finite data, a value within rounding of a bound) goes
        through the general path unchanged, so OSQP, the finiteness check and the fallbacks
        behave as before. The accepted step's warm start (``z = [z*; 0]``, ``y = 0``) is
        formed lazily, exactly as the general path forms it, from a copy of its data: only
        an OSQP solve and `last_slack` / `last_input_plan` read it.
        """
        self._pending = None  # None, or whether the pending step had a trajectory R
        self._vr_prev = np.zeros_like(self._vr)
        self._zu_tmp = np.zeros(self._nz)
        self._qg_tmp = np.zeros(self._nz)
        if not self._skip:
            self._fast = None
            return
        n, m, N, nz, ns = self._n, self._m, self._N, self._nz, self._ns
        nv = 3 * n + 2 * m
        nd = 1 + nv + N * n
        # z* = G d, column 0 (the constant) zero.
        G = np.hstack([np.zeros((nz, 1)), qp.neg_inv_2H @ np.hstack([qp.Mq, qp.MR])])
        s = np.broadcast_to(np.asarray(qp.scale, float), (m,))
        up = slice(1 + n, 1 + n + m)  # u_prev's columns
        # Head: u0, held inside the input bounds (what makes the clip without an increment
        # bound the identity; the input rows of step 0 imply it).
        head = s[:, None] * G[:m]
        head[:, up] += np.eye(m)
        # u_prev inside the input bounds (`_load_packed` does not clip it).
        e_up = np.zeros((m, nd))
        e_up[:, up] = np.eye(m)
        rows, lo, hi = [e_up], [self._umin], [self._umax]
        A = self._A_du
        if self._has_du:
            rows.append(G)
            lo.append(qp.l0[:nz])
            hi.append(qp.u0[:nz])
        r_u = slice(qp.row_u, qp.row_u + nz)
        off_u = np.zeros((nz, nd))
        off_u[:, up] = np.tile(np.diag(1.0 / s), (N, 1))
        rows.append(A[r_u] @ G + off_u)
        lo.append(np.tile(self._umin_s, N))
        hi.append(np.tile(self._umax_s, N))
        if ns:
            r_x = slice(qp.row_x, qp.row_x + N * ns)
            off_x = np.zeros((N * ns, nd))
            off_x[:, 1 : 1 + nv] = qp.Mc
            rows.append(A[r_x] @ G + off_x)
            lo.append(qp.xmin_t)
            hi.append(qp.xmax_t)
        self._fast = test = AffineBoundTest(
            head,
            np.asarray(self._umin, float),
            np.asarray(self._umax, float),
            np.vstack(rows),
            np.concatenate(lo),
            np.concatenate(hi),
        )
        # The two data layouts: [1; v] (constant reference) and [1; v; R].
        self._W_v = test.columns(1 + nv)
        self._W_vr = test.w
        self._f_u0 = test.head

    def _fast_step(self, traj: bool) -> list[float] | None:
        """The first input of the folded unconstrained step (`_init_fast`) on the loaded
        data, as floats, or None when the general path must decide."""
        test = self._fast
        if not (test.passes(self._W_vr, self._vr) if traj else test.passes(self._W_v, self._d_v)):
            return None
        self._vr_prev[:] = self._vr
        self._pending = traj
        self._have_ws = True
        self._last_ok = True
        u_l = self._f_u0.tolist()
        if not self._has_du:
            # The test holds u0 inside [u_min, u_max]: `_clip_output` is the identity.
            return u_l  # type: ignore[no-any-return]
        # `_unconstrained_step`'s clip with the increment bound, on floats.
        lo_l, hi_l = self._umin_l, self._umax_l
        up_l = self._up_view.tolist()
        du_l = self._dumax_l
        return [
            min(
                max(u_l[i], max(lo_l[i], up_l[i] - du_l[i])),
                min(hi_l[i], up_l[i] + du_l[i]),
            )
            for i in range(self._m)
        ]

    def _materialise(self) -> None:
        """Form the warm start of a step the fast path accepted, exactly as
        `_unconstrained_step` forms it (``z = [z*; 0]``, ``y = 0``)."""
        traj = self._pending
        if traj is None:
            return
        self._pending = None
        nv = 3 * self._n + 2 * self._m
        d = self._vr_prev
        q_g = self._qg_tmp
        np.dot(self._Mq, d[1 : 1 + nv], out=q_g)
        if traj:
            q_g += self._MR @ d[1 + nv :]
        zu = self._zu_tmp
        np.dot(self._neg_inv_P, q_g, out=zu)
        z = self._z
        z[: self._nz] = zu
        if self._ns:
            z[self._nz :] = 0.0
        self._y.fill(0.0)

    # ------------------------------------------------------------------------------------
    @property
    def spec(self) -> MPCSpec:
        """The problem this controller was built from."""
        return self._spec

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
        """Indices of the soft-bounded states (the column order of `last_slack`)."""
        return self._sel.copy()

    @property
    def last_slack(self) -> np.ndarray:
        """Slacks of the last solve in state units, clipped at zero.

        ``(N, n_s)`` for ``"per_step"`` (row ``k`` belongs to ``x_{k+1}``), ``(1, n_s)`` for
        ``"shared"``; all NaN when the last solve returned None (or none has run).
        """
        rows = self._N if self._per_step else 1
        if not self._last_ok:
            return np.full((rows, self._ns), np.nan)
        self._materialise()
        return np.maximum(self._z[self._nz :] / self._sig, 0.0).reshape(rows, self._ns)

    @property
    def last_input_plan(self) -> np.ndarray:
        """Absolute inputs ``(N, m)`` planned by the last solve (before the output clip);
        all NaN when it returned None (or none has run)."""
        if not self._last_ok:
            return np.full((self._N, self._m), np.nan)
        self._materialise()
        du = self._z[: self._nz].reshape(self._N, self._m) * self._s
        return self._v[self._sl_u] + np.cumsum(du, axis=0)

    def reset(self) -> None:
        """Drop the warm start: the next solve starts from zero primal and dual iterates."""
        self._z.fill(0.0)
        self._y.fill(0.0)
        self._have_ws = False
        self._pending = None

    def unconstrained_gain(self) -> UnconstrainedGain:
        r"""Closed-form first move of the problem without any constraint.

        Returns
        -------
        UnconstrainedGain
            Matrices such that :math:`u_0 = K_x x_0 + K_u u_\text{prev} + K_r r +
            K_{u,\text{ref}} u_\text{ref} + K_w w` (constant references). `solve` returns
            the same value when no bound is active and ``u_prev`` lies within the input
            bounds.
        """
        # z* = -H^-1 g with g = Mq v / 2, and u0 = u_prev + s * z*[:m].
        K = -(self._s[:, None] * np.linalg.solve(self._H, 0.5 * self._Mq)[: self._m])
        return UnconstrainedGain(
            Kx=K[:, self._sl_x].copy(),
            Ku=K[:, self._sl_u] + np.eye(self._m),
            Kr=K[:, self._sl_r].copy(),
            Kuref=K[:, self._sl_ur].copy(),
            Kw=K[:, self._sl_w].copy(),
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
            Input applied at the previous step ``(m,)``; it is clipped into the input bounds.
        x_ref : array_like
            State reference: ``(n,)`` constant, ``(N, n)`` for steps ``1..N``, or
            ``(N+1, n)`` for steps ``0..N``.
        u_ref : array_like, optional
            Input reference for the ``Ru`` term: ``(m,)`` or ``(N, m)``; default zero.
        affine : array_like, optional
            Affine term ``w`` ``(n,)`` for this step; default the spec's.

        Returns
        -------
        u0 : numpy.ndarray or None
            First absolute input ``(m,)`` (not the increment), or None when OSQP did not
            return a usable solution (see ``info.status``).
        info : SolveInfo
            Status string, ``ok``, OSQP iterations, and OSQP's reported update + solve time.

        Raises
        ------
        ValueError
            On wrongly shaped inputs only; never on solver outcomes or non-finite data.
        """
        R_traj, U_traj = self._load_step(x0, u_prev, x_ref, u_ref, affine)
        return self._solve_loaded(R_traj, U_traj)

    def solve_packed(
        self, step: Sequence[float], r_traj: np.ndarray | None = None
    ) -> tuple[np.ndarray | None, SolveInfo]:
        """`solve` with a constant input reference, the step data given flat as one
        sequence of ``3 n + 2 m`` floats ``[x0, u_prev, x_ref, u_ref, affine]`` (the same
        values as the arguments of `solve`): for per-tick callers that hold these as Python
        floats, one buffer fill instead of an array per argument and the shape checks.

        ``r_traj``, optional: a state-reference trajectory, ``(N, n)`` or ``(N + 1, n)``
        as `solve`'s ``x_ref``; the reference at step k is then ``x_ref + r_traj[k]``, so
        pass zeros for ``x_ref`` to follow ``r_traj`` alone (what `solve` does with it).

        Raises ValueError when ``step`` or ``r_traj`` has the wrong length or shape.
        """
        traj = self._load_packed(step, r_traj)
        return self._solve_loaded(self._r_buf if traj else None, None)

    def solve_packed_floats(
        self, step: Sequence[float], r_traj: np.ndarray | None = None
    ) -> tuple[list[float] | None, SolveInfo]:
        """`solve_packed` with the input returned as a list of ``m`` Python floats (the
        same values), for callers that go on in floats."""
        traj = self._load_packed(step, r_traj)
        self._last_ok = False
        if self._fast is not None:
            u = self._fast_step(traj)
            if u is not None:
                return u, _UNCONSTRAINED
        u0, info = self._solve_general(self._r_buf if traj else None, None)
        return (None if u0 is None else u0.tolist()), info

    def _load_packed(self, step: Sequence[float], r_traj: np.ndarray | None) -> bool:
        """Fill ``v`` from ``step`` and the trajectory buffer from ``r_traj``; whether
        there is a trajectory."""
        v = self._v
        if len(step) != v.shape[0]:
            raise ValueError(f"step: expected {v.shape[0]} floats, got {len(step)}")
        try:
            # struct writes the floats straight into v: about half the cost of v[:] = step.
            self._pack_v(v, 0, *step)
        except struct.error as exc:
            raise ValueError(f"step: {exc}") from None
        # u_prev is not clipped here: the fast path's test holds it inside the input bounds
        # (every step of a loop that applies this MPC's own output), and the general path
        # clips it (`_solve_general`).
        if r_traj is None:
            return False
        N, n = self._N, self._n
        if r_traj.shape == (N + 1, n):
            r_traj = r_traj[1:]
        elif r_traj.shape != (N, n):
            raise ValueError(f"r_traj: expected shape ({N}, {n}) or ({N + 1}, {n})")
        self._r_buf.reshape(N, n)[:] = r_traj
        return True

    def _solve_loaded(
        self, R_traj: np.ndarray | None, U_traj: np.ndarray | None
    ) -> tuple[np.ndarray | None, SolveInfo]:
        """The step whose data is in ``v`` (and the trajectories, None where constant)."""
        self._last_ok = False
        if self._fast is not None and U_traj is None:
            u = self._fast_step(R_traj is not None)
            if u is not None:
                return np.array(u), _UNCONSTRAINED
        return self._solve_general(R_traj, U_traj)

    def _solve_general(
        self, R_traj: np.ndarray | None, U_traj: np.ndarray | None
    ) -> tuple[np.ndarray | None, SolveInfo]:
        """`_solve_loaded` without the fast path: ``u_prev`` clipped into the input bounds
        (`_load_step` has; `_load_packed` leaves it to here), finiteness, the shortcut,
        OSQP."""
        self._last_ok = False
        up = self._up_view
        np.maximum(up, self._umin, out=up)
        np.minimum(up, self._umax, out=up)  # NaN propagates to the finiteness check
        if not (
            _all_finite(self._v, self._v_zeros)
            and (R_traj is None or _all_finite(R_traj))
            and (U_traj is None or _all_finite(U_traj))
        ):
            return None, SolveInfo(status="non_finite", ok=False)
        self._update_qp_data(up, R_traj, U_traj)
        if self._skip:
            shortcut = self._unconstrained_step(up)
            if shortcut is not None:
                return shortcut
        return self._finish(self._run_osqp(*self._warm_start_point()), up)

    def _load_step(
        self,
        x0: ArrayLike,
        u_prev: ArrayLike,
        x_ref: ArrayLike,
        u_ref: ArrayLike | None,
        affine: ArrayLike | None,
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Check the shapes and fill the step data ``v`` (``u_prev`` clipped into the input
        bounds); return the flattened reference trajectories, None where constant."""
        n, m = self._n, self._m
        v = self._v
        x0 = np.asarray(x0, dtype=float)
        u_prev = np.asarray(u_prev, dtype=float)
        x_ref = np.asarray(x_ref, dtype=float)
        if x0.shape != (n,):
            raise ValueError(f"x0: expected shape ({n},), got {x0.shape}")
        if u_prev.shape != (m,):
            raise ValueError(f"u_prev: expected shape ({m},), got {u_prev.shape}")
        v[:n] = x0
        up = v[self._sl_u]
        np.maximum(u_prev, self._umin, out=up)
        np.minimum(up, self._umax, out=up)  # NaN propagates to the finiteness check
        R_traj, U_traj = self._load_references(x_ref, u_ref)
        if affine is None:
            v[self._sl_w] = self._w
        else:
            affine = np.asarray(affine, dtype=float)
            if affine.shape != (n,):
                raise ValueError(f"affine: expected shape ({n},), got {affine.shape}")
            v[self._sl_w] = affine
        return R_traj, U_traj

    def _load_references(
        self, x_ref: np.ndarray, u_ref: ArrayLike | None
    ) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Constant references go into ``v`` (trajectories leave zeros there); return the
        flattened trajectories, None where the reference is constant."""
        n, m, N = self._n, self._m, self._N
        v = self._v
        R_traj = None
        if x_ref.ndim == 1:
            if x_ref.shape != (n,):
                raise ValueError(f"x_ref: expected shape ({n},), ({N}, {n}) or ({N + 1}, {n})")
            v[self._sl_r] = x_ref
        else:
            if x_ref.shape == (N + 1, n):
                x_ref = x_ref[1:]
            elif x_ref.shape != (N, n):
                raise ValueError(f"x_ref: expected shape ({n},), ({N}, {n}) or ({N + 1}, {n})")
            v[self._sl_r] = 0.0
            # Into the buffer after v, where the fast path reads it.
            R_traj = self._r_buf
            R_traj.reshape(N, n)[:] = x_ref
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
                raise ValueError(f"u_ref: expected shape ({m},) or ({N}, {m}), got {u_ref.shape}")
        return R_traj, U_traj

    def _update_qp_data(
        self, up: np.ndarray, R_traj: np.ndarray | None, U_traj: np.ndarray | None
    ) -> None:
        """Linear term and bounds of this step, in place."""
        v = self._v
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

    def _unconstrained_step(self, up: np.ndarray) -> tuple[np.ndarray, SolveInfo] | None:
        """The unconstrained optimum when it keeps every constraint row, else None."""
        zu, ok = self._zu, self._az_ok
        np.dot(self._neg_inv_P, self._q_g, out=zu)
        np.dot(self._A_du, zu, out=self._az)
        # ``(az >= l).all() and (az <= u).all()`` (NaN fails both) as one comparison of
        # [l, az] with [az, u] (views of one buffer) and count_nonzero: ndarray.all's Python
        # wrapper costs ~1 us a call on these short rows.
        if np.count_nonzero(np.less_equal(self._lz, self._zu_u, out=ok)) != ok.shape[0]:
            return None
        z = self._z
        z[: self._nz] = zu
        if self._ns:
            z[self._nz :] = 0.0
        self._y.fill(0.0)
        self._pending = None  # z and y are this step's
        self._have_ws = True
        self._last_ok = True
        # u0 = up + s * zu[:m], then `_clip_output`, element by element on floats (max/min
        # pass NaN through as np.maximum/np.minimum do).
        m = self._m
        up_l = up.tolist()
        zu_l = zu[:m].tolist()
        s_l, lo_l, hi_l = self._s_l, self._umin_l, self._umax_l
        if self._has_du:
            du_l = self._dumax_l
            out = [
                min(
                    max(up_l[i] + s_l[i] * zu_l[i], max(lo_l[i], up_l[i] - du_l[i])),
                    min(hi_l[i], up_l[i] + du_l[i]),
                )
                for i in range(m)
            ]
        else:
            out = [min(max(up_l[i] + s_l[i] * zu_l[i], lo_l[i]), hi_l[i]) for i in range(m)]
        return np.array(out), _UNCONSTRAINED

    def _clip_output(self, u0: np.ndarray, up: np.ndarray) -> None:
        """Clip ``u0`` in place into the input bounds and the increment bound about ``up``."""
        if not self._has_du:
            # The increment bound is infinite: max(u_min, up - inf) is u_min exactly, so
            # the four ufunc calls that would compute it are skipped.
            np.maximum(u0, self._umin, out=u0)
            np.minimum(u0, self._umax, out=u0)
            return
        dum = self._dumax
        np.maximum(u0, np.maximum(self._umin, up - dum), out=u0)
        np.minimum(u0, np.minimum(self._umax, up + dum), out=u0)

    def _warm_start_point(self) -> tuple[np.ndarray, np.ndarray]:
        """Primal and dual warm start.

        The previous plan (primal and dual) shifted one step, the last increment zero (hold
        the input); zeros after reset(). Making the slacks and their multipliers consistent
        with the shifted plan rolled out from the new x0 was tried and raised iteration
        counts.
        """
        if not self._have_ws:
            return self._z, self._y
        self._materialise()
        ws_x, ws_y = self._ws_x, self._ws_y
        np.take(self._z, self._shift_x, out=ws_x)
        ws_x[(self._N - 1) * self._m : self._N * self._m] = 0.0
        np.take(self._y, self._shift_y, out=ws_y)
        return ws_x, ws_y

    def _run_osqp(self, ws_x: np.ndarray, ws_y: np.ndarray) -> _OSQPResult:
        """Update OSQP's vectors, warm-start it and solve."""
        raw = self._raw
        if raw is None:  # pragma: no cover - wrappers without the raw solver object
            return self._run_osqp_public(ws_x, ws_y)
        raw.update_data_vec(q=self._q, l=self._l, u=self._u)
        if self._warm:
            raw.warm_start(ws_x, ws_y)
        raw.solve()
        info = raw.info
        sol = raw.solution
        return _OSQPResult(
            int(info.status_val),
            int(info.iter),
            float(info.solve_time + info.update_time),
            sol.x,
            sol.y,
        )

    def _run_osqp_public(
        self, ws_x: np.ndarray, ws_y: np.ndarray
    ) -> _OSQPResult:  # pragma: no cover - public-API path
        """`_run_osqp` through OSQP's public Python API (older wrappers)."""
        self._osqp.update(q=self._q, l=self._l, u=self._u)
        if self._warm:
            self._osqp.warm_start(x=ws_x, y=ws_y)
        res = self._osqp.solve(raise_error=False) if _STATUS else self._osqp.solve()
        return _OSQPResult(
            int(res.info.status_val),
            int(res.info.iter),
            float(res.info.solve_time + getattr(res.info, "update_time", 0.0)),
            res.x,
            res.y,
        )

    def _finish(self, res: _OSQPResult, up: np.ndarray) -> tuple[np.ndarray | None, SolveInfo]:
        """Accept OSQP's answer (clipped) or keep its iterate as the next warm start."""
        status_val, iters, t_s, x, y = res
        if status_val in _OK_STATUS:
            return self._accept(res, up)
        if status_val in _KEEP_ITERATE_STATUS and np.isfinite(x).all() and np.isfinite(y).all():
            self._z[:] = x
            self._y[:] = y
            self._have_ws = True
        else:
            self.reset()
        return None, SolveInfo(
            status=_STATUS_NAME.get(status_val, f"osqp_status_{status_val}"),
            ok=False,
            iterations=iters,
            solve_time_s=t_s,
        )

    def _accept(self, res: _OSQPResult, up: np.ndarray) -> tuple[np.ndarray | None, SolveInfo]:
        """A solved status: reject a non-finite or bound-breaking plan, else clip ``u0``."""
        N, m = self._N, self._m
        z = self._z
        z[:] = res.x
        u0 = up + self._s * z[:m]
        if not np.isfinite(u0).all():
            self.reset()
            return None, SolveInfo(
                status="non_finite_solution",
                ok=False,
                iterations=res.iterations,
                solve_time_s=res.time_s,
            )
        # OSQP's relative primal tolerance grows with the largest row activity, which a
        # large slack dominates; reject a "solved" plan that breaks the input bounds.
        xi = np.cumsum(z[: self._nz].reshape(N, m), axis=0)
        if max((self._lu_view - xi).max(), (xi - self._uu_view).max()) > _PLAN_TOL:
            self.reset()
            return None, SolveInfo(
                status="inaccurate_plan",
                ok=False,
                iterations=res.iterations,
                solve_time_s=res.time_s,
            )
        self._y[:] = res.y
        self._have_ws = True
        self._last_ok = True
        self._clip_output(u0, up)
        return u0, SolveInfo(
            status=_STATUS_NAME[res.status_val],
            ok=True,
            iterations=res.iterations,
            solve_time_s=res.time_s,
        )
