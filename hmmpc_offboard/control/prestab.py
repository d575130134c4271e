"""Pre-stabilised ("closed-loop paradigm") MPC: ``u_k = -K x_k + c_k``, QP over the
perturbations ``c``.

Owns the MPC form H-MMPC uses around a robust state-feedback law (docs/paper-notes.md#h-mmpc,
form 2; Kouvaritakis, Rossiter & Schuurmans 2000). Predictions use the closed loop
``x+ = (A - B K) x + B c``; after the horizon ``c = 0`` (dual mode). With the cost
``sum_k c_k' W c_k``, ``W = R + B' X B``, the QP returns ``c = 0`` -- exactly the law -- whenever no
constraint is active, and the least perturbation of it that keeps the predicted inputs inside
their bounds and increment bounds otherwise. For an LQR pair (K, X = DARE) this cost is
exactly the infinite-horizon cost minus its constant part; for the H-infinity pair it is the
same construction with the game value matrix, so the robust law is what the MPC optimises
around instead of something it approximates.

Why this form and not a terminal-cost MPC: with a finite horizon the terminal-cost MPC's
unconstrained first move is a finite-horizon LQR-type gain, not the H-infinity gain (measured
here: about 40 % larger roll-error peaks under torque pulses). Here the robust law is kept
exactly and constraints only ever perturb it. Conditioning: the Hessian is block diagonal
``W`` (condition number of ``W`` itself, reported by `PrestabilisedMPC.hessian_condition`);
the constraint matrix grows with ``||(A - B K)^k||``, bounded for a stabilising K.

Only the bound vectors change per step (linear term zero), so OSQP factorises once. Per
tick, `PrestabilisedMPC.solve_packed` first tests the law's own prediction against every
bound with one mat-vec (`mpc.AffineBoundTest`) and returns the law when it is feasible;
OSQP runs only when it is not.
Conventions: discrete time, per-sample weights. Pure: no clocks, no I/O.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np
import osqp
import scipy.sparse as sp

from hmmpc_offboard.control.mpc import AffineBoundTest
from hmmpc_offboard.types import SolveInfo

__all__ = ["PrestabilisedMPC"]

_SOLVED = {int(osqp.SolverStatus.OSQP_SOLVED), int(osqp.SolverStatus.OSQP_SOLVED_INACCURATE)}
_NAMES = {int(v): v.name.removeprefix("OSQP_").lower() for v in osqp.SolverStatus}
# Frozen, so one instance serves every tick on which the law is feasible.
_LAW_FEASIBLE = SolveInfo("law_feasible", True)


class PrestabilisedMPC:
    """Constrained perturbation of ``u = u_ref - K (x - x_ref)``.

    Parameters
    ----------
    A, B : (n, n), (n, m) discrete model.
    K : (m, n) stabilising gain.
    X : (n, n) value matrix of the law (DARE or game DARE solution).
    R : (m, m) input weight the law was designed with.
    horizon : number of perturbation moves.
    u_min, u_max : (m,) input bounds; du_max : (m,) bound on |u_k - u_{k-1}| or None.
    dx_select, dx_max, dx_from : optional (p, n) selection S and (p,) bound on the predicted
        state increments, |S (x_{k+1} - x_k)| <= dx_max for k = dx_from .. horizon - 1.
    """

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        K: np.ndarray,
        X: np.ndarray,
        R: np.ndarray,
        *,
        horizon: int,
        u_min: np.ndarray,
        u_max: np.ndarray,
        du_max: np.ndarray | None = None,
        dx_select: np.ndarray | None = None,
        dx_max: np.ndarray | None = None,
        dx_from: int = 0,
        eps_abs: float = 1e-4,
        eps_rel: float = 1e-4,
        max_iter: int = 100,
    ) -> None:
        n, m = B.shape
        if K.shape != (m, n) or X.shape != (n, n) or R.shape != (m, m) or A.shape != (n, n):
            raise ValueError(
                f"shapes: A {A.shape}, B {B.shape}, K {K.shape}, X {X.shape}, R {R.shape}; "
                f"expected A (n,n), B (n,m), K (m,n), X (n,n), R (m,m) with n={n}, m={m}"
            )
        if horizon < 1:
            raise ValueError(f"horizon = {horizon}: must be >= 1")
        phi = A - B @ K
        if np.max(np.abs(np.linalg.eigvals(phi))) >= 1.0:
            raise ValueError("K does not stabilise (A, B): pre-stabilised prediction needs it")
        self.n, self.m, self.N = n, m, horizon
        self.u_min, self.u_max = np.asarray(u_min, float), np.asarray(u_max, float)
        self.du_max = None if du_max is None else np.asarray(du_max, float)
        self.K = K
        amat = self._init_prediction(phi, B, horizon, dx_select, dx_max, dx_from)
        w = R + B.T @ X @ B
        self.hessian_condition = float(np.linalg.cond(w))
        self._init_solver(amat, w, eps_abs, eps_rel, max_iter)
        self._init_law_test()

    def _init_prediction(
        self,
        phi: np.ndarray,
        B: np.ndarray,
        horizon: int,
        dx_select: np.ndarray | None,
        dx_max: np.ndarray | None,
        dx_from: int,
    ) -> np.ndarray:
        """The law's predicted inputs, increments and state increments as gains on ``e0``
        (`_gu`, `_gd`, `_gx`) and the QP's constraint matrix (their gains on ``c``)."""
        n, m = self.n, self.m
        K = self.K
        # x_k = F_k e0 + G_k c ; u_k = -K x_k + c_k  =>  u_k = Gu_k e0 + Hu_k c
        # One step beyond the horizon too: the state-increment rows need x_N.
        F = np.zeros((horizon + 1, n, n))
        G = np.zeros((horizon + 1, n, horizon * m))
        F[0] = np.eye(n)
        for k in range(1, horizon + 1):
            F[k] = phi @ F[k - 1]
            G[k] = phi @ G[k - 1]
            G[k][:, (k - 1) * m : k * m] += B
        self._gu = np.concatenate([-K @ F[k] for k in range(horizon)])  # (N m, n)
        hu = np.concatenate([-K @ G[k] for k in range(horizon)])  # (N m, N m)
        hu += np.eye(horizon * m)
        rows = [hu]
        self._gd = None
        if self.du_max is not None:
            d = np.eye(horizon * m) - np.eye(horizon * m, k=-m)
            rows.append(d @ hu)
            self._gd = d @ self._gu
        # State increments S (x_{k+1} - x_k) bounded by dx_max for k >= dx_from: with S the
        # body rates, the angular acceleration the rate loop can deliver (torque authority),
        # a limit the clipped law cannot respect and the MPC can plan for.
        self._gx = None
        if dx_select is not None:
            if dx_max is None or not 0 <= dx_from < horizon:
                raise ValueError(f"dx_max with dx_select, and dx_from in [0, {horizon})")
            sel = np.asarray(dx_select, float)
            steps = range(dx_from, horizon)
            self._gx = np.concatenate([sel @ (F[k + 1] - F[k]) for k in steps])
            rows.append(np.concatenate([sel @ (G[k + 1] - G[k]) for k in steps]))
            self._dx_t = np.tile(np.asarray(dx_max, float), len(steps))
        return np.vstack(rows)

    def _init_solver(
        self, amat: np.ndarray, w: np.ndarray, eps_abs: float, eps_rel: float, max_iter: int
    ) -> None:
        """OSQP set up once: Hessian ``blkdiag(2 W)``, zero linear term, only the bounds
        change per step (so it factorises once)."""
        horizon, m = self.N, self.m
        p = sp.csc_matrix(np.kron(np.eye(horizon), 2.0 * w))
        self._l = np.zeros(amat.shape[0])
        self._u = np.zeros(amat.shape[0])
        self._solver = osqp.OSQP()
        self._solver.setup(
            p,
            np.zeros(horizon * m),
            sp.csc_matrix(amat),
            self._l - 1.0,
            self._u + 1.0,
            verbose=False,
            polishing=False,
            warm_starting=True,
            eps_abs=eps_abs,
            eps_rel=eps_rel,
            max_iter=max_iter,
            check_termination=5,
        )

    def _init_law_test(self) -> None:
        """Per-step constants and buffers of `solve_error` and its law test
        (`_law_feasible`), then `solve_packed`'s (`_init_packed`)."""
        horizon, m = self.N, self.m
        self._umin_t = np.tile(self.u_min, horizon)
        self._umax_t = np.tile(self.u_max, horizon)
        nm_total = horizon * m
        self._c = np.zeros(nm_total)
        self._shift = np.concatenate(
            [np.arange(m, horizon * m), np.arange(horizon * m - m, horizon * m)]
        )
        # Per-step constants and buffers: `solve` runs every angle-loop tick (250 Hz), where
        # numpy's per-call overhead on these small vectors costs more than the arithmetic.
        self._ws_mask = np.repeat(np.arange(horizon) < horizon - 1, m)
        self._dm_t = None if self.du_max is None else np.tile(self.du_max, horizon)
        self._ur_t = np.zeros((horizon, m))  # u_ref repeated over the horizon
        self._ur_flat = self._ur_t.reshape(-1)
        # The law's feasibility test in one comparison: `_w` holds, flat, the law's predicted
        # inputs (N m), their increments from u_prev and between steps (N m, with increment
        # bounds) and the predicted state increments (with dx rows), inside one buffer
        # [lo, w, hi] of the combined bounds (|d| <= b written as -b <= d <= b, the same
        # test): lo <= w <= hi is its first two thirds against its last two, elementwise.
        lo, hi = [self._umin_t], [self._umax_t]
        if self._dm_t is not None:
            lo.append(-self._dm_t)
            hi.append(self._dm_t)
        if self._gx is not None:
            lo.append(-self._dx_t)
            hi.append(self._dx_t)
        nw = sum(len(a) for a in lo)
        self._lwh = np.concatenate([*lo, np.zeros(nw), *hi])
        self._lw, self._wh = self._lwh[: 2 * nw], self._lwh[nw:]
        self._w = self._lwh[nw : 2 * nw]
        self._w_ok = np.zeros(2 * nw, dtype=bool)
        self._free = self._w[:nm_total]
        nd = nm_total if self._dm_t is not None else 0
        self._dfree0 = self._w[nm_total : nm_total + m]  # u_0 - u_prev
        self._dfree = self._w[nm_total + m : nm_total + nd]  # u_{k+1} - u_k
        self._dxfree = None if self._gx is None else self._w[nm_total + nd :]
        # Views of the law's inputs: u_0, steps 1.. and steps ..N-2 (slicing costs per tick).
        self._free_0 = self._free[:m]
        self._free_next, self._free_prev = self._free[m:], self._free[: nm_total - m]
        self._c_zero = True  # whether `_c` (the warm start) is all zeros
        self._init_packed(lo, hi)

    def _init_packed(self, lo: list[np.ndarray], hi: list[np.ndarray]) -> None:
        """`solve_packed`'s test: `_law_feasible`'s rows as one `AffineBoundTest` over the
        data ``[1, e0, u_ref, u_prev]``.

        Every row of that test is linear in the data: the law's inputs ``Gu e0 + u_ref``
        (u_ref held over the horizon), their increments ``u_0 - u_prev`` and
        ``u_{k+1} - u_k = (Gu_{k+1} - Gu_k) e0`` (u_ref cancels), the state increments
        ``Gx e0``. One mat-vec then decides, against the same bounds: the same decision as
        `solve_error` up to rounding (the increment rows are differences of gains formed
        once instead of differences of inputs formed per step). A step it does not pass
        goes to `solve_error` unchanged. The input it returns is computed as `solve_error`
        computes it, ``Gu_0 e0 + u_ref`` (``Gu_0 = -K``), so it is the law's input to the
        bit: H-MMPC and the H-infinity law fly identically while no limit is active.
        """
        n, m, N = self.n, self.m, self.N
        nm = N * m
        gu = self._gu
        eye, one = np.eye(m), np.zeros((nm, 1))
        zero = np.zeros((nm, m))
        free = np.hstack([one, gu, np.tile(eye, (N, 1)), zero])
        rows = [free]
        if self._gd is not None:
            rows.append(np.hstack([one[:m], gu[:m], eye, -eye]))
            rows.append(np.hstack([one[m:], gu[m:] - gu[:-m], zero[m:], zero[m:]]))
        if self._gx is not None:
            gx = self._gx
            rows.append(np.hstack([np.zeros((gx.shape[0], 1)), gx, np.zeros((gx.shape[0], 2 * m))]))
        no_head = np.zeros((0, 1 + n + 2 * m))
        self._p_test = AffineBoundTest(
            no_head,
            np.zeros(0),
            np.zeros(0),
            np.vstack(rows),
            np.concatenate(lo),
            np.concatenate(hi),
        )
        self._p_w = self._p_test.w
        self._p = np.zeros(1 + n + 2 * m)
        self._p[0] = 1.0
        self._p_e0, self._p_ur = self._p[1 : 1 + n], self._p[1 + n : 1 + n + m]
        self._gu0 = np.ascontiguousarray(gu[:m])
        self._pack_p = struct.Struct(f"{n + 2 * m}d").pack_into

    def reset(self) -> None:
        self._c[:] = 0.0
        self._c_zero = True

    def solve(
        self, x: np.ndarray, x_ref: np.ndarray, u_ref: np.ndarray, u_prev: np.ndarray
    ) -> tuple[np.ndarray | None, SolveInfo]:
        """First input ``u_0`` (or None when OSQP did not solve) for state error ``x - x_ref``."""
        return self.solve_error(x - x_ref, u_ref, u_prev)

    def solve_packed(self, p: Sequence[float]) -> tuple[np.ndarray | None, SolveInfo]:
        """`solve_error` with its arguments as one flat sequence of ``n + 2 m`` floats
        ``p = [e0, u_ref, u_prev]``: for per-tick callers that hold them as Python floats.

        The law's own prediction is tested by one mat-vec (`_init_packed`); when it keeps
        every bound the law's input is returned (status ``"law_feasible"``), otherwise
        `solve_error` decides (OSQP). Raises ValueError when ``p`` has the wrong length.
        """
        buf = self._p
        n, m = self.n, self.m
        if len(p) != n + 2 * m:
            raise ValueError(f"p: expected {n + 2 * m} floats, got {len(p)}")
        try:
            self._pack_p(buf, 8, *p)  # after the constant 1.0 (8 bytes)
        except struct.error as exc:
            raise ValueError(f"p: {exc}") from None
        if self._p_test.passes(self._p_w, buf):
            if not self._c_zero:
                self._c[:] = 0.0
                self._c_zero = True
            # `solve_error`'s u_0 = (Gu e0)[:m] + u_ref, the same two operations.
            u0 = self._gu0.dot(self._p_e0)
            u0 += self._p_ur
            return u0, _LAW_FEASIBLE
        e0, u_ref, u_prev = buf[1 : 1 + n], buf[1 + n : 1 + n + m], buf[1 + n + m :]
        return self.solve_error(e0.copy(), u_ref.copy(), u_prev.copy())

    def solve_error(
        self, e0: np.ndarray, u_ref: np.ndarray, u_prev: np.ndarray
    ) -> tuple[np.ndarray | None, SolveInfo]:
        """`solve` given the state error ``e0 = x - x_ref`` itself (n,)."""
        m = self.m
        nm = self.N * m
        self._ur_t[:] = u_ref  # np.tile(u_ref, N) without the allocation
        free = self._free
        np.dot(self._gu, e0, out=free)
        free += self._ur_flat
        dxfree = self._dxfree
        if dxfree is not None:
            np.dot(self._gx, e0, out=dxfree)
        if self._law_feasible(u_prev):
            # The law itself is feasible over the horizon: c = 0 is the optimum, no QP needed.
            # Its first input is inside the input bounds then, so the clip is the identity.
            if not self._c_zero:
                self._c[:] = 0.0
                self._c_zero = True
            return self._free_0.copy(), _LAW_FEASIBLE
        self._l[:nm] = self._umin_t - free
        self._u[:nm] = self._umax_t - free
        if self._gd is not None:
            dfree = self._gd @ e0
            dfree[:m] += u_ref - u_prev
            dm = self._dm_t
            self._l[nm : 2 * nm] = -dm - dfree
            self._u[nm : 2 * nm] = dm - dfree
        if dxfree is not None:
            nx = len(dxfree)
            self._l[-nx:] = -self._dx_t - dxfree
            self._u[-nx:] = self._dx_t - dxfree
        self._solver.update(l=self._l, u=self._u)
        self._solver.warm_start(x=self._c[self._shift] * self._ws_mask)
        res = self._solver.solve(raise_error=False)
        st = int(res.info.status_val)
        t_s = float(res.info.solve_time + res.info.update_time)
        if st not in _SOLVED or not np.all(np.isfinite(res.x)):
            self._c[:] = 0.0
            self._c_zero = True
            return None, SolveInfo(_NAMES.get(st, str(st)), False, int(res.info.iter), t_s)
        self._c[:] = res.x
        self._c_zero = False
        u0 = np.minimum(np.maximum(free[:m] + res.x[:m], self.u_min), self.u_max)
        return u0, SolveInfo(_NAMES[st], True, int(res.info.iter), t_s)

    def _law_feasible(self, u_prev: np.ndarray) -> bool:
        """Whether the law's own prediction (in `_free`, `_dxfree`) keeps every bound: input
        bounds at every step, increment bounds from ``u_prev`` and between steps, the
        state-increment bounds.

        One vectorised test over `_w` against the combined bounds (one comparison into a
        preallocated mask) instead of a Python loop over ~60 floats. The increments
        are the same IEEE subtractions as ``np.diff``, and ``-b <= d <= b`` is
        ``|d| <= b``; a NaN fails every comparison, so it is infeasible as with ``np.all``.
        """
        if self._dm_t is not None:
            np.subtract(self._free_0, u_prev, out=self._dfree0)
            np.subtract(self._free_next, self._free_prev, out=self._dfree)
        ok = self._w_ok
        return np.count_nonzero(np.less_equal(self._lw, self._wh, out=ok)) == ok.shape[0]
