"""`IncrementalMPC`: the constrained incremental MPC, one receding-horizon step per call.

What this module owns: the per-step state of the MPC (step-data buffers, warm start, last
solution), loading a step's data, the general path (linear term and bounds in place, the
unconstrained shortcut, OSQP through `OSQPBackend`, the checks on its answer) and the
folded fast path that most steps take (`unconstrained_test`). The formulation, the
conventions and the guarantees are in docs/mpc.md. It never raises on a solver outcome: a
failed step returns None plus a `~hmmpc_offboard.types.SolveInfo` that says why.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from hmmpc_offboard.control.mpc.condensed import CondensedQP, condense
from hmmpc_offboard.control.mpc.fastpath import unconstrained_test
from hmmpc_offboard.control.mpc.osqp_backend import (
    KEEP_ITERATE_STATUS,
    OK_STATUS,
    STATUS_NAME,
    OSQPBackend,
    OSQPResult,
)
from hmmpc_offboard.control.mpc.spec import MPCSpec
from hmmpc_offboard.types import SolveInfo

__all__ = ["IncrementalMPC", "UnconstrainedGain"]

# Largest input-bound violation (in half-range units) tolerated in a plan OSQP calls solved.
_PLAN_TOL = 0.05


def _all_finite(a: np.ndarray, zeros: np.ndarray | None = None) -> bool:
    """``np.isfinite(a).all()`` in one BLAS call, ~3x cheaper on these small vectors:
    0 * x is 0 for every finite x and NaN for inf and NaN, so the dot with zeros is finite
    exactly when every element is (no overflow is possible). ``zeros``: a preallocated
    zero vector of ``a``'s length (saves the allocation)."""
    return math.isfinite(float(np.dot(a, np.zeros(a.shape[0]) if zeros is None else zeros)))


# Frozen: one instance serves every step on which the unconstrained optimum is feasible.
_UNCONSTRAINED = SolveInfo(status="unconstrained_optimum", ok=True)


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


