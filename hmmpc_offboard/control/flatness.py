"""Differential flatness for the position loop: limits from the airframe, the thrust vector
kept inside them, and the attitude and body rates a commanded acceleration and its jerk imply.

What this module owns (issue 22):

* `AirframeLimits` / `airframe_limits`: the tilt limit derived from the vehicle's
  thrust-to-weight ratio and the collective ceiling (``thrust_max_frac`` of max thrust, the
  rest left to the attitude loop's differential thrust): the tilt at which that ceiling
  still holds ``vertical_margin`` x the hover thrust vertically (altitude stays controllable
  at full tilt), capped at ``tilt_cap_rad`` for strong vehicles. A tilt given in the config
  is used instead.
* `limit_force`: a desired thrust force brought inside the limits with the vertical part
  first (altitude before the path: an infeasible reference degrades to the closest flight
  that keeps the vehicle up, never to a fall).
* `attitude_rates`: the flatness map. The body z axis is opposite the thrust force; heading
  from the yaw; body rates from the jerk ``j``: with ``T/m`` the specific thrust and
  ``x_b``, ``y_b`` the body axes in NED, ``p = (j . y_b) / (T/m)``,
  ``q = -(j . x_b) / (T/m)`` (d z_b / dt = R [omega]x e_z = q x_b - p y_b), and
  ``r = yaw rate x (z_b . e_z)``.

Conventions: NED/FRD, SI units, quaternions [w, x, y, z] body -> NED. Pure floats.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.frames import quat_from_rot
from hmmpc_offboard.model import NominalModel

__all__ = ["AirframeLimits", "airframe_limits", "attitude_rates", "limit_force"]


@dataclass(frozen=True)
class AirframeLimits:
    """Collective thrust range (N) and tilt limit (rad) the position loop flies within."""

    thrust_max_frac: float
    tilt_max_rad: float
    notes: tuple[str, ...] = ()


def airframe_limits(
    model: NominalModel,
    *,
    thrust_max_frac: float,
    tilt_max_rad: float | None,
    vertical_margin: float,
    tilt_cap_rad: float,
) -> AirframeLimits:
    """The limits from the vehicle's thrust-to-weight ratio (see the module doc); a tilt
    given (not None) is used as it is. Raises `ConfigError` when the derived tilt would not
    hold ``vertical_margin`` x hover (the vehicle is too weak for the headroom asked)."""
    tw = model.thrust_to_weight
    frac = thrust_max_frac
    notes: list[str] = []
    if tilt_max_rad is None:
        cos_t = vertical_margin / (frac * tw) if tw > 0.0 else math.inf
        if not cos_t < 1.0:
            raise ConfigError(
                f"position.thrust_max_frac {frac:.3f} x thrust-to-weight {tw:.2f} does not "
                f"hold {vertical_margin:g} x hover vertically at any tilt: raise "
                "position.thrust_max_frac, lower position.vertical_margin or set "
                "position.tilt_max_rad"
            )
        tilt = min(math.acos(cos_t), tilt_cap_rad)
        notes.append(
            f"position: thrust ceiling {frac:.3f} of max, tilt limit {math.degrees(tilt):.1f} "
            f"deg from thrust-to-weight {tw:.2f}"
        )
    else:
        tilt = tilt_max_rad
    return AirframeLimits(frac, tilt, tuple(notes))


def limit_force(
    f0: float, f1: float, f2: float, t_min: float, t_max: float, tan_tilt: float
) -> tuple[float, float, float]:
    """The NED force (N; thrust along -z_FRD, so ``f2 < 0`` holds the vehicle up) inside
    ``t_min <= |f| <= t_max`` and the tilt limit, vertical part first: the upward part is
    clipped to ``[0, t_max]``, then the horizontal part scaled to what is left of the thrust
    and the tilt; a force below ``t_min`` is raised vertically."""
    up = min(max(-f2, 0.0), t_max)
    h = math.hypot(f0, f1)
    h_max = min(up * tan_tilt, math.sqrt(max(t_max * t_max - up * up, 0.0)))
    if h > h_max:
        s = h_max / h
        f0, f1 = f0 * s, f1 * s
        h = h_max
    if up * up + h * h < t_min * t_min:
        up = math.sqrt(t_min * t_min - h * h)
    return f0, f1, -up


def attitude_rates(
    f0: float,
    f1: float,
    f2: float,
    yaw: float,
    jerk: tuple[float, float, float],
    yaw_rate: float,
    mass_kg: float,
) -> tuple[np.ndarray, float, tuple[float, float, float]]:
    """Attitude (``q_ned_frd``), collective thrust (N) and body rates (FRD, rad/s) for the
    NED force ``f`` (already inside the limits, `limit_force`), the yaw, the jerk of the
    commanded acceleration (m/s^3, NED) and the yaw rate (the module doc's map)."""
    thrust = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
    if thrust < 1e-6:
        z0, z1, z2 = 0.0, 0.0, 1.0
    else:
        z0, z1, z2 = -f0 / thrust, -f1 / thrust, -f2 / thrust
    y0, y1 = -math.sin(yaw), math.cos(yaw)
    x0, x1, x2 = y1 * z2, -y0 * z2, y0 * z1 - y1 * z0  # y_c x z_b with y_c = (y0, y1, 0)
    nx = math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    if nx < 1e-6:
        x0, x1, x2 = math.cos(yaw), math.sin(yaw), 0.0
    else:
        x0, x1, x2 = x0 / nx, x1 / nx, x2 / nx
    b0, b1, b2 = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0  # y_b = z_b x x_b
    rot = np.array([[x0, b0, z0], [x1, b1, z1], [x2, b2, z2]])
    spec = thrust / mass_kg
    j0, j1, j2 = jerk
    if spec > 1e-3:
        p = (j0 * b0 + j1 * b1 + j2 * b2) / spec
        q = -(j0 * x0 + j1 * x1 + j2 * x2) / spec
    else:
        p = q = 0.0
    return quat_from_rot(rot), thrust, (p, q, yaw_rate * z2)
