"""Value types that cross module boundaries: states, references, setpoints, solver info.

Conventions (whole package): world frame NED, body frame FRD, quaternions ``[w, x, y, z]``
rotating body -> world (``q_ned_frd``), SI units, times in seconds of the clock that produced
the sample (simulation time or autopilot time, never wall time inside control code).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "AttitudeSetpoint",
    "RateSetpoint",
    "Reference",
    "SolveInfo",
    "TorqueCommand",
    "VehicleState",
]


def _vec(n: int) -> np.ndarray:
    return np.zeros(n)


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Estimated (or true) rigid-body state."""

    t_s: float
    pos_ned: np.ndarray = field(default_factory=lambda: _vec(3))
    vel_ned: np.ndarray = field(default_factory=lambda: _vec(3))
    q_ned_frd: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    omega_frd: np.ndarray = field(default_factory=lambda: _vec(3))


@dataclass(frozen=True, slots=True)
class Reference:
    """Trajectory reference at one instant (flat outputs and their derivatives)."""

    t_s: float
    pos_ned: np.ndarray = field(default_factory=lambda: _vec(3))
    vel_ned: np.ndarray = field(default_factory=lambda: _vec(3))
    acc_ned: np.ndarray = field(default_factory=lambda: _vec(3))
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0


@dataclass(frozen=True, slots=True)
class AttitudeSetpoint:
    """Attitude + collective thrust (thrust along -z_FRD, newtons, >= 0)."""

    q_ned_frd: np.ndarray
    thrust_n: float
    yaw_rate_ff_rad_s: float = 0.0


@dataclass(frozen=True, slots=True)
class RateSetpoint:
    """Body-rate setpoint + collective thrust in newtons."""

    omega_frd: np.ndarray
    thrust_n: float


@dataclass(frozen=True, slots=True)
class TorqueCommand:
    """Body torques (N m, FRD) + collective thrust (N): what the mixer allocates."""

    tau_frd: np.ndarray
    thrust_n: float


@dataclass(frozen=True, slots=True)
class SolveInfo:
    """What one optimiser call did. Reported every step, never raised in a flight loop.

    ``status`` is a short string ("solved", "solved_inaccurate", "max_iter_reached",
    "time_limit_reached", "infeasible", "non_finite", "fallback", "not_run", ...);
    ``ok`` says whether the returned input came from the optimiser (False: a fallback law
    produced it).
    """

    status: str = "not_run"
    ok: bool = True
    iterations: int = 0
    solve_time_s: float = 0.0
    fallback: bool = False
