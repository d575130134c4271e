"""Planned angle-loop MPC: one small QP per body axis over a horizon long enough to brake,
with the vehicle's body-rate and angular-acceleration limits (H-MMPC's ``mpc_form =
"planned"``; docs/mpc.md#planned). Not the default: see docs/results.md, "The planned angle
MPC", for where it wins and where it loses.

Owns `AxisPlanMPC`. Why it exists: the short-horizon pre-stabilised MPC (`prestab`) only
ever reduced to the clip of its law. Where a limit really binds -- x500's yaw torque gives
5.8 rad/s^2, so stopping from the 3.5 rad/s rate limit takes 0.6 s and 60 deg -- the clipped
law turns at full rate until its linear braking comes too late and overshoots 27 deg on a
180 deg step. Only a plan that sees the whole braking manoeuvre can start it in time.

Formulation, per axis (the design model is decoupled, and so is every bound):

* Model: the angle loop's own design model (`attitude.design_angle_loop`): angle, body rate
  as a first-order lag of the setpoint, the rate loop's delay as past setpoints in the state.
* Decision: the body-rate setpoint itself, move-blocked: the first ``head`` ticks free, then
  held over blocks of ``block`` ticks, so a 1 s horizon at 250 Hz is ~30 variables.
* Cost: ``sum_k (u_k + K x_k)' W (u_k + K x_k)`` over the horizon, ``W = R + B' X B``, the law
  after it. For an LQR pair this is exactly the infinite-horizon cost less a constant (the
  completed square); for the H-infinity pair the same construction with the game value
  matrix. So the plan is the least departure from the robust law that keeps the limits, and
  the law itself wherever the law keeps them.
* Limits: ``|u| <= rate_max`` at every block (hard, exact: the input is constant over a
  block), and the acceleration bound, ``limit`` one of:

  - ``"slew"`` (the default): the setpoint itself slews at ``accel_max`` (from the last one
    sent, then block to block over the ramp between block centres). The plan brakes on a
    ramp the rate loop can follow, and the command is never tied to the measured rate: a
    rate loop slower than its model (PX4's yaw) still gets the full reversal it needs.
  - ``"accel"``: ``|omega_{k+1} - omega_k| <= accel_max dt`` on the predicted body rate from
    the first tick a new setpoint reaches the rate loop (rows at every block's arrival and
    every ``stride`` ticks). Through the lag model that bounds ``u - omega``, so behind a
    slower loop than modelled it brakes later than the law (docs/results.md).

  Both soft, so the QP is always feasible.
* Per tick: the law's own prediction is tested against the limits at every tick (two
  mat-vecs); when it keeps them, the law's input is returned unchanged. Otherwise DAQP (a dual
  active-set solver for small dense QPs: exact solutions in tens of iterations where OSQP's
  ADMM stopped at its iteration cap at saturation onset), warm-started from the last active
  set. When DAQP fails, the last plan's next input (clipped to the limits) is used and
  counted as a fallback.

Conventions: one axis, rad and rad/s of that axis, discrete time at the angle loop's rate.
Pure: no clocks, no I/O.
"""

from __future__ import annotations

import daqp
import numpy as np

from hmmpc_offboard.types import SolveInfo

__all__ = ["AxisPlanMPC", "PlannedMPC"]

# DAQP's constraint types: 0 inequality, +1 active (warm start), +8 soft.
_SOFT = 8
_ACTIVE = 1
_LAW = SolveInfo("law_feasible", True)
# No acceleration bound (accel_max None): rows that never bind, so one code path serves.
_NO_BOUND = 1e9


