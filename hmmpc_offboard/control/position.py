"""Position loop: constrained incremental MPC on the translational dynamics -> attitude and
collective thrust.

Owns the outer loop that every attitude controller in the comparison flies under (the paper
confounds position and attitude control; we do not). Model (`model.translational_model`):
``p' = v``, ``v' = a + d`` per NED axis, with ``a`` the commanded acceleration (thrust/m plus
gravity) and ``d`` an acceleration-disturbance estimate (wind drag, mass error, thrust
mapping error) from a first-order observer, used as the MPC's affine term: offset-free
tracking without an integrator that winds up on constraints. Optionally
(``disturbance_heading_tau_s``) the estimate is the sum of a part fixed in NED (wind) and a
part fixed in the heading frame (yaw-rotated NED, from the attitude estimate): an autopilot's
tilt-estimate error, a CG offset or a canted motor push the vehicle along its own axes, so when
the heading turns (the paper's helix yaws along its velocity at 0.16 rad/s) an NED observer
chases a rotating disturbance and lags it. Constraints: box on ``a``
(vertical from the thrust range, checked against hover for any thrust-to-weight ratio by
`model.thrust_bounds`; horizontal from the tilt limit) and on its increments.
Output: thrust vector ``f = m (a - g e_z)`` -> attitude (yaw from the reference) and
collective thrust in newtons via `pid.attitude_from_thrust_vector`.

On solver failure the LQR law of the same weights is used. NED, SI units; pure.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np

from hmmpc_common.configschema import param
from hmmpc_common.quat import yaw_from_quat
from hmmpc_offboard.control.flatness import airframe_limits, attitude_rates, limit_force
from hmmpc_offboard.control.hinf import lqr
from hmmpc_offboard.control.mpc import IncrementalMPC, MPCSpec
from hmmpc_offboard.model import NominalModel, thrust_bounds, translational_model, zoh
from hmmpc_offboard.types import (
    AttitudeSetpoint,
    Reference,
    SolveInfo,
    VehicleState,
    slot_constructor,
)

__all__ = ["PositionMPC", "PositionMPCConfig", "preview_block_lengths"]

# `AttitudeSetpoint(q, thrust, yaw_rate_ff)` through its slots (`update` runs every tick).
_make_att_sp = slot_constructor(AttitudeSetpoint)


@dataclass(frozen=True, kw_only=True)
class PositionMPCConfig:
    rate_hz: float = param(50.0, lo=5.0, hi=500.0, unit="Hz")
    horizon: int = param(15, lo=1, hi=200)
    q_pos: tuple[float, ...] = param((8.0, 8.0, 10.0), lo=0.0, hi=1e6, length=3)
    q_vel: tuple[float, ...] = param((2.0, 2.0, 3.0), lo=0.0, hi=1e6, length=3)
    r_acc: tuple[float, ...] = param((0.5, 0.5, 0.5), lo=1e-9, hi=1e6, length=3)
    rd_acc: tuple[float, ...] = param((0.2, 0.2, 0.2), lo=0.0, hi=1e6, length=3)
    # The agile defaults (issue 22): tilt from the airframe, body-rate feed-forward from the
    # reference jerk, the vehicle file's drag fed forward, a 10 ms lead for the inner loop's
    # lag (docs/results.md, "Agile flight"). The preview MPC stays opt-in: it plans braking on
    # infeasible references but costs a QP over a second of reference per solve.
    tilt_max_rad: float | None = param(
        None,
        lo=0.05,
        hi=1.3,
        unit="rad",
        doc="None: derived from the thrust-to-weight ratio (`flatness.airframe_limits`)",
    )
    thrust_min_frac: float = param(0.1, lo=0.0, hi=0.9, doc="of max thrust")
    thrust_max_frac: float = param(0.9, lo=0.1, hi=1.0, doc="of max thrust, headroom for attitude")
    vertical_margin: float = param(
        1.15,
        lo=1.0,
        hi=3.0,
        doc="the derived tilt limit holds this x hover thrust vertically at the ceiling",
    )
    tilt_cap_rad: float = param(
        0.69, lo=0.05, hi=1.3, unit="rad", doc="the derived tilt limit never exceeds this"
    )
    preview_dt_s: float = param(
        0.02, lo=0.005, hi=1.0, unit="s", doc="grid of the previewed reference (coarse MPC)"
    )
    preview_horizon: int = param(
        50,
        lo=0,
        hi=200,
        doc="steps of the preview MPC (x preview_dt_s: seconds ahead); 0: no preview",
    )
    preview_blocks: int = param(
        10,
        lo=0,
        hi=200,
        doc="move blocks of the preview MPC (`preview_block_lengths`: the first steps "
        "single, then growing); 0 or >= preview_horizon: one move per step",
    )
    lead_s: float = param(
        0.01,
        lo=0.0,
        hi=0.5,
        unit="s",
        doc="the acceleration command leads by this x the reference jerk (inner-loop lag)",
    )
    rate_feedforward: bool = param(
        True, doc="body-rate feed-forward from the reference jerk (flatness) to the angle loop"
    )
    jerk_max_m_s3: float = param(60.0, lo=0.1, hi=1e4, unit="m/s^3")
    drag_feedforward: bool = param(
        True,
        doc="the vehicle file's body drag: fed forward along the reference velocity and "
        "taken out of the disturbance observer's residual",
    )
    rd_reference_relative: bool = param(
        True,
        doc="rd_acc weighs the change of the command less the reference's own change (the "
        "feed-forward passes through undamped); false: the change of the command",
    )
    disturbance_tau_s: float = param(0.5, lo=0.01, hi=100.0, unit="s")
    disturbance_max_m_s2: float = param(4.0, lo=0.0, hi=50.0, unit="m/s^2")
    disturbance_heading_tau_s: float = param(
        0.0,
        lo=0.0,
        hi=100.0,
        unit="s",
        doc="0: off; > 0: a second observer state fixed in the heading frame at this time "
        "constant (the estimate's tilt error, a CG offset: they turn with the vehicle)",
    )
    disturbance_smooth_s: float = param(
        0.0,
        lo=0.0,
        hi=100.0,
        unit="s",
        doc="0: off; > 0: the MPC uses the observer's output smoothed at this time constant",
    )
    max_iter: int = param(100, lo=1, hi=10000)


def _ned_sum(n: list[float], h: list[float], c: float, s: float, d_max: float) -> list[float]:
    """NED part ``n`` plus heading-frame part ``h`` (forward, right) rotated by the yaw whose
    cosine and sine are ``c``, ``s``; each axis clipped to +-``d_max``."""
    total = (n[0] + c * h[0] - s * h[1], n[1] + s * h[0] + c * h[1], n[2])
    return [min(max(v, -d_max), d_max) for v in total]


def preview_block_lengths(horizon: int, count: int) -> tuple[int, ...] | None:
    """Move blocking of the preview MPC (`MPCSpec.blocks`): ``count`` blocks over
    ``horizon`` steps, the first (up to 3) one step long, the rest growing geometrically
    (lengths rounded, each >= 1, summing to ``horizon``). None (one move per step) when
    ``count`` is 0 or at least ``horizon``. The first moves stay fine because the first
    move is what is applied: a coarse first step was measured worse (`_preview_mpc`)."""
    if count < 1 or count >= horizon:
        return None
    fine = min(3, count)
    rest, steps = count - fine, horizon - fine
    if rest == 0:
        return (1,) * (count - 1) + (horizon - count + 1,)
    # Ratio r >= 1 with 1 + r + ... + r^(rest-1) = steps (bisection; the sum grows with r).
    lo, hi = 1.0, float(steps)
    for _ in range(100):
        r = 0.5 * (lo + hi)
        if sum(r**i for i in range(rest)) < steps:
            lo = r
        else:
            hi = r
    bounds, c, prev = [], 0.0, 0
    for i in range(rest):
        c += lo**i
        b = min(max(round(c), prev + 1), steps - (rest - 1 - i))
        bounds.append(b)
        prev = b
    bounds[-1] = steps
    lengths = [b - a for a, b in zip([0, *bounds[:-1]], bounds, strict=True)]
    return (1,) * fine + tuple(sorted(lengths))  # rounding can leave a shorter one later


def _preview_mpc(
    cfg: PositionMPCConfig, q: np.ndarray, r: np.ndarray, u_min: np.ndarray, u_max: np.ndarray
) -> IncrementalMPC | None:
    """The MPC over the previewed reference: the same model and limits on the grid
    ``preview_dt_s`` for ``preview_horizon`` steps (1 s by default: long enough to plan a
    braking manoeuvre from 8 m/s at the x500's authority). On a coarser grid than the loop's
    the weights keep their continuous-time meaning: state and input weights x ``s``,
    increment weights / ``s`` (``s`` = grid step / loop step). A coarse grid was measured
    worse (x500 figure-8, 2 m/s: 0.027 m RMSE at 0.05 s x 20, 0.012 at 0.02 s x 50): its
    first move is the mean over a whole coarse step but is applied for one loop tick. The
    fine grid is kept cheap by move blocking instead (``preview_blocks``): fine first
    moves, coarse later ones. Measured (benchmarks/preview_blocking.py, x500 figure-8, 50
    steps): at 6 m/s, where the tilt limit binds on 85-90 % of the solves, 10 blocks took
    70 / 114 / 244 us (median / p99 / max) against 472 / 875 / 999 us unblocked, at 0.575
    against 0.585 m RMSE; at 4 m/s (no limit binds) 15 against 37 us median, at 0.025
    against 0.036 m. 6 blocks (a 40-step last block) tracked 4 m/s at 0.19 m. None when
    the preview is off."""
    if cfg.preview_horizon < 1:
        return None
    dt = cfg.preview_dt_s
    s = dt * cfg.rate_hz
    a, b = translational_model()
    ad, bd = zoh(a, b, dt)
    _, p = lqr(ad, bd, q * s, r * s, dt_s=dt)
    return IncrementalMPC(
        MPCSpec(
            ad,
            bd,
            horizon=cfg.preview_horizon,
            blocks=preview_block_lengths(cfg.preview_horizon, cfg.preview_blocks),
            Q=q * s,
            Rd=np.diag(cfg.rd_acc) / s,
            Ru=r * s,
            P=p,
            u_min=u_min,
            u_max=u_max,
            du_max=np.full(3, cfg.jerk_max_m_s3 * dt),
            max_iter=cfg.max_iter,
        )
    )


def _extrapolation_basis(horizon: int, dt: float) -> np.ndarray:
    """Constant-acceleration extrapolation of the reference over the horizon, linear in
    rho = [p, v, a] of the reference: p_ref(k) = p + k v + k2 a, v_ref(k) = v + k a
    (k = step time, k2 = k^2 / 2), as one (N+1) 6 x 9 matrix into the buffer [p_ref, v_ref]
    (N+1, 6), filled in place: this runs at 50 Hz inside a simulator meant to run at 100x."""
    k = np.arange(horizon + 1) * dt
    i3 = np.eye(3)
    return np.vstack(
        [np.block([[i3, kk * i3, 0.5 * kk**2 * i3], [np.zeros((3, 3)), i3, kk * i3]]) for kk in k]
    )


class PositionMPC:
    """Reference (pos/vel/acc/yaw) -> attitude setpoint + collective thrust (N)."""

    def __init__(self, model: NominalModel, cfg: PositionMPCConfig | None = None) -> None:
        self.cfg = cfg = cfg or PositionMPCConfig()
        self.model = model
        self.dt = 1.0 / cfg.rate_hz
        a, b = translational_model()
        self.ad, self.bd = zoh(a, b, self.dt)
        q = np.diag(np.concatenate([cfg.q_pos, cfg.q_vel]))
        r = np.diag(cfg.r_acc)
        self.k_lqr, p = lqr(self.ad, self.bd, q, r, dt_s=self.dt)
        g = model.gravity_m_s2
        bounds = thrust_bounds(
            model,
            cfg.thrust_min_frac,
            cfg.thrust_max_frac,
            keys=("position.thrust_min_frac", "position.thrust_max_frac"),
        )
        lim = airframe_limits(
            model,
            thrust_max_frac=cfg.thrust_max_frac,
            tilt_max_rad=cfg.tilt_max_rad,
            vertical_margin=cfg.vertical_margin,
            tilt_cap_rad=cfg.tilt_cap_rad,
        )
        self.design_notes = lim.notes + bounds.notes
        self.tilt_max_rad = lim.tilt_max_rad
        self._tan_tilt = math.tan(lim.tilt_max_rad)
        self._t_lim_n = (bounds.min_n, bounds.max_n)
        t_max = bounds.max_n / model.mass_kg
        t_min = bounds.min_n / model.mass_kg
        a_xy = g * self._tan_tilt
        self.u_min = np.array([-a_xy, -a_xy, g - t_max])
        self.u_max = np.array([a_xy, a_xy, g - t_min])
        self.mpc = IncrementalMPC(
            MPCSpec(
                self.ad,
                self.bd,
                horizon=cfg.horizon,
                Q=q,
                Rd=np.diag(cfg.rd_acc),
                Ru=r,
                P=p,
                u_min=self.u_min,
                u_max=self.u_max,
                du_max=np.full(3, cfg.jerk_max_m_s3 * self.dt),
                max_iter=cfg.max_iter,
            )
        )
        self.preview_mpc = _preview_mpc(cfg, q, r, self.u_min, self.u_max)
        self.preview_request: tuple[float, int] | None = (
            None if self.preview_mpc is None else (cfg.preview_dt_s, cfg.preview_horizon + 1)
        )
        self._e_d = self.bd.copy()  # the disturbance acts where the input does
        self._ref_basis = _extrapolation_basis(cfg.horizon, self.dt)
        self._rho = np.zeros(9)
        self._pack_rho = struct.Struct("9d").pack_into
        self._obs_gain = self.dt / cfg.disturbance_tau_s
        self._smooth_a = (
            1.0 - math.exp(-self.dt / cfg.disturbance_smooth_s)
            if cfg.disturbance_smooth_s > 0
            else 0.0
        )
        self._obs_gain_h = (
            self.dt / cfg.disturbance_heading_tau_s if cfg.disturbance_heading_tau_s > 0 else 0.0
        )
        self._g_ned = np.array([0.0, 0.0, model.gravity_m_s2])
        self._x_ref = np.zeros((cfg.horizon + 1, 6))
        self._x_ref_flat = self._x_ref.reshape(-1)
        # `update` works on Python floats where numpy's per-call overhead on 3-vectors is
        # ~10x the arithmetic (the same IEEE operations, in the same order, as the array
        # expressions they replace).
        self._g_l = self._g_ned.tolist()
        self._u_lo_l, self._u_hi_l = self.u_min.tolist(), self.u_max.tolist()
        m = model.mass_kg
        self._drag_lin = [c / m for c in model.drag_linear_n_s_m]
        self._drag_quad = [c / m for c in model.drag_quadratic_n_s2_m2]
        self._drag_on = cfg.drag_feedforward and any(self._drag_lin + self._drag_quad)
        self.reset()

    def reset(self) -> None:
        self.mpc.reset()
        if self.preview_mpc is not None:
            self.preview_mpc.reset()
        self._u_prev: list[float] | None = None
        self._ff_last: list[float] | None = None  # the reference's own input, last tick
        self._v_last: list[float] | None = None
        self.d_hat = np.zeros(3)
        self._d_hat_l = [0.0, 0.0, 0.0]  # the observer's state, as floats
        self._d_sm_l = [0.0, 0.0, 0.0]  # its smoothed output (disturbance_smooth_s)
        self._d_ned_l = [0.0, 0.0, 0.0]  # its NED part (unused while the heading part is off)
        self._d_head_l = [0.0, 0.0]  # its heading-frame part (forward, right)
        self._d_ned_sm_l = [0.0, 0.0, 0.0]  # the two parts smoothed (disturbance_smooth_s)
        self._d_head_sm_l = [0.0, 0.0]
        self.last_info = SolveInfo()
        self.fallback_count = 0
        self.grounded = False

    def set_grounded(self, grounded: bool) -> None:
        """On the ground the disturbance observer holds its estimate (`Cascade.set_grounded`)."""
        self.grounded = grounded

    def _update_two_frame(
        self, state: VehicleState, r0: float, r1: float, r2: float
    ) -> tuple[list[float], list[float]]:
        """The observer as NED part + heading-frame part, both driven by the same NED
        residual (the heading part through the yaw rotation). Returns their NED sum (the
        observer's state) and the sum the MPC uses: with ``disturbance_smooth_s`` each part
        smoothed in its own frame (a push fixed in the heading frame, smoothed in NED while
        the heading turns, would lag again). Each part is clipped to
        ``disturbance_max_m_s2`` per axis, the sums too. The heading part is horizontal: a
        vertical disturbance does not turn with the heading."""
        gain, gain_h, d_max = self._obs_gain, self._obs_gain_h, self.cfg.disturbance_max_m_s2
        yaw = yaw_from_quat(np.asarray(state.q_ned_frd, float).tolist())
        c, s = math.cos(yaw), math.sin(yaw)
        n = self._d_ned_l
        n = [min(max(n[i] + gain * r, -d_max), d_max) for i, r in enumerate((r0, r1, r2))]
        h = self._d_head_l
        rf, rr = c * r0 + s * r1, -s * r0 + c * r1  # the residual in the heading frame
        h = [min(max(h[i] + gain_h * r, -d_max), d_max) for i, r in enumerate((rf, rr))]
        self._d_ned_l, self._d_head_l = n, h
        raw = _ned_sum(n, h, c, s, d_max)
        a = self._smooth_a
        if a == 0.0:
            return raw, raw
        ns, hs = self._d_ned_sm_l, self._d_head_sm_l
        ns = [ns[i] + a * (n[i] - ns[i]) for i in range(3)]
        hs = [hs[i] + a * (h[i] - hs[i]) for i in range(2)]
        self._d_ned_sm_l, self._d_head_sm_l = ns, hs
        return raw, _ned_sum(ns, hs, c, s, d_max)

    def update(self, state: VehicleState, ref: Reference, t: float) -> AttitudeSetpoint:
        cfg = self.cfg
        v = np.asarray(state.vel_ned, float).tolist()
        d_hat, last, u_prev = self._d_hat_l, self._v_last, self._u_prev
        if last is not None and u_prev is not None and not self.grounded:
            # resid = (v - v_last) / dt - u_prev - d_hat; d_hat += gain resid, clipped
            # (max/min pass NaN through as np.maximum/np.minimum do).
            # Unrolled over the three axes (a comprehension costs ~1 us more a call).
            dt, gain, d_max = self.dt, self._obs_gain, cfg.disturbance_max_m_s2
            v0, v1, v2 = v
            h0, h1, h2 = d_hat
            r0 = (v0 - last[0]) / dt - u_prev[0] - h0
            r1 = (v1 - last[1]) / dt - u_prev[1] - h1
            r2 = (v2 - last[2]) / dt - u_prev[2] - h2
            if self._drag_on:
                # The drag the model knows is not a disturbance to estimate.
                k0, k1, k2 = self._drag_acc(state, last)
                r0, r1, r2 = r0 - k0, r1 - k1, r2 - k2
            if self._obs_gain_h == 0.0:
                d_hat = [
                    min(max(h0 + gain * r0, -d_max), d_max),
                    min(max(h1 + gain * r1, -d_max), d_max),
                    min(max(h2 + gain * r2, -d_max), d_max),
                ]
            else:
                d_hat, used = self._update_two_frame(state, r0, r1, r2)
            self._d_hat_l = d_hat
            if self._obs_gain_h != 0.0:
                d_hat = used
                self._d_sm_l = used
            elif self._smooth_a > 0.0:
                # What the MPC uses: the observer's output through one more first-order
                # stage. The observer differentiates the velocity; alone it passes the
                # velocity's noise to the acceleration at a gain ~1 / tau at any frequency.
                a, sm = self._smooth_a, self._d_sm_l
                d_hat = [sm[0] + a * (d_hat[0] - sm[0]), sm[1] + a * (d_hat[1] - sm[1]),
                         sm[2] + a * (d_hat[2] - sm[2])]  # fmt: skip
                self._d_sm_l = d_hat
            self.d_hat = np.array(d_hat)
        elif self._smooth_a > 0.0:
            d_hat = self._d_sm_l
        self._v_last = v
        k = (0.0, 0.0, 0.0)
        if self._drag_on:
            # Flatness with drag: the acceleration the reference needs includes beating the
            # drag at the reference velocity; the MPC sees it as a known disturbance.
            k = self._drag_acc(state, np.asarray(ref.vel_ned, float).tolist())
            d_hat = [d_hat[0] + k[0], d_hat[1] + k[1], d_hat[2] + k[2]]
        if cfg.rd_reference_relative:
            # Rd damps the command's change; on a moving reference that change is the
            # reference's own (jerk x dt), and damping it makes the command lag the
            # feed-forward: a steady error on any curved path (6 mm on a 3 m/s circle of a
            # point mass). The MPC sees the last command advanced by the reference's change.
            # Only while the reference stays inside the input bounds: where it asks for
            # more than the airframe has, the command is damped as before.
            a = np.asarray(ref.acc_ned, float).tolist()
            ff = [a[0] - k[0], a[1] - k[1], a[2] - k[2]]
            last_ff, self._ff_last = self._ff_last, ff
            if u_prev is not None and last_ff is not None:
                if self._feasible(ff) and self._feasible(last_ff):
                    u_prev = [u_prev[i] + ff[i] - last_ff[i] for i in range(3)]
        pos = np.asarray(state.pos_ned, float).tolist()
        pv = ref.preview
        if pv is not None and self.preview_mpc is not None:
            u, info = self._solve_preview(pos, v, d_hat, u_prev, ref)
        else:
            u, info = self._solve_extrapolated(pos, v, d_hat, u_prev, ref)
        self.last_info = info
        return self._setpoint(u, ref)

    def _solve_extrapolated(
        self,
        pos: list[float],
        v: list[float],
        d_hat: list[float],
        u_prev: list[float] | None,
        ref: Reference,
    ) -> tuple[list[float], SolveInfo]:
        """The MPC on the fine grid, the reference extrapolated at constant acceleration
        (a reference without a preview)."""
        acc = np.asarray(ref.acc_ned, float).tolist()
        rho = self._rho
        self._pack_rho(
            rho,
            0,
            *np.asarray(ref.pos_ned, float).tolist(),
            *np.asarray(ref.vel_ned, float).tolist(),
            *acc,
        )
        self._ref_basis.dot(rho, out=self._x_ref_flat)
        u_ref = [acc[0] - d_hat[0], acc[1] - d_hat[1], acc[2] - d_hat[2]]
        if u_prev is None:
            u_prev = u_ref
        affine = self._e_d.dot(np.array(d_hat) if self._drag_on else self.d_hat).tolist()
        # [x0, u_prev, x_ref (zero: the trajectory is r_traj), u_ref, affine]
        step = [*pos, *v, *u_prev, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, *u_ref, *affine]
        u, info = self.mpc.solve_packed_floats(step, self._x_ref)
        if u is None:
            return self._fallback(pos, v, u_ref, self._x_ref[0], info)
        return u, info

    def _solve_preview(
        self,
        pos: list[float],
        v: list[float],
        d_hat: list[float],
        u_prev: list[float] | None,
        ref: Reference,
    ) -> tuple[list[float], SolveInfo]:
        """The MPC over the previewed reference on its coarse grid: rows 1..N of the
        preview are the state reference, rows 0..N-1 less the disturbance estimate the
        input reference. A preview on another grid is resampled (linear in time)."""
        mpc, pv = self.preview_mpc, ref.preview
        assert mpc is not None and pv is not None
        n_rows = self.cfg.preview_horizon + 1
        pos_r, vel_r, acc_r = (np.asarray(a, float) for a in (pv.pos_ned, pv.vel_ned, pv.acc_ned))
        if pv.dt_s != self.cfg.preview_dt_s or pos_r.shape[0] != n_rows:
            tk = np.arange(n_rows) * self.cfg.preview_dt_s
            ts = np.arange(pos_r.shape[0]) * pv.dt_s
            pos_r, vel_r, acc_r = (
                np.column_stack([np.interp(tk, ts, a[:, i]) for i in range(3)])
                for a in (pos_r, vel_r, acc_r)
            )
        x_ref = np.hstack([pos_r, vel_r])
        u_traj = acc_r[:-1] - np.asarray(d_hat)
        u_ref0 = u_traj[0].tolist()
        if u_prev is None:
            u_prev = u_ref0
        affine = self._e_d.dot(np.array(d_hat) if self._drag_on else self.d_hat).tolist()
        step = [*pos, *v, *u_prev, *([0.0] * 9), *affine]
        u, info = mpc.solve_packed_floats(step, x_ref, u_traj)
        if u is None:
            return self._fallback(pos, v, u_ref0, x_ref[0], info)
        return u, info

    def _feasible(self, acc: list[float]) -> bool:
        """Whether the acceleration (NED, gravity in it) is inside the limits `limit_force`
        keeps: the collective range and the tilt limit, with 25 % to spare."""
        mass, g = self.model.mass_kg, self._g_l
        f0, f1, f2 = (mass * (acc[i] - g[i]) for i in range(3))
        t_min, t_max = self._t_lim_n
        up, h = -f2, math.hypot(f0, f1)
        return (
            up > 0.0
            and t_min < math.sqrt(up * up + h * h) < 0.75 * t_max
            and h < 0.75 * up * self._tan_tilt
        )

    def _drag_acc(self, state: VehicleState, v: list[float]) -> tuple[float, float, float]:
        """The NED acceleration (m/s^2) of the model's body-frame drag at the NED velocity
        ``v`` and the estimated attitude (air at rest: wind is the observer's)."""
        w, x, y, z = np.asarray(state.q_ned_frd, float).tolist()
        r00, r01, r02 = 1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)
        r10, r11, r12 = 2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)
        r20, r21, r22 = 2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)
        b0 = r00 * v[0] + r10 * v[1] + r20 * v[2]
        b1 = r01 * v[0] + r11 * v[1] + r21 * v[2]
        b2 = r02 * v[0] + r12 * v[1] + r22 * v[2]
        kl, kq = self._drag_lin, self._drag_quad
        f0 = -kl[0] * b0 - kq[0] * abs(b0) * b0
        f1 = -kl[1] * b1 - kq[1] * abs(b1) * b1
        f2 = -kl[2] * b2 - kq[2] * abs(b2) * b2
        return (
            r00 * f0 + r01 * f1 + r02 * f2,
            r10 * f0 + r11 * f1 + r12 * f2,
            r20 * f0 + r21 * f1 + r22 * f2,
        )

    def _fallback(
        self, pos: list[float], v: list[float], u_ref: list[float], x_ref0: np.ndarray,
        info: SolveInfo,
    ) -> tuple[list[float], SolveInfo]:  # fmt: skip
        """The LQR law of the same weights, clipped into the input bounds (a failed solve)."""
        x0 = np.array([*pos, *v])
        u_arr = np.clip(np.array(u_ref) - self.k_lqr @ (x0 - x_ref0), self.u_min, self.u_max)
        self.fallback_count += 1
        return u_arr.tolist(), SolveInfo(
            info.status, False, info.iterations, info.solve_time_s, True
        )

    def _setpoint(self, u: list[float], ref: Reference) -> AttitudeSetpoint:
        """The MPC's acceleration ``u`` (led by ``lead_s`` x the reference jerk) as a thrust
        force inside the airframe's limits (vertical first), then attitude, collective and
        body-rate feed-forward by flatness. What the observer and the next solve take as
        the applied input is the limited acceleration, without the lead."""
        cfg = self.cfg
        mass, g = self.model.mass_kg, self._g_l
        jerk = np.asarray(ref.jerk_ned, float).tolist()
        lead = cfg.lead_s
        f0, f1, f2 = limit_force(
            mass * (u[0] + lead * jerk[0] - g[0]),
            mass * (u[1] + lead * jerk[1] - g[1]),
            mass * (u[2] + lead * jerk[2] - g[2]),
            *self._t_lim_n,
            self._tan_tilt,
        )
        self._u_prev = [
            f0 / mass + g[0] - lead * jerk[0],
            f1 / mass + g[1] - lead * jerk[1],
            f2 / mass + g[2] - lead * jerk[2],
        ]
        yaw_rate = ref.yaw_rate_rad_s
        q_sp, thrust, rates = attitude_rates(f0, f1, f2, ref.yaw_rad, jerk, yaw_rate, mass)
        if not cfg.rate_feedforward:
            return _make_att_sp(q_sp, thrust, yaw_rate, None)
        return _make_att_sp(q_sp, thrust, yaw_rate, np.array(rates))
