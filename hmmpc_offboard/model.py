"""Nominal quadrotor model used for controller design and prediction.

Owns the numbers a controller believes about the vehicle (which may differ from the plant's
truth in robustness studies) and the linear models derived from them.

Conventions: NED/FRD, SI units. Thrust along -z_FRD in newtons; torques in N m about FRD.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from sim_bridge.dynamics import Mixer
from sim_bridge.params import VehicleParams

__all__ = ["NominalModel", "angle_model", "rate_model", "translational_model", "zoh"]


@dataclass(frozen=True)
class NominalModel:
    """What the controller knows: mass, inertia, actuator authority, rotor lag."""

    mass_kg: float
    gravity_m_s2: float
    inertia_kg_m2: np.ndarray
    max_thrust_n: float
    torque_max_nm: np.ndarray
    motor_tau_s: float

    @classmethod
    def from_params(cls, p: VehicleParams) -> NominalModel:
        mixer = Mixer(p)
        return cls(
            mass_kg=p.mass_kg,
            gravity_m_s2=p.gravity_m_s2,
            inertia_kg_m2=np.asarray(p.inertia_kg_m2, float),
            max_thrust_n=p.max_thrust_n,
            torque_max_nm=mixer.torque_limits_nm(),
            motor_tau_s=p.motor_tau_s,
        )

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2


def zoh(a: np.ndarray, b: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation (one matrix exponential)."""
    n, m = b.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n] = a * dt_s
    blk[:n, n:] = b * dt_s
    e = expm(blk)
    return e[:n, :n], e[:n, n:]


def translational_model() -> tuple[np.ndarray, np.ndarray]:
    """Per-axis-stacked double integrator: x = [pos_ned(3), vel_ned(3)], u = acceleration
    (NED, m/s^2) from thrust and gravity together."""
    a = np.zeros((6, 6))
    a[:3, 3:] = np.eye(3)
    b = np.zeros((6, 3))
    b[3:, :] = np.eye(3)
    return a, b


def angle_model(rate_tau_s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Angle-loop design model, three decoupled axes: x = [theta(3), omega(3)] (small-angle
    attitude error and body rate), u = body-rate setpoint, the rate loop closing as a
    first-order lag ``omega' = (u - omega) / tau_r``; E injects an angular-acceleration
    disturbance (rad/s^2) into the rate channel. Returns (A, B, E)."""
    tau = np.asarray(rate_tau_s, float)
    a = np.zeros((6, 6))
    a[:3, 3:] = np.eye(3)
    a[3:, 3:] = -np.diag(1.0 / tau)
    b = np.zeros((6, 3))
    b[3:, :] = np.diag(1.0 / tau)
    e = np.zeros((6, 3))
    e[3:, :] = np.eye(3)
    return a, b, e


def rate_model(inertia_kg_m2: np.ndarray, motor_tau_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Rate-loop model linearised at hover with omega x J omega fed forward:
    x = [omega_frd(3), tau_act(3)], u = torque command (N m); the achieved torque follows the
    command through the rotors' first-order lag."""
    j = np.asarray(inertia_kg_m2, float)
    a = np.zeros((6, 6))
    a[:3, 3:] = np.diag(1.0 / j)
    a[3:, 3:] = -np.eye(3) / motor_tau_s
    b = np.zeros((6, 3))
    b[3:, :] = np.eye(3) / motor_tau_s
    return a, b
