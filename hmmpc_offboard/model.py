"""Nominal quadrotor model used for controller design and prediction.

Owns the numbers a controller believes about the vehicle (which may differ from the plant's
truth in robustness studies) and the linear models derived from them.

Conventions: NED/FRD, SI units. Thrust along -z_FRD in newtons; torques in N m about FRD.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sim_bridge.dynamics import Mixer
from sim_bridge.params import VehicleParams

__all__ = ["NominalModel"]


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
