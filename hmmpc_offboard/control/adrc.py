"""Linear ADRC attitude baseline (Gao 2003): per axis, angle -> torque.

Owns the ADRC angle controller the paper compares against. Per axis the plant is treated as
``theta'' = f + b0 u`` with ``b0 = 1 / J`` and ``f`` the "total disturbance"; a third-order
linear extended state observer (poles at ``-omega_o``, bandwidth parameterisation) estimates
``[theta, theta', f]`` and the law is ``u = (omega_c^2 (r - z1) - 2 omega_c z2 - z3) / b0``
(critically damped PD on the estimate, disturbance cancelled). The ESO is discretised with
the exact ZOH of its linear dynamics at the loop rate.

Angles: ZYX Euler angles of the measured attitude (yaw unwrapped) and of the setpoint, as
the paper's ADRC; Euler accelerations are taken as body angular accelerations (small roll
and pitch; the rest lands in the ESO's total disturbance). The yaw-rate feed-forward is the
rate reference of the yaw axis. Torques in N m, clipped
to the mixer's authority. Pure: no clocks, no I/O.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hmmpc_common.configschema import param
from hmmpc_offboard.frames import euler_from_quat, wrap_pi
from hmmpc_offboard.model import NominalModel, zoh
from hmmpc_offboard.types import AttitudeSetpoint, TorqueCommand, VehicleState

__all__ = ["ADRCAttitude", "ADRCConfig"]


@dataclass(frozen=True, kw_only=True)
class ADRCConfig:
    rate_hz: float = param(250.0, lo=20.0, hi=4000.0, unit="Hz")
    # Tuned by a sweep on the paper helix with a 10 % torque pulse (best max error without
    # ringing): omega_c below ~10 rad/s rings against the position loop, above ~18 rad/s the
    # ESO meets the 30 ms rotor lag and the loop goes unstable.
    omega_c_rad_s: tuple[float, ...] = param((15.0, 15.0, 6.0), lo=0.1, hi=200.0, length=3)
    omega_o_factor: float = param(3.0, lo=1.0, hi=20.0, doc="omega_o / omega_c (3-10 typical)")
    torque_margin: float = param(0.9, lo=0.1, hi=1.0)


class ADRCAttitude:
    """Attitude setpoint -> body torques through per-axis linear ADRC."""

    def __init__(self, model: NominalModel, cfg: ADRCConfig | None = None) -> None:
        self.cfg = cfg = cfg or ADRCConfig()
        self.dt = 1.0 / cfg.rate_hz
        self.b0 = 1.0 / np.asarray(model.inertia_kg_m2, float)
        self.wc = np.asarray(cfg.omega_c_rad_s, float)
        wo = self.wc * cfg.omega_o_factor
        self.tau_max = model.torque_max_nm * cfg.torque_margin
        # ESO per axis: z' = A z + B b0 u + L (y - z1), with L = [3wo, 3wo^2, wo^3].
        self._ad = np.zeros((3, 3, 3))
        self._bd = np.zeros((3, 3, 2))
        for i in range(3):
            lgain = np.array([3 * wo[i], 3 * wo[i] ** 2, wo[i] ** 3])
            a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]) - np.outer(
                lgain, [1.0, 0.0, 0.0]
            )
            b = np.column_stack([[0.0, self.b0[i], 0.0], lgain])
            self._ad[i], self._bd[i] = zoh(a, b, self.dt)
        self.reset()

    def reset(self) -> None:
        self._z = np.zeros((3, 3))
        self._u = np.zeros(3)
        self._init = False
        self._yaw_prev = 0.0

    def update(self, state: VehicleState, sp: AttitudeSetpoint, t: float) -> TorqueCommand:
        # The ESO observes the measured attitude (yaw unwrapped), never the error: the
        # setpoint moves in 50 Hz steps and would kick the extended state on every step.
        y = euler_from_quat(state.q_ned_frd)
        y[2] = self._yaw_prev + float(wrap_pi(y[2] - self._yaw_prev))
        self._yaw_prev = y[2]
        r = euler_from_quat(sp.q_ned_frd)
        r[2] = y[2] + float(wrap_pi(r[2] - y[2]))
        if not self._init:
            self._z[:, 0] = y
            self._z[:, 1] = state.omega_frd
            self._init = True
        else:
            for i in range(3):
                self._z[i] = self._ad[i] @ self._z[i] + self._bd[i] @ np.array([self._u[i], y[i]])
        z1, z2, z3 = self._z[:, 0], self._z[:, 1], self._z[:, 2]
        r_dot = np.array([0.0, 0.0, sp.yaw_rate_ff_rad_s])
        u0 = self.wc**2 * (r - z1) + 2.0 * self.wc * (r_dot - z2)
        u = np.clip((u0 - z3) / self.b0, -self.tau_max, self.tau_max)
        self._u = u
        return TorqueCommand(tau_frd=u, thrust_n=sp.thrust_n)
