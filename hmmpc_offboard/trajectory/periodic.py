"""Closed paths flown at a given peak speed: `Figure8` (lemniscate of Gerono) and `Circle`,
each ramping in from hover at its start point.

A path is a shape ``P(phi)`` (NED offsets, m) flown at phase rate ``phi' = w s(t / T_r)``,
where ``s`` is the minimum-jerk blend 0 -> 1 over the ramp ``T_r = ramp_s`` (``s``, ``s'``
and ``s''`` vanish at both ends): the vehicle starts at rest on the path, the phase rate and
its first two derivatives are continuous, so position to jerk are continuous and the jerk
bounded (the snap steps at the ramp's ends). ``w`` is chosen so the peak path speed
``max |P'| w`` is ``peak_speed_m_s``. Flatness by the chain rule: velocity ``P' phi'``,
acceleration ``P'' phi'^2 + P' phi''``, jerk ``P''' phi'^3 + 3 P'' phi' phi'' + P' phi'''``.

``at`` is scalar (`math`, it runs every control tick); ``preview`` is the same arithmetic
on numpy arrays. NED, SI units, t in seconds from the path's start; yaw fixed
(``yaw_rad``) or along the path's tangent (``yaw_from_velocity``; defined at rest too).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from hmmpc_offboard.trajectory.base import (
    check_grid,
    make_preview,
    make_reference,
    ramp_phase,
    ramp_phase_array,
)
from hmmpc_offboard.types import Reference, ReferencePreview

__all__ = ["Circle", "Figure8"]

_MAX_SPEED_M_S = 100.0


# A shape: (phi, sin, cos) -> (P, P', P'', P''') each as (n, e) components (d offset 0).
Shape = Callable[[Any, Any, Any], tuple[tuple[Any, Any], ...]]


class _RampedPath:
    """The shared machinery: the phase, the chain rule, yaw. Subclasses set ``_shape``,
    ``_w`` (rad/s), ``_tr`` (ramp, s), ``_c`` (start-point offset NED) and ``_yaw``."""

    _w: float
    _tr: float
    _c: tuple[float, float, float]
    _yaw: float
    _yaw_tan: bool

    def _shape(self, phi: Any, sin: Any, cos: Any) -> tuple[tuple[Any, Any], ...]:
        raise NotImplementedError

    @property
    def period_s(self) -> float:
        """One lap at full speed."""
        return 2.0 * math.pi / self._w

    def _flat(self, phi: Any, d1: Any, d2: Any, d3: Any, sin: Any, cos: Any, atan2: Any) -> Any:
        (pn, pe), (an, ae), (bn, be), (cn, ce) = self._shape(phi, sin, cos)
        d1s = d1 * d1
        vel = (an * d1, ae * d1)
        acc = (bn * d1s + an * d2, be * d1s + ae * d2)
        j1, j2 = d1s * d1, 3.0 * d1 * d2
        jerk = (cn * j1 + bn * j2 + an * d3, ce * j1 + be * j2 + ae * d3)
        if self._yaw_tan:
            yaw = atan2(ae, an)
            yaw_rate = (an * be - ae * bn) / (an * an + ae * ae) * d1
        else:
            yaw, yaw_rate = self._yaw, 0.0 * d1
        return (pn, pe), vel, acc, jerk, yaw, yaw_rate

    def at(self, t: float) -> Reference:
        phi, d1, d2, d3 = ramp_phase(t, self._w, self._tr)
        (pn, pe), v, a, j, yaw, yaw_rate = self._flat(
            phi, d1, d2, d3, math.sin, math.cos, math.atan2
        )
        cn, ce, cd = self._c
        arr = np.array([pn + cn, pe + ce, cd, v[0], v[1], 0.0, a[0], a[1], 0.0, j[0], j[1], 0.0])
        return make_reference(
            t, arr[0:3], arr[3:6], arr[6:9], float(yaw), float(yaw_rate), arr[9:12], None
        )

    def preview(self, t0: float, dt: float, n: int) -> ReferencePreview:
        check_grid(dt, n)
        t = t0 + dt * np.arange(n)
        phi, d1, d2, d3 = ramp_phase_array(t, self._w, self._tr)
        (pn, pe), v, a, _j, yaw, _ = self._flat(phi, d1, d2, d3, np.sin, np.cos, np.arctan2)
        cn, ce, cd = self._c
        z = np.zeros(n)
        pos = np.column_stack([pn + cn, pe + ce, np.full(n, cd)])
        vel = np.column_stack([v[0], v[1], z])
        acc = np.column_stack([a[0], a[1], z])
        return make_preview(float(t0), float(dt), pos, vel, acc, np.broadcast_to(yaw, (n,)) + z)


def _check(peak_speed_m_s: float, ramp_s: float) -> None:
    if not (0.0 < peak_speed_m_s <= _MAX_SPEED_M_S):
        raise ValueError(f"peak_speed_m_s = {peak_speed_m_s!r}: allowed (0, {_MAX_SPEED_M_S}]")
    if not (0.0 <= ramp_s <= 600.0):
        raise ValueError(f"ramp_s = {ramp_s!r}: allowed [0, 600] s (0: start at full speed)")


@dataclass(frozen=True)
class Figure8(_RampedPath):
    """Lemniscate of Gerono ``n = (size_n/2) sin(phi)``, ``e = (size_e/2) sin(2 phi)`` about
    ``center_ned`` (which is also its start and its crossing point), flown north-first at
    ``peak_speed_m_s`` (reached at the crossing) after a ``ramp_s`` ramp from hover.

    The 4 m x 2 m figure at peak speed v has a peak acceleration of about 0.53 v^2 / m
    (2.1 m/s^2 at 2 m/s, 8.5 at 4 m/s); see `peak_accel_m_s2`."""

    size_n_m: float = 4.0
    size_e_m: float = 2.0
    peak_speed_m_s: float = 2.0
    center_ned: tuple[float, float, float] = (0.0, 0.0, -10.0)
    ramp_s: float = 3.0
    yaw_rad: float = 0.0
    yaw_from_velocity: bool = False

    def __post_init__(self) -> None:
        _check(self.peak_speed_m_s, self.ramp_s)
        if not (0.0 < self.size_n_m <= 1e4 and 0.0 <= self.size_e_m <= 1e4):
            raise ValueError("figure-8 size: size_n_m in (0, 1e4], size_e_m in [0, 1e4]")
        a, b = 0.5 * self.size_n_m, 0.5 * self.size_e_m
        # Peak of |P'| = sqrt(a^2 cos^2 phi + 4 b^2 cos^2 2 phi) over a lap (at phi = 0 for
        # the usual proportions; a fine grid covers the others).
        ph = np.linspace(0.0, 2.0 * math.pi, 20001)
        speed = float(np.max(np.hypot(a * np.cos(ph), 2.0 * b * np.cos(2.0 * ph))))
        for k, v in (
            ("_a", a),
            ("_b", b),
            ("_w", self.peak_speed_m_s / speed),
            ("_tr", float(self.ramp_s)),
            ("_c", tuple(float(x) for x in self.center_ned)),
            ("_yaw", float(self.yaw_rad)),
            ("_yaw_tan", bool(self.yaw_from_velocity)),
        ):
            object.__setattr__(self, k, v)

    def _shape(self, phi: Any, sin: Any, cos: Any) -> tuple[tuple[Any, Any], ...]:
        a, b = self._a, self._b  # type: ignore[attr-defined]
        s1, c1, s2, c2 = sin(phi), cos(phi), sin(2.0 * phi), cos(2.0 * phi)
        return (
            (a * s1, b * s2),
            (a * c1, 2.0 * b * c2),
            (-a * s1, -4.0 * b * s2),
            (-a * c1, -8.0 * b * c2),
        )

    @property
    def peak_accel_m_s2(self) -> float:
        """The steady lap's peak acceleration magnitude (horizontal), m/s^2."""
        ph = np.linspace(0.0, 2.0 * math.pi, 20001)
        a, b, w = self._a, self._b, self._w  # type: ignore[attr-defined]
        return float(np.max(np.hypot(a * np.sin(ph), 4.0 * b * np.sin(2.0 * ph)))) * w * w