class AxisPlanMPC:
    """One axis: rate setpoint from the error state ``e0`` about the reference (see module).

    Parameters
    ----------
    A, B : (n, n), (n, 1) the axis's discrete design model; state ``[theta, omega, past u]``.
    K : (1, n) the law (``u = u_ref - K e0``); X : (n, n) its value matrix; R : (1, 1).
    dt_s : the tick. horizon : ticks. block : ticks per held move after ``head`` free ticks.
    u_max : rad/s. accel_max : rad/s^2. delay : ticks before a new setpoint reaches the rate
    loop (the model's past-setpoint states). stride : accel rows every ``stride`` ticks too.
    free_accel : ticks the law test leaves unbounded (see `law_input`). limit : ``"slew"``
    or ``"accel"`` (module doc).
    """

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        K: np.ndarray,
        X: np.ndarray,
        R: np.ndarray,
        *,
        dt_s: float,
        horizon: int,
        block: int,
        u_max: float,
        accel_max: float,
        delay: int = 0,
        head: int = 4,
        stride: int = 5,
        free_accel: int = 0,
        limit: str = "accel",
    ) -> None:
        n = A.shape[0]
        if limit not in ("accel", "slew"):
            raise ValueError(f"limit = {limit!r}: allowed 'accel', 'slew'")
        self.limit = limit
        if B.shape != (n, 1) or K.shape != (1, n) or X.shape != (n, n):
            raise ValueError(f"shapes: A {A.shape}, B {B.shape}, K {K.shape}, X {X.shape}")
        if not (horizon > delay + free_accel + 1 and block >= 1 and head >= 1 and stride >= 1):
            raise ValueError(
                f"horizon {horizon} must exceed delay {delay} + 1; block, head, stride >= 1"
            )
        if not (u_max > 0.0 and accel_max > 0.0):
            raise ValueError(f"u_max {u_max}, accel_max {accel_max}: both must be > 0")
        self.n, self.N = n, horizon
        self.u_max = float(u_max)
        self.accel_step = float(accel_max) * dt_s
        starts = list(range(min(head, horizon))) + list(range(head, horizon, block))
        self.n_moves = nb = len(starts)
        blk = np.searchsorted(starts, np.arange(horizon), side="right") - 1
        T = np.zeros((horizon, nb))
        T[np.arange(horizon), blk] = 1.0
        # Open-loop prediction x_k = F_k e0 + G_k v (k = 0..N).
        F = [np.eye(n)]
        G = [np.zeros((n, nb))]
        for k in range(horizon):
            F.append(A @ F[-1])
            G.append(A @ G[-1] + B @ T[k : k + 1])
        # Departure from the law c_k = M_k v + L_k e0; cost sum W c_k^2.
        w = float((R + B.T @ X @ B)[0, 0])
        M = np.array([(T[k : k + 1] + K @ G[k])[0] for k in range(horizon)])
        L = np.array([(K @ F[k])[0] for k in range(horizon)])
        self._H = np.ascontiguousarray(2.0 * w * M.T @ M)
        self._f_gain = np.ascontiguousarray(2.0 * w * M.T @ L)
        self._init_rows(F, G, starts, delay, stride)
        self._init_law_test(A, B, K, delay, free_accel)
        self._plan: np.ndarray | None = None  # the last plan's inputs, tick by tick
        self._T = T
        self.fallback_count = 0

    def _init_rows(
        self, F: list[np.ndarray], G: list[np.ndarray], starts: list[int], delay: int, stride: int
    ) -> None:
        """The acceleration rows and DAQP's buffers (the first ``nb`` bounds are the simple
        bounds on the moves, then the rows)."""
        nb, horizon = self.n_moves, self.N
        if self.limit == "slew":
            # The setpoint itself slews at the acceleration bound: move b - 1 to move b
            # stands for the ramp between their centres; the first move from u_prev.
            lens = np.diff([*starts, horizon]).astype(float)
            self._a_rows = np.eye(nb) - np.eye(nb, k=-1)
            self._slew = np.concatenate([[1.0], 0.5 * (lens[:-1] + lens[1:])]) * self.accel_step
        else:
            # The predicted rate's change: at each move's arrival, and every `stride`.
            ks = sorted(
                {s + delay for s in starts if s + delay < horizon}
                | set(range(delay, horizon, stride))
            )
            self._a_rows = np.array([(G[k + 1] - G[k])[1] for k in ks])
            self._a_free = np.array([(F[k + 1] - F[k])[1] for k in ks])
        rows = self._a_rows.shape[0]
        self._sense0 = np.concatenate(
            [np.zeros(nb, np.int32), np.full(rows, _SOFT, np.int32)]
        ).astype(np.int32)
        self._sense = self._sense0.copy()
        self._up = np.empty(nb + rows)
        self._lo = np.empty(nb + rows)

    def _init_law_test(
        self, A: np.ndarray, B: np.ndarray, K: np.ndarray, delay: int, free_accel: int
    ) -> None:
        """The law's own prediction at every tick, ``u_k = -K phi^k e0``, and the rows of
        its acceleration (or slew) test."""
        phi = A - B @ K
        P = np.eye(self.n)
        law_u, law_a = [], []
        for k in range(self.N):
            nxt = phi @ P
            law_u.append((-K @ P)[0])
            # The law test skips the first `free_accel` ticks: there the rate loop's own
            # torque limit shapes the response, and planning for it only slowed disturbance
            # rejection (x500 figure-8s: +3.4 % RMSE with none skipped, +0.1 % with 0.1 s).
            # A plan, once needed, keeps the bound from the start.
            if self.limit == "accel" and k >= delay + free_accel:
                law_a.append((nxt - P)[1])
            elif self.limit == "slew" and k >= max(free_accel, 1):
                law_a.append((-K @ P)[0] - law_u[-2])  # u_k - u_{k-1}
            P = nxt
        self._law_u = np.array(law_u)
        self._law_a = np.array(law_a)

    def reset(self) -> None:
        self._plan = None
        self._sense[:] = self._sense0

    def law_input(self, e0: np.ndarray, u_ref: float) -> tuple[float, bool]:
        """The law's input and whether its prediction keeps every limit over the horizon."""
        lu = self._law_u @ e0
        lu += u_ref
        ok = bool(np.all(np.abs(lu) <= self.u_max)) and bool(
            len(self._law_a) == 0 or np.all(np.abs(self._law_a @ e0) <= self.accel_step)
        )
        return float(lu[0]), ok

    def solve(self, e0: np.ndarray, u_ref: float, u_prev: float = 0.0) -> tuple[float, SolveInfo]:
        """The rate setpoint for error state ``e0`` about the reference (``u_ref`` its
        feed-forward) and what produced it."""
        u_law, ok = self.law_input(e0, u_ref)
        if ok:
            self._plan = None
            self._sense[:] = self._sense0
            return u_law, _LAW
        nb = self.n_moves
        up, lo = self._up, self._lo
        # Decision v = u - u_ref: e0 is already an error about the reference.
        up[:nb] = self.u_max - u_ref
        lo[:nb] = -self.u_max - u_ref
        if self.limit == "slew":
            up[nb:] = self._slew
            lo[nb:] = -self._slew
            up[nb] += u_prev - u_ref
            lo[nb] += u_prev - u_ref
        else:
            fa = self._a_free @ e0
            up[nb:] = self.accel_step - fa
            lo[nb:] = -self.accel_step - fa
        x, _, flag, info = daqp.solve(self._H, self._f_gain @ e0, self._a_rows, up, lo, self._sense)
        t_s = float(info.get("solve_time", 0.0)) + float(info.get("setup_time", 0.0))
        iters = int(info.get("iterations", 0))
        if flag >= 1 and np.all(np.isfinite(x)):
            lam = np.asarray(info.get("lam", np.zeros(0)))
            if lam.shape == self._sense.shape:
                self._sense[:] = self._sense0 | np.where(lam != 0.0, _ACTIVE, 0).astype(np.int32)
            self._plan = self._T @ x + u_ref
            u0 = min(max(float(self._plan[0]), -self.u_max), self.u_max)
            return u0, SolveInfo("solved", True, iters, t_s)
        # DAQP did not solve: the last plan's next input, else the law, within the limits.
        self.fallback_count += 1
        self._sense[:] = self._sense0
        if self._plan is not None and len(self._plan) > 1:
            self._plan = self._plan[1:]
            u = float(self._plan[0])
        else:
            u = u_law
        u = min(max(u, -self.u_max), self.u_max)
        return u, SolveInfo(f"daqp_{flag}", False, iters, t_s, True)


