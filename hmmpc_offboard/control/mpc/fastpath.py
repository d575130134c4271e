"""The per-tick fast paths of the MPCs: one mat-vec that decides whether a step's
unconstrained answer keeps every bound.

What this module owns: `AffineBoundTest` (rows linear in the step data tested against
constant bounds with one mat-vec, used by `IncrementalMPC` and
`~hmmpc_offboard.control.prestab.PrestabilisedMPC`) and `unconstrained_test`, the
`IncrementalMPC`'s unconstrained step folded into one such test
(docs/mpc.md#fast-path). Pure: numpy in, numpy out.
"""

from __future__ import annotations

import numpy as np

from hmmpc_offboard.control.mpc.condensed import CondensedQP

__all__ = ["AffineBoundTest", "unconstrained_test"]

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


def unconstrained_test(
    qp: CondensedQP, A_du: np.ndarray, u_min: np.ndarray, u_max: np.ndarray, has_du: bool
) -> AffineBoundTest:
    r"""The unconstrained step of `IncrementalMPC` folded into one `AffineBoundTest`.

    ``A_du``: the increment columns of the constraint matrix (dense, as OSQP holds it);
    ``u_min``, ``u_max``: the spec's input bounds; ``has_du``: whether there are increment
    bound rows.

    With the data ``d = [1; v; R; U]`` (``R`` a state-reference trajectory, ``U`` an
    input-reference trajectory, each zero when the reference is constant) the unconstrained
    optimum is :math:`z^* = -(2H)^{-1} (M_q v + M_R R + M_{UR} U) = G d`, and every
    quantity the general path's shortcut tests or returns is
    linear in ``d``:

    * ``u0 = u_prev + s z*[:m]`` (the output, before its clip);
    * the increment rows ``z*`` against their constant bounds;
    * the input rows ``T z*`` against ``u_min/s - u_prev/s .. u_max/s - u_prev/s``,
      i.e. ``T z* + u_prev/s`` against constant bounds;
    * the soft rows ``S_x z*`` against ``x_min - c .. x_max - c`` with ``c = M_c v``,
      i.e. ``S_x z* + M_c v`` against constant bounds (the lower and upper blocks have
      the same rows; the slack rows are ``0 <= 0`` with zero slack).

    So one `AffineBoundTest` (one mat-vec, then one dot or one comparison) decides the
    step: the same decision and the same ``u0`` as the general path up to rounding (the
    matrices are products formed once instead of per step). Its head rows are ``u0``; its
    test rows start with ``u_prev`` inside the input bounds (`solve_packed` does not clip
    it).
    """
    n, m, N, nz, ns = qp.n, qp.m, qp.N, qp.nz, qp.n_soft
    nv = 3 * n + 2 * m
    nd = 1 + nv + N * n + N * m
    # z* = G d, column 0 (the constant) zero.
    G = np.hstack([np.zeros((nz, 1)), qp.neg_inv_2H @ np.hstack([qp.Mq, qp.MR, qp.MUR])])
    s = np.broadcast_to(np.asarray(qp.scale, float), (m,))
    up = slice(1 + n, 1 + n + m)  # u_prev's columns
    # Head: u0, held inside the input bounds (what makes the clip without an increment
    # bound the identity; the input rows of step 0 imply it).
    head = s[:, None] * G[:m]
    head[:, up] += np.eye(m)
    # u_prev inside the input bounds (`_load_packed` does not clip it).
    e_up = np.zeros((m, nd))
    e_up[:, up] = np.eye(m)
    rows, lo, hi = [e_up], [u_min], [u_max]
    A = A_du
    if has_du:
        rows.append(G)
        lo.append(qp.l0[:nz])
        hi.append(qp.u0[:nz])
    r_u = slice(qp.row_u, qp.row_u + nz)
    off_u = np.zeros((nz, nd))
    # One input row per move (per block with move blocking: the inputs are constant within).
    off_u[:, up] = np.tile(np.diag(1.0 / s), (qp.nb, 1))
    rows.append(A[r_u] @ G + off_u)
    lo.append(np.tile(qp.umin_s, qp.nb))
    hi.append(np.tile(qp.umax_s, qp.nb))
    if ns:
        r_x = slice(qp.row_x, qp.row_x + N * ns)
        off_x = np.zeros((N * ns, nd))
        off_x[:, 1 : 1 + nv] = qp.Mc
        rows.append(A[r_x] @ G + off_x)
        lo.append(qp.xmin_t)
        hi.append(qp.xmax_t)
    return AffineBoundTest(
        head,
        np.asarray(u_min, float),
        np.asarray(u_max, float),
        np.vstack(rows),
        np.concatenate(lo),
        np.concatenate(hi),
    )
