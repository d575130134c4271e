"""Position loop: constrained incremental MPC on the translational dynamics -> attitude and
collective thrust.

Owns the outer loop that every attitude controller in the comparison flies under (the paper
confounds position and attitude control; we do not). Model (`model.translational_model`):
``p' = v``, ``v' = a + d`` per NED axis, with ``a`` the commanded acceleration (thrust/m plus
gravity) and ``d`` an acceleration-disturbance estimate (wind drag, mass error, thrust
mapping error) from a first-order observer, used as the MPC's affine term: offset-free
tracking without an integrator that winds up on constraints. Constraints: box on ``a``
(vertical from the thrust range, checked against hover for any thrust-to-weight ratio by
`model.thrust_bounds`; horizontal from the tilt limit) and on its increments.
Output: thrust vector ``f = m (a - g e_z)`` -> attitude (yaw from the reference) and
collective thrust in newtons via `pid.attitude_from_thrust_vector`.

On solver failure the LQR law of the same weights is used. NED, SI units; pure.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hmmpc_common.configschema import param
from hmmpc_offboard.control.hinf import lqr
from hmmpc_offboard.control.mpc import IncrementalMPC, MPCSpec
from hmmpc_offboard.control.pid import attitude_from_thrust_vector
from hmmpc_offboard.model import NominalModel, thrust_bounds, translational_model, zoh
from hmmpc_offboard.types import AttitudeSetpoint, Reference, SolveInfo, VehicleState

__all__ = ["PositionMPC", "PositionMPCConfig"]


@dataclass(frozen=True, kw_only=True)
class PositionMPCConfig:
    rate_hz: float = param(50.0, lo=5.0, hi=500.0, unit="Hz")
    horizon: int = param(15, lo=1, hi=200)
    q_pos: tuple[float, ...] = param((8.0, 8.0, 10.0), lo=0.0, hi=1e6, length=3)
    q_vel: tuple[float, ...] = param((2.0, 2.0, 3.0), lo=0.0, hi=1e6, length=3)
    r_acc: tuple[float, ...] = param((0.5, 0.5, 0.5), lo=1e-9, hi=1e6, length=3)
    rd_acc: tuple[float, ...] = param((0.2, 0.2, 0.2), lo=0.0, hi=1e6, length=3)
    tilt_max_rad: float = param(0.6, lo=0.05, hi=1.3, unit="rad")
    thrust_min_frac: float = param(0.1, lo=0.0, hi=0.9, doc="of max thrust")
    thrust_max_frac: float = param(0.9, lo=0.1, hi=1.0, doc="of max thrust, headroom for attitude")
    jerk_max_m_s3: float = param(60.0, lo=0.1, hi=1e4, unit="m/s^3")
    disturbance_tau_s: float = param(0.5, lo=0.01, hi=100.0, unit="s")
    disturbance_max_m_s2: float = param(4.0, lo=0.0, hi=50.0, unit="m/s^2")
    max_iter: int = param(100, lo=1, hi=10000)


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
        self.design_notes = bounds.notes
        t_max = bounds.max_n / model.mass_kg
        t_min = bounds.min_n / model.mass_kg
        a_xy = g * math.tan(cfg.tilt_max_rad)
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
        self._e_d = self.bd.copy()  # the disturbance acts where the input does
        k = np.arange(cfg.horizon + 1) * self.dt
        self._k, self._k2 = k[:, None], 0.5 * k[:, None] ** 2
        # Per-call constants and the reference-trajectory buffer [p_ref, v_ref] (N+1, 6),
        # filled in place: this runs at 50 Hz inside a simulator meant to run at 100x.
        self._obs_gain = self.dt / cfg.disturbance_tau_s
        self._g_ned = np.array([0.0, 0.0, model.gravity_m_s2])
        self._x_ref = np.zeros((cfg.horizon + 1, 6))
        self._p_ref, self._v_ref = self._x_ref[:, :3], self._x_ref[:, 3:]
        self.reset()

    def reset(self) -> None:
        self.mpc.reset()
        self._u_prev: np.ndarray | None = None
        self._v_last: np.ndarray | None = None
        self.d_hat = np.zeros(3)
        self.last_info = SolveInfo()
        self.fallback_count = 0
        self.grounded = False

    def set_grounded(self, grounded: bool) -> None:
        """On the ground the disturbance observer holds its estimate (`Cascade.set_grounded`)."""
        self.grounded = grounded

    def update(self, state: VehicleState, ref: Reference, t: float) -> AttitudeSetpoint:
        cfg = self.cfg
        v = np.asarray(state.vel_ned, float)
        if self._v_last is not None and self._u_prev is not None and not self.grounded:
            resid = (v - self._v_last) / self.dt - self._u_prev - self.d_hat
            d_max = cfg.disturbance_max_m_s2
            # np.clip's wrapper costs more than the two ufuncs it runs.
            self.d_hat = np.minimum(np.maximum(self.d_hat + self._obs_gain * resid, -d_max), d_max)
        self._v_last = v.copy()
        x0 = np.concatenate([state.pos_ned, v])
        # Constant-acceleration extrapolation of the reference over the horizon:
        # p_ref = p + k v + k2 a, v_ref = v + k a, evaluated in that order into the buffer.
        p_ref, v_ref = self._p_ref, self._v_ref
        np.multiply(self._k, ref.vel_ned, out=p_ref)
        np.add(ref.pos_ned, p_ref, out=p_ref)
        p_ref += self._k2 * ref.acc_ned
        np.multiply(self._k, ref.acc_ned, out=v_ref)
        np.add(ref.vel_ned, v_ref, out=v_ref)
        x_ref = self._x_ref
        u_ref = ref.acc_ned - self.d_hat
        u_prev = u_ref if self._u_prev is None else self._u_prev
        u, info = self.mpc.solve(x0, u_prev, x_ref, u_ref, affine=self._e_d @ self.d_hat)
        if u is None:
            u = np.clip(u_ref - self.k_lqr @ (x0 - x_ref[0]), self.u_min, self.u_max)
            info = SolveInfo(info.status, False, info.iterations, info.solve_time_s, True)
            self.fallback_count += 1
        self.last_info = info
        self._u_prev = u
        f = self.model.mass_kg * (u - self._g_ned)
        q_sp, thrust = attitude_from_thrust_vector(f, ref.yaw_rad, cfg.tilt_max_rad)
        thrust = min(thrust, self.model.max_thrust_n)
        return AttitudeSetpoint(
            q_ned_frd=q_sp, thrust_n=thrust, yaw_rate_ff_rad_s=ref.yaw_rate_rad_s
        )
