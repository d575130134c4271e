"""The OSQP side of `IncrementalMPC`: setup once, then per step update, warm-start, solve.

What this module owns: the settings OSQP is set up with (from an `MPCSpec`), the one setup
(which factorises the KKT matrix), the per-step call and the meaning of OSQP's status
values. It holds references to the caller's ``q``, ``l``, ``u`` buffers, which the caller
fills in place before each `OSQPBackend.run`. Requires osqp >= 1.0 (its ``SolverStatus``
and ``polishing``/``warm_starting`` setting names). Timing is OSQP's own ``info`` fields:
no clocks here.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
import osqp
import scipy.sparse as sp

from hmmpc_offboard.control.mpc.condensed import CondensedQP
from hmmpc_offboard.control.mpc.spec import MPCSpec

__all__ = ["KEEP_ITERATE_STATUS", "OK_STATUS", "STATUS_NAME", "OSQPBackend", "OSQPResult"]

_STATUS = osqp.SolverStatus
#: Statuses whose solution is used (after `IncrementalMPC`'s own plan check).
OK_STATUS = frozenset({int(_STATUS.OSQP_SOLVED), int(_STATUS.OSQP_SOLVED_INACCURATE)})
#: Statuses whose iterate is kept, but only as the next warm start.
KEEP_ITERATE_STATUS = frozenset(
    {int(_STATUS.OSQP_MAX_ITER_REACHED), int(_STATUS.OSQP_TIME_LIMIT_REACHED)}
)
#: OSQP status value -> ``SolveInfo.status`` string (``"solved"``, ``"max_iter_reached"``...).
STATUS_NAME = {int(v): v.name.removeprefix("OSQP_").lower() for v in _STATUS.__members__.values()}


class OSQPResult(NamedTuple):
    """One OSQP solve: status value, iterations, OSQP's update + solve time (s), the
    primal and dual iterates (OSQP's arrays: copy before the next solve)."""

    status_val: int
    iterations: int
    time_s: float
    x: np.ndarray
    y: np.ndarray


def _settings(spec: MPCSpec) -> dict[str, Any]:
    """OSQP's setup settings for ``spec`` (``spec.osqp_settings`` override the rest)."""
    settings: dict[str, Any] = {
        "verbose": False,
        "polishing": False,
        "warm_starting": spec.warm_start,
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
    return settings


class OSQPBackend:
    """OSQP set up once with the condensed QP of ``spec``; `run` solves one step.

    ``q``, ``lo``, ``hi``: the caller's linear-term and bound buffers (OSQP's ``q``, ``l``,
    ``u``), set up with copies of their current values and read again by every `run`.
    ``A_con`` is the constraint matrix as OSQP holds it (CSC).
    """

    def __init__(
        self, spec: MPCSpec, qp: CondensedQP, q: np.ndarray, lo: np.ndarray, hi: np.ndarray
    ) -> None:
        self.A_con = sp.csc_matrix(qp.A_con)
        Pqp = sp.triu(sp.csc_matrix(qp.P_qp), format="csc")
        self._q, self._l, self._u = q, lo, hi
        self._warm = spec.warm_start
        self._osqp = osqp.OSQP()
        self._osqp.setup(Pqp, q.copy(), self.A_con, lo.copy(), hi.copy(), **_settings(spec))
        # The hot path talks to the compiled solver object directly: the Python wrapper's
        # update/solve cost about 17 us per step in bookkeeping this loop does not need.
        raw = getattr(self._osqp, "_solver", None)
        self._raw = (
            raw
            if all(
                hasattr(raw, a)
                for a in ("update_data_vec", "warm_start", "solve", "info", "solution")
            )
            else None
        )

    def run(self, ws_x: np.ndarray, ws_y: np.ndarray) -> OSQPResult:
        """Update OSQP's vectors from the buffers, warm-start it (when the spec says so)
        and solve."""
        raw = self._raw
        if raw is None:  # pragma: no cover - a wrapper without the raw solver object
            return self._run_public(ws_x, ws_y)
        raw.update_data_vec(q=self._q, l=self._l, u=self._u)
        if self._warm:
            raw.warm_start(ws_x, ws_y)
        raw.solve()
        info = raw.info
        sol = raw.solution
        return OSQPResult(
            int(info.status_val),
            int(info.iter),
            float(info.solve_time + info.update_time),
            sol.x,
            sol.y,
        )

    def _run_public(
        self, ws_x: np.ndarray, ws_y: np.ndarray
    ) -> OSQPResult:  # pragma: no cover - public-API path
        """`run` through OSQP's public Python API."""
        self._osqp.update(q=self._q, l=self._l, u=self._u)
        if self._warm:
            self._osqp.warm_start(x=ws_x, y=ws_y)
        res = self._osqp.solve(raise_error=False)
        return OSQPResult(
            int(res.info.status_val),
            int(res.info.iter),
            float(res.info.solve_time + res.info.update_time),
            res.x,
            res.y,
        )
