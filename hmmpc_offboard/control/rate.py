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
        self._tau_cmd = np.zeros(3)
        self._d_hat = [0.0, 0.0, 0.0]
        self._omega_last: list[float] | None = None
        self.last_info = SolveInfo()
        self.fallback_count = 0

    def update(self, state: VehicleState, sp: RateSetpoint, t: float) -> TorqueCommand:
        omega = np.asarray(state.omega_frd, dtype=float).tolist()
        w0, w1, w2 = omega
        j = self._j_l
        jw0, jw1, jw2 = j[0] * w0, j[1] * w1, j[2] * w2
        gyro = (w1 * jw2 - w2 * jw1, w2 * jw0 - w0 * jw2, w0 * jw1 - w1 * jw0)  # omega x J omega
        tau_act, d_hat, last = self._tau_act, self._d_hat, self._omega_last
        if last is not None:
            # Observer: measured angular acceleration vs the torque we believe acts.
            inv_dt, gain = self._inv_dt, self._obs_gain
            lo, hi = self._neg_tau_max_l, self._tau_max_l
            for i in range(3):
                resid = j[i] * (omega[i] - last[i]) * inv_dt + gyro[i] - tau_act[i] - d_hat[i]
                d_hat[i] = min(max(d_hat[i] + gain * resid, lo[i]), hi[i])
        self._omega_last = omega
        d0, d1, d2 = d_hat
        x0 = np.array([w0, w1, w2, *tau_act])
        x_ref = np.array([*np.asarray(sp.omega_frd, dtype=float).tolist(), -d0, -d1, -d2])
        u_ref = x_ref[3:]
        dj = self._dt_over_j_l
        w = np.array([dj[0] * d0, dj[1] * d1, dj[2] * d2, 0.0, 0.0, 0.0])
        u, info = self.mpc.solve(x0, self._tau_cmd, x_ref, u_ref, affine=w)
        if u is None:
            u = np.clip(u_ref - self.k_lqr @ (x0 - x_ref), -self.tau_max, self.tau_max)
            info = SolveInfo(info.status, False, info.iterations, info.solve_time_s, True)
            self.fallback_count += 1
        self.last_info = info
        self._tau_cmd = u
        # Predict the achieved torque one step ahead through the rotor lag.
        lag = self._lag
        u_l = u.tolist()
        self._tau_act = [lag * tau_act[i] + (1.0 - lag) * u_l[i] for i in range(3)]
        return _make_torque(
            np.array([u_l[0] + gyro[0], u_l[1] + gyro[1], u_l[2] + gyro[2]]), sp.thrust_n
        )