class PlannedMPC:
    """The three axes' `AxisPlanMPC` on the angle loop's stacked state.

    The design model is decoupled per axis, so the joint QP is three independent ones: an
    axis whose law keeps its limits flies its law exactly while another plans. State order
    ``[theta(3), omega(3), u(k-1)(3), ..., u(k-delay)(3)]`` (`attitude.design_angle_loop`).
    ``accel_max`` None: no acceleration bound, so no axis plans. ``plan_ratio``: which axes
    plan (see `__init__`); `planned_axes` says which do.
    """

    def __init__(
        self,
        A: np.ndarray,
        B: np.ndarray,
        K: np.ndarray,
        X: np.ndarray,
        R: np.ndarray,
        *,
        dt_s: float,
        horizon: int,
        block: int,
        rate_max: np.ndarray,
        accel_max: np.ndarray | None,
        delay: int = 0,
        plan_ratio: float = 2.0,
        free_accel: int = 0,
        limit: str = "accel",
        slew_clip: bool = False,
    ) -> None:
        self.axes: list[AxisPlanMPC] = []
        # The unplanned axes' law clips its slew at the bound too (`law_slew_clip`): then
        # this differs from the clipped law of the law modes only on the planned axes.
        self._slew: list[float] | None = (
            None if not slew_clip or accel_max is None else [float(a) * dt_s for a in accel_max]
        )
        self._ix: list[np.ndarray] = []
        self.planned_axes: list[bool] = []
        for i in range(3):
            ix = np.array([i + 3 * j for j in range(2 + delay)])
            self._ix.append(ix)
            # Plan an axis where braking is the binding limit: the law brakes from the rate
            # limit at K_theta x rate_max (its angle gain times the rate), and where that
            # exceeds the acceleration bound `plan_ratio` times over, the clipped law brakes
            # too late and overshoots (x500's yaw: 7.9). Elsewhere (x500's roll: 1.05) the
            # plan would be the clip give or take, and the clipped law is kept, exactly.
            a_i = _NO_BOUND if accel_max is None else float(accel_max[i])
            self.planned_axes.append(float(K[i, i]) * float(rate_max[i]) > plan_ratio * a_i)
            self.axes.append(
                AxisPlanMPC(
                    A[np.ix_(ix, ix)],
                    B[np.ix_(ix, [i])],
                    K[np.ix_([i], ix)],
                    X[np.ix_(ix, ix)],
                    R[np.ix_([i], [i])],
                    dt_s=dt_s,
                    horizon=horizon,
                    block=block,
                    u_max=float(rate_max[i]),
                    accel_max=_NO_BOUND if accel_max is None else float(accel_max[i]),
                    delay=delay,
                    free_accel=free_accel,
                    limit=limit,
                )
            )

    def reset(self) -> None:
        for a in self.axes:
            a.reset()

    @property
    def fallback_count(self) -> int:
        return sum(a.fallback_count for a in self.axes)

    def solve_error(
        self, e0: np.ndarray, u_ref: np.ndarray, u_prev: np.ndarray | None = None
    ) -> tuple[np.ndarray, SolveInfo, bool]:
        """Rate setpoints for the stacked error state ``e0``, the step's `SolveInfo` and
        whether any axis planned (a limit shaped the output)."""
        u = np.empty(3)
        planned, fallback = False, False
        iters, t_s = 0, 0.0
        for i, (ax, ix) in enumerate(zip(self.axes, self._ix, strict=True)):
            if not self.planned_axes[i]:
                ui, _ = ax.law_input(e0[ix], float(u_ref[i]))
                u[i] = min(max(ui, -ax.u_max), ax.u_max)
                if self._slew is not None and u_prev is not None:
                    d, up = self._slew[i], float(u_prev[i])
                    u[i] = min(max(u[i], up - d), up + d)
                planned |= u[i] != ui
                continue
            up = 0.0 if u_prev is None else float(u_prev[i])
            u[i], info = ax.solve(e0[ix], float(u_ref[i]), up)
            if info is not _LAW:
                planned = True
                fallback |= info.fallback
                iters += info.iterations
                t_s += info.solve_time_s
        if not planned:
            return u, _LAW, False
        status = "fallback" if fallback else "solved"
        return u, SolveInfo(status, not fallback, iters, t_s, fallback), True
