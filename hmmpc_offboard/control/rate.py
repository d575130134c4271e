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
from hmmpc_offboard.frames import cross3
from hmmpc_offboard.model import NominalModel, rate_model, zoh
from hmmpc_offboard.types import RateSetpoint, SolveInfo, TorqueCommand, VehicleState

__all__ = ["RateMPC", "RateMPCConfig"]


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
        self.reset()

    def reset(self) -> None:
        self.mpc.reset()
        self._tau_act = np.zeros(3)
        self._tau_cmd = np.zeros(3)
        self._d_hat = np.zeros(3)
        self._omega_last: np.ndarray | None = None
        self.last_info = SolveInfo()
        self.fallback_count = 0
        # Work buffers: this runs at 250-500 Hz, where allocating six small arrays per call
        # costs as much as the QP itself.
        self._x0 = np.zeros(6)
        self._x_ref = np.zeros(6)
        self._w = np.zeros(6)

    def update(self, state: VehicleState, sp: RateSetpoint, t: float) -> TorqueCommand:
        omega = state.omega_frd
        j = self._j
        gyro = cross3(omega, j * omega)
        d_hat = self._d_hat
        if self._omega_last is not None:
            # Observer: measured angular acceleration vs the torque we believe acts.
            resid = j * (omega - self._omega_last) * self._inv_dt + gyro - self._tau_act - d_hat
            d_hat += self._obs_gain * resid
            np.minimum(np.maximum(d_hat, -self.tau_max, out=d_hat), self.tau_max, out=d_hat)
        self._omega_last = omega.copy()
        x0, x_ref, w = self._x0, self._x_ref, self._w
        x0[:3] = omega
        x0[3:] = self._tau_act
        x_ref[:3] = sp.omega_frd
        np.negative(d_hat, out=x_ref[3:])
        u_ref = x_ref[3:]
        np.multiply(self._dt_over_j, d_hat, out=w[:3])
        u, info = self.mpc.solve(x0, self._tau_cmd, x_ref, u_ref, affine=w)
        if u is None:
            u = np.clip(u_ref - self.k_lqr @ (x0 - x_ref), -self.tau_max, self.tau_max)
            info = SolveInfo(info.status, False, info.iterations, info.solve_time_s, True)
            self.fallback_count += 1
        self.last_info = info
        self._tau_cmd = u
        # Predict the achieved torque one step ahead through the rotor lag.
        self._tau_act = self._lag * self._tau_act + (1.0 - self._lag) * u
        return TorqueCommand(tau_frd=u + gyro, thrust_n=sp.thrust_n)