class IncrementalMPC:
    r"""Constrained incremental MPC, condensed, solved by OSQP (docs/mpc.md).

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
        # The fast path's data [1; v; R; U] (`_init_fast`): a constant 1, the step data v, a
        # state-reference trajectory R and an input-reference trajectory U.
        self._vr = np.zeros(1 + nv + N * n + N * m)
        self._vr[0] = 1.0
        self._d_v = self._vr[: 1 + nv]
        self._d_vr = self._vr[: 1 + nv + N * n]
        self._v = self._vr[1 : 1 + nv]
        self._r_buf = self._vr[1 + nv : 1 + nv + N * n]
        self._ur_buf = self._vr[1 + nv + N * n :]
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
        nb = qp.nb
        self._lu_view = self._l[qp.row_u : qp.row_u + nz].reshape(nb, m)
        self._uu_view = self._u[qp.row_u : qp.row_u + nz].reshape(nb, m)
        self._nb, self._block_len = nb, qp.block_len
        # The warm start's last move is zeroed (hold the input) only where it was shifted
        # one step (no blocking: `condensed._move_shift`).
        self._ws_hold = slice((N - 1) * m, N * m) if spec.blocks is None else slice(0, 0)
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
        self._have_ws = False
        # Slices of the step-data vector v = [x0, u_prev, r, u_ref, w].
        self._sl_x = slice(0, n)
        self._sl_u = slice(n, n + m)
        self._sl_r = slice(n + m, 2 * n + m)
        self._sl_ur = slice(2 * n + m, 2 * n + 2 * m)
        self._sl_w = slice(2 * n + 2 * m, 3 * n + 2 * m)

    def _init_solver(self, spec: MPCSpec, qp: CondensedQP) -> None:
        """Set OSQP up once (this factorises the KKT matrix) on the buffers ``q, l, u``."""
        self._backend = OSQPBackend(spec, qp, self._q, self._l, self._u)
        # Dense increment columns of the constraint matrix, as OSQP holds it.
        self._A_du = np.ascontiguousarray(self._backend.A_con.toarray()[:, : qp.nz])

    def _init_fast(self, qp: CondensedQP) -> None:
        """The per-tick fast path (docs/mpc.md#fast-path): the unconstrained step folded
        into one `AffineBoundTest` (`unconstrained_test`), None when the spec turns the
        shortcut off (tests also set ``_fast = None`` to compare with the general path).

        A step the test does not accept (a bound active, non-finite data, a value within
        rounding of a bound) goes through the general path unchanged, so OSQP, the
        finiteness check and the fallbacks behave as before. The accepted step's warm
        start (``z = [z*; 0]``, ``y = 0``) is formed lazily (`_materialise`), exactly as
        the general path forms it, from a copy of its data: only an OSQP solve and
        `last_slack` / `last_input_plan` read it.
        """
        self._pending = None  # None, or whether the pending step had a trajectory R
        self._vr_prev = np.zeros_like(self._vr)
        self._zu_tmp = np.zeros(self._nz)
        self._qg_tmp = np.zeros(self._nz)
        if not self._skip:
            self._fast = None
            return
        self._fast = test = unconstrained_test(qp, self._A_du, self._umin, self._umax, self._has_du)
        # The three data layouts: [1; v] (constant reference), [1; v; R] and [1; v; R; U].
        nv = 3 * self._n + 2 * self._m
        self._W_v = test.columns(1 + nv)
        self._W_vr = test.columns(1 + nv + self._N * self._n)
        self._W_vru = test.w
        self._f_u0 = test.head

    def _fast_step(self, traj: int) -> list[float] | None:
        """The first input of the folded unconstrained step (`_init_fast`) on the loaded
        data, as floats, or None when the general path must decide. ``traj``: 0 constant
        references, 1 a state-reference trajectory, 2 state- and input-reference ones."""
        test = self._fast
        if traj == 2:
            ok = test.passes(self._W_vru, self._vr)
        elif traj:
            ok = test.passes(self._W_vr, self._d_vr)
        else:
            ok = test.passes(self._W_v, self._d_v)
        if not ok:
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
            nr = self._N * self._n
            q_g += self._MR @ d[1 + nv : 1 + nv + nr]
            if traj == 2:
                q_g += self._MUR @ d[1 + nv + nr :]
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
        du = self._z[: self._nz].reshape(self._nb, self._m) * self._s
        plan = self._v[self._sl_u] + np.cumsum(du, axis=0)
        if self._nb == self._N:
            return plan
        return np.repeat(plan, self._block_len, axis=0)  # constant within each block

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
        self,
        step: Sequence[float],
        r_traj: np.ndarray | None = None,
        u_traj: np.ndarray | None = None,
    ) -> tuple[list[float] | None, SolveInfo]:
        """`solve_packed` with the input returned as a list of ``m`` Python floats (the
        same values), for callers that go on in floats. ``u_traj``, optional (only with
        ``r_traj``): an input-reference trajectory ``(N, m)`` for the ``Ru`` term, added to
        the step's ``u_ref`` (pass zeros there to follow ``u_traj`` alone)."""
        traj = int(self._load_packed(step, r_traj))
        if u_traj is not None:
            if not traj:
                raise ValueError("u_traj: needs r_traj")
            if u_traj.shape != (self._N, self._m):
                raise ValueError(f"u_traj: expected shape ({self._N}, {self._m})")
            self._ur_buf.reshape(self._N, self._m)[:] = u_traj
            traj = 2
        self._last_ok = False
        if self._fast is not None:
            u = self._fast_step(traj)
            if u is not None:
                return u, _UNCONSTRAINED
        u0, info = self._solve_general(
            self._r_buf if traj else None, self._ur_buf if traj == 2 else None
        )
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
            u = self._fast_step(int(R_traj is not None))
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
        return self._finish(self._backend.run(*self._warm_start_point()), up)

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
        the input); with move blocking the moves unshifted (`condensed._move_shift`), the
        per-step slack rows shifted; zeros after reset(). Making the slacks and their
        multipliers consistent with the shifted plan rolled out from the new x0 was tried
        and raised iteration counts.
        """
        if not self._have_ws:
            return self._z, self._y
        self._materialise()
        ws_x, ws_y = self._ws_x, self._ws_y
        np.take(self._z, self._shift_x, out=ws_x)
        ws_x[self._ws_hold] = 0.0
        np.take(self._y, self._shift_y, out=ws_y)
        return ws_x, ws_y

    def _finish(self, res: OSQPResult, up: np.ndarray) -> tuple[np.ndarray | None, SolveInfo]:
        """Accept OSQP's answer (clipped) or keep its iterate as the next warm start."""
        status_val, iters, t_s, x, y = res
        if status_val in OK_STATUS:
            return self._accept(res, up)
        if status_val in KEEP_ITERATE_STATUS and np.isfinite(x).all() and np.isfinite(y).all():
            self._z[:] = x
            self._y[:] = y
            self._have_ws = True
        else:
            self.reset()
        return None, SolveInfo(
            status=STATUS_NAME.get(status_val, f"osqp_status_{status_val}"),
            ok=False,
            iterations=iters,
            solve_time_s=t_s,
        )

    def _accept(self, res: OSQPResult, up: np.ndarray) -> tuple[np.ndarray | None, SolveInfo]:
        """A solved status: reject a non-finite or bound-breaking plan, else clip ``u0``."""
        m = self._m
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
        xi = np.cumsum(z[: self._nz].reshape(self._nb, m), axis=0)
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
            status=STATUS_NAME[res.status_val],
            ok=True,
            iterations=res.iterations,
            solve_time_s=res.time_s,
        )