@dataclass(frozen=True)
class Circle(_RampedPath):
    """A horizontal circle of ``radius_m`` about ``center_ned``, flown counter-clockwise
    seen from above (north towards east) from its northernmost point (the start), at
    ``peak_speed_m_s`` after a ``ramp_s`` ramp from hover (centripetal acceleration
    v^2 / r)."""

    radius_m: float = 2.0
    peak_speed_m_s: float = 2.0
    center_ned: tuple[float, float, float] = (0.0, 0.0, -10.0)
    ramp_s: float = 3.0
    yaw_rad: float = 0.0
    yaw_from_velocity: bool = False

    def __post_init__(self) -> None:
        _check(self.peak_speed_m_s, self.ramp_s)
        if not (0.0 < self.radius_m <= 1e4):
            raise ValueError(f"radius_m = {self.radius_m!r}: allowed (0, 1e4]")
        for k, v in (
            ("_w", self.peak_speed_m_s / self.radius_m),
            ("_tr", float(self.ramp_s)),
            ("_c", tuple(float(x) for x in self.center_ned)),
            ("_yaw", float(self.yaw_rad)),
            ("_yaw_tan", bool(self.yaw_from_velocity)),
        ):
            object.__setattr__(self, k, v)

    def _shape(self, phi: Any, sin: Any, cos: Any) -> tuple[tuple[Any, Any], ...]:
        r = self.radius_m
        s, c = sin(phi), cos(phi)
        return ((r * c, r * s), (-r * s, r * c), (-r * c, -r * s), (r * s, -r * c))
