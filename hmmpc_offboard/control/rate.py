"""Angular-velocity loop: constrained incremental MPC from body-rate setpoint to body torques.

Owns the rate MPC of the paper's dual cascade and its fallback. Design model (`model.rate_model`):
``omega' = J^-1 (tau_act + d)``, ``tau_act' = (tau_cmd - tau_act) / tau_motor``, with the
gyroscopic ``omega x J omega`` fed forward (so the linear model holds at any rate) and an
input-disturbance estimate ``d`` (N m) from a first-order observer, which makes the loop
offset-free against steady torque disturbances (CG offset, motor mismatch, wind moments).
Torque bounds come from the rotor limits through the mixer (`NominalModel.torque_max_nm`).
On solver failure the loop falls back to the LQR gain of the same weights (never to zero).

Conventions: FRD body axes, rad/s, N m; ``t`` in seconds. Pure: no clocks, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hmmpc_common.configschema import param
from hmmpc_offboard.control.hinf import lqr
from hmmpc_offboard.control.mpc import IncrementalMPC, MPCSpec
from hmmpc_offboard.model import NominalModel, rate_model, zoh
from hmmpc_offboard.types import (
    RateSetpoint,
    SolveInfo,
    TorqueCommand,
    VehicleState,
    slot_constructor,
)

__all__ = ["RateMPC", "RateMPCConfig"]

# `TorqueCommand(tau, thrust)` without the frozen dataclass's per-field ``object.__setattr__``
# (`update` runs every control tick).
_make_torque = slot_constructor(TorqueCommand)
_ZEROS3 = (0.0, 0.0, 0.0)


@dataclass(frozen=True, kw_only=True)
class RateMPCConfig:
    rate_hz: float = param(250.0, lo=50.0, hi=2000.0, unit="Hz")
    horizon: int = param(8, lo=1, hi=100)
    q_rate: tuple[float, ...] = param((1.0, 1.0, 0.5), lo=0.0, hi=1e6, length=3, doc="(rad/s)^-2")
    r_torque: tuple[float, ...] = param(
        (5.0, 5.0, 5.0), lo=1e-9, hi=1e9, length=3, doc="per (N m)^2 on |tau - tau_ref|"
    )
    rd_torque: tuple[float, ...] = param((2.0, 2.0, 2.0), lo=0.0, hi=1e9, length=3)
    torque_margin: float = param(0.9, lo=0.1, hi=1.0, doc="fraction of mixer authority used")
    disturbance_tau_s: float = param(0.1, lo=0.005, hi=10.0, unit="s", doc="observer time constant")
    max_iter: int = param(60, lo=1, hi=10000)
    r_scale_by_inertia: bool = param(
        True, doc="weights r_torque are per J^2 (airframe-independent)"
    )


class RateMPC:
    """Body-rate setpoint -> torque command through a constrained OSQP MPC."""

    def __init__(self, model: NominalModel, cfg: RateMPCConfig | None = None) -> None:
        self.cfg = cfg = cfg or RateMPCConfig()
        self.model = model
        self.dt = 1.0 / cfg.rate_hz
        j = np.asarray(model.inertia_kg_m2, float)
        self._j = j
        a, b = rate_model(j, model.motor_tau_s)
        self.ad, self.bd = zoh(a, b, self.dt)
        q = np.diag(np.concatenate([cfg.q_rate, np.full(3, 1e-6)]))
        # Weights in angular-acceleration units (per J^2, with 1e-4 so the defaults are O(1)):
        # the same numbers then fit a 0.7 kg and a 2 kg airframe.
        scale = 1e-4 / j**2 if cfg.r_scale_by_inertia else np.ones(3)
        r = np.diag(np.asarray(cfg.r_torque) * scale)
        rd = np.diag(np.asarray(cfg.rd_torque) * scale)
        self.k_lqr, p_lqr = lqr(self.ad, self.bd, q, r, dt_s=self.dt)
        self.tau_max = model.torque_max_nm * cfg.torque_margin
        self.mpc = IncrementalMPC(
            MPCSpec(
                self.ad,
                self.bd,
                horizon=cfg.horizon,
                Q=q,
                Rd=rd,
                Ru=r,
                P=p_lqr,
                u_min=-self.tau_max,
                u_max=self.tau_max,
                max_iter=cfg.max_iter,
            )
        )
        # The disturbance enters like torque but without the motor lag: w = [dt/J d; 0].
        self._dt_over_j = self.dt / j
        self._inv_dt = 1.0 / self.dt
        self._obs_gain = self.dt / cfg.disturbance_tau_s
        self._lag = float(np.exp(-self.dt / model.motor_tau_s))
        # `update` runs at 250-500 Hz on 3-vectors, where numpy's per-call overhead is ~10x
        # the arithmetic: it works on Python floats (the same IEEE operations in the same
        # order as the array expressions they replace) and builds one array per output.
        self._j_l = j.tolist()
        self._dt_over_j_l = self._dt_over_j.tolist()
        self._tau_max_l = self.tau_max.tolist()
        self._neg_tau_max_l = (-self.tau_max).tolist()
        self.reset()

    def reset(self) -> None:
        self.mpc.reset()
        self._tau_act = [0.0, 0.0, 0.0]
        self._tau_cmd_l = [0.0, 0.0, 0.0]  # the last command, for the MPC's step data
        self._d_hat = [0.0, 0.0, 0.0]
        self._omega_last: list[float] | None = None
        self.last_info = SolveInfo()
        self.fallback_count = 0

    def update(self, state: VehicleState, sp: RateSetpoint, t: float) -> TorqueCommand:
        omega = np.asarray(state.omega_frd, dtype=float).tolist()
        w0, w1, w2 = omega
        j = self._j_l
        jw0, jw1, jw2 = j[0] * w0, j[1] * w1, j[2] * w2
        # omega x J omega
        g0, g1, g2 = w1 * jw2 - w2 * jw1, w2 * jw0 - w0 * jw2, w0 * jw1 - w1 * jw0
        tau_act, d_hat, last = self._tau_act, self._d_hat, self._omega_last
        a0, a1, a2 = tau_act
        if last is not None:
            # Observer: measured angular acceleration vs the torque we believe acts.
            # Unrolled over the three axes (a Python loop with indexing costs ~2 us a tick).
            inv_dt, gain = self._inv_dt, self._obs_gain
            lo, hi = self._neg_tau_max_l, self._tau_max_l
            j0, j1, j2 = j
            dh0, dh1, dh2 = d_hat
            r0 = j0 * (w0 - last[0]) * inv_dt + g0 - a0 - dh0
            r1 = j1 * (w1 - last[1]) * inv_dt + g1 - a1 - dh1
            r2 = j2 * (w2 - last[2]) * inv_dt + g2 - a2 - dh2
            d_hat[0] = min(max(dh0 + gain * r0, lo[0]), hi[0])
            d_hat[1] = min(max(dh1 + gain * r1, lo[1]), hi[1])
            d_hat[2] = min(max(dh2 + gain * r2, lo[2]), hi[2])
        self._omega_last = omega
        d0, d1, d2 = d_hat
        s0, s1, s2 = np.asarray(sp.omega_frd, dtype=float).tolist()
        dj = self._dt_over_j_l
        n0, n1, n2 = -d0, -d1, -d2
        c0, c1, c2 = self._tau_cmd_l
        e0, e1, e2 = dj[0] * d0, dj[1] * d1, dj[2] * d2
        # The MPC's step data as floats in one go: x0 = [omega, tau_act], u_prev = the last
        # command, x_ref = [omega_sp, -d], u_ref = -d, affine w = [dt/J d; 0].
        step = [w0, w1, w2, a0, a1, a2, c0, c1, c2, s0, s1, s2, n0, n1, n2, n0, n1, n2, e0, e1, e2]
        step += _ZEROS3
        u_l, info = self.mpc.solve_packed_floats(step)
        if u_l is None:
            x0 = np.array([w0, w1, w2, a0, a1, a2])
            x_ref = np.array([s0, s1, s2, n0, n1, n2])
            u_ref = x_ref[3:]
            u = np.clip(u_ref - self.k_lqr @ (x0 - x_ref), -self.tau_max, self.tau_max)
            info = SolveInfo(info.status, False, info.iterations, info.solve_time_s, True)
            self.fallback_count += 1
            u_l = u.tolist()
        self.last_info = info
        self._tau_cmd_l = u_l
        # Predict the achieved torque one step ahead through the rotor lag.
        lag = self._lag
        lag1 = 1.0 - lag
        u0, u1, u2 = u_l
        self._tau_act = [lag * a0 + lag1 * u0, lag * a1 + lag1 * u1, lag * a2 + lag1 * u2]
        return _make_torque(np.array([u0 + g0, u1 + g1, u2 + g2]), sp.thrust_n)
