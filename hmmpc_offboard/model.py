"""Nominal quadrotor model used for controller design and prediction.

Owns the numbers a controller believes about the vehicle (which may differ from the plant's
truth in robustness studies) and the linear models derived from them.

Conventions: NED/FRD, SI units. Thrust along -z_FRD in newtons; torques in N m about FRD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm

from hmmpc_common.mixer import MixerGeometry
from hmmpc_common.vehicle import VehicleParams
from hmmpc_offboard.errors import ConfigError

__all__ = [
    "NominalModel",
    "ThrustBounds",
    "rate_model",
    "thrust_bounds",
    "translational_model",
    "zoh",
]


@dataclass(frozen=True)
class NominalModel:
    """What the controller knows: mass, inertia, actuator authority, rotor lag and the
    body-frame translational drag (linear N s/m, quadratic N s^2/m^2; zero: not modelled)."""

    mass_kg: float
    gravity_m_s2: float
    inertia_kg_m2: np.ndarray
    max_thrust_n: float
    torque_max_nm: np.ndarray
    motor_tau_s: float
    drag_linear_n_s_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    drag_quadratic_n_s2_m2: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @classmethod
    def from_params(cls, p: VehicleParams) -> NominalModel:
        mixer = MixerGeometry(p)
        return cls(
            mass_kg=p.mass_kg,
            gravity_m_s2=p.gravity_m_s2,
            inertia_kg_m2=np.asarray(p.inertia_kg_m2, float),
            max_thrust_n=p.max_thrust_n,
            torque_max_nm=mixer.torque_limits_nm(),
            motor_tau_s=p.motor_tau_s,
            drag_linear_n_s_m=tuple(float(x) for x in p.drag_linear_n_s_m),
            drag_quadratic_n_s2_m2=tuple(float(x) for x in p.drag_quadratic_n_s2_m2),
        )

    @property
    def hover_thrust_n(self) -> float:
        return self.mass_kg * self.gravity_m_s2

    @property
    def thrust_to_weight(self) -> float:
        return self.max_thrust_n / self.hover_thrust_n


# A collective-thrust floor above this share of hover would leave less than half a g of
# downward authority (at 1.0 the vehicle cannot descend at all: it climbs away); a ceiling
# below this multiple of hover leaves too little to climb and tilt.
THRUST_FLOOR_MAX_HOVER = 0.5
THRUST_CEILING_MIN_HOVER = 1.15


@dataclass(frozen=True)
class ThrustBounds:
    """Collective-thrust bounds (N) of a controller, checked against hover at design time.

    ``notes`` says what was adapted and why (the runner and ``hmmpc design`` print them)."""

    min_n: float
    max_n: float
    notes: tuple[str, ...] = ()


def thrust_bounds(
    model: NominalModel, min_frac: float, max_frac: float | None, *, keys: tuple[str, str]
) -> ThrustBounds:
    """Bounds from fractions of max thrust, made safe for any thrust-to-weight ratio.

    A floor set as a fraction of max thrust sits above hover on a light, strong vehicle
    (0.1 of max on a thrust-to-weight 10 quad is hover itself: it can never descend and
    climbs away). So the floor is capped at `THRUST_FLOOR_MAX_HOVER` x hover, with a note.
    A ceiling too low to hover with margin cannot be adapted: `ConfigError` naming the key,
    the vehicle's numbers and the smallest allowed value. ``keys`` name the two fractions
    in the user's config (for the messages); ``max_frac`` None means max thrust itself.
    """
    hover = model.hover_thrust_n
    tw = model.thrust_to_weight
    if not (tw > 1.0 and math.isfinite(tw)):
        raise ConfigError(
            f"vehicle max thrust {model.max_thrust_n:g} N vs weight {hover:g} N "
            f"(thrust-to-weight {tw:.2f}): it cannot hover; check rotor_speed_max_rad_s and "
            "thrust_coeff_n_s2"
        )
    notes: list[str] = []
    t_max = model.max_thrust_n * (1.0 if max_frac is None else max_frac)
    if t_max < THRUST_CEILING_MIN_HOVER * hover:
        need = THRUST_CEILING_MIN_HOVER / tw
        raise ConfigError(
            f"{keys[1]} = {max_frac!r} caps thrust at {t_max:.3g} N, below "
            f"{THRUST_CEILING_MIN_HOVER:g} x the hover thrust {hover:.3g} N on this vehicle "
            f"(thrust-to-weight {tw:.2f}): allowed [{need:.3f}, 1.0]"
            + ("" if need <= 1.0 else " -- none: the vehicle is too weak to fly with margin")
        )
    t_min = model.max_thrust_n * min_frac
    if t_min > THRUST_FLOOR_MAX_HOVER * hover:
        cap = THRUST_FLOOR_MAX_HOVER * hover
        notes.append(
            f"{keys[0]} = {min_frac:g} is {t_min:.3g} N, above {THRUST_FLOOR_MAX_HOVER:g} x "
            f"the hover thrust {hover:.3g} N on this vehicle (thrust-to-weight {tw:.2f}): "
            f"floor lowered to {cap:.3g} N ({cap / model.max_thrust_n:.3f} of max) so it "
            "can descend"
        )
        t_min = cap
    return ThrustBounds(t_min, t_max, tuple(notes))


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
