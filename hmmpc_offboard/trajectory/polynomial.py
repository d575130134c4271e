"""Smooth paths through waypoints: `PolynomialTrajectory` (minimum snap or minimum jerk) with
a time allocation that respects the vehicle's thrust and tilt (`FlightLimits`).

Per axis, one polynomial per segment (degree 7 for snap, 5 for jerk) in normalised time
``tau = t / T_i``; the trajectory passes every waypoint, starts and ends at rest (velocity,
acceleration and, for snap, jerk zero) and minimises the integral of the squared snap
(jerk). The minimiser with free interior derivatives is the one whose derivatives up to
order 6 (4) are continuous at every interior waypoint, so the coefficients are one square
linear solve, no QP.

Time allocation: segment times proportional to the square root of their lengths, then the
whole schedule scaled (accelerations scale as 1 / k^2) to the shortest that keeps every
sampled point within `FlightLimits`: the thrust ``m |a - g|`` at most ``max_thrust_to_weight
x m g``, the tilt of ``g - a`` from vertical at most ``tilt_max_rad``. A requested duration
(or segment times) shorter than that is refused with a `ConfigError` that names the
shortest feasible one. NED, SI units, t in seconds from the start; yaw fixed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from math import factorial

import numpy as np

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.trajectory.base import check_grid, make_preview
from hmmpc_offboard.types import Reference, ReferencePreview

__all__ = ["FlightLimits", "PolynomialTrajectory"]

G_M_S2 = 9.80665
_ORDERS = {"snap": 4, "jerk": 3}  # the minimised derivative


@dataclass(frozen=True)
class FlightLimits:
    """What the reference may ask of the airframe: ``max_thrust_to_weight`` (usable thrust
    over weight, > 1: leave attitude-control headroom, e.g. 0.8 x the vehicle's T/W) and
    ``tilt_max_rad`` (of the thrust from vertical)."""

    max_thrust_to_weight: float = 1.5
    tilt_max_rad: float = math.radians(35.0)
    gravity_m_s2: float = G_M_S2

    def __post_init__(self) -> None:
        if not (1.0 < self.max_thrust_to_weight <= 20.0):
            raise ConfigError(
                f"max_thrust_to_weight = {self.max_thrust_to_weight!r}: allowed (1, 20]"
            )
        if not (0.0 < self.tilt_max_rad < 0.5 * math.pi):
            raise ConfigError(f"tilt_max_rad = {self.tilt_max_rad!r}: allowed (0, pi/2)")

    @classmethod
    def from_vehicle(
        cls, params: object, *, thrust_frac: float = 0.8, tilt_max_rad: float = math.radians(35)
    ) -> FlightLimits:
        """From a `VehicleParams` (``max_thrust_n``, ``weight_n``): ``thrust_frac`` of its
        thrust is usable (the rest is attitude-control headroom)."""
        tw = thrust_frac * params.max_thrust_n / params.weight_n  # type: ignore[attr-defined]
        return cls(tw, tilt_max_rad, params.gravity_m_s2)  # type: ignore[attr-defined]

    def feasible(self, acc_ned: np.ndarray) -> np.ndarray:
        """Per row of ``acc_ned`` (n, 3): whether that acceleration is within the limits."""
        g = self.gravity_m_s2
        fz = g - acc_ned[:, 2]  # specific thrust needed, up component (NED: a_z down)
        fh = np.hypot(acc_ned[:, 0], acc_ned[:, 1])
        ok_thrust = np.hypot(fh, fz) <= self.max_thrust_to_weight * g
        return ok_thrust & (fz > 0.0) & (fh <= math.tan(self.tilt_max_rad) * fz)


def _basis(deg: int, k: int, tau: float) -> np.ndarray:
    """Row of d^k/dtau^k [1, tau, ..., tau^deg] at ``tau``."""
    row = np.zeros(deg + 1)
    for i in range(k, deg + 1):
        row[i] = factorial(i) / factorial(i - k) * tau ** (i - k)
    return row


def _solve_axis(w: np.ndarray, T: np.ndarray, r: int) -> np.ndarray:
    """Coefficients (M, 2r) in normalised time for waypoints ``w`` (M + 1,) and segment
    times ``T`` (M,), minimising the r-th derivative (module docstring)."""
    m, nc = len(T), 2 * r
    deg = nc - 1
    A, b = np.zeros((m * nc, m * nc)), np.zeros(m * nc)
    row = 0

    def put(seg: int, vec: np.ndarray, rhs: float, scale: float = 1.0) -> None:
        nonlocal row
        A[row, seg * nc : (seg + 1) * nc] += scale * vec
        b[row] = rhs

    for i in range(m):  # positions at both ends of every segment
        put(i, _basis(deg, 0, 0.0), w[i])
        row += 1
        put(i, _basis(deg, 0, 1.0), w[i + 1])
        row += 1
    for k in range(1, r):  # at rest at the start and the end
        put(0, _basis(deg, k, 0.0) / T[0] ** k, 0.0)
        row += 1
        put(m - 1, _basis(deg, k, 1.0) / T[-1] ** k, 0.0)
        row += 1
    for i in range(m - 1):  # derivatives 1..2r-2 continuous at interior waypoints
        for k in range(1, nc - 1):
            A[row, i * nc : (i + 1) * nc] = _basis(deg, k, 1.0) / T[i] ** k
            A[row, (i + 1) * nc : (i + 2) * nc] = -_basis(deg, k, 0.0) / T[i + 1] ** k
            row += 1
    assert row == m * nc
    return np.linalg.solve(A, b).reshape(m, nc)


class PolynomialTrajectory:
    """A minimum-snap (``order="snap"``) or minimum-jerk polynomial through ``waypoints_ned``
    (N x 3, N >= 2), starting and ending at rest; build it with `through`."""

    def __init__(
        self,
        waypoints_ned: np.ndarray,
        segment_times_s: Sequence[float],
        order: str = "snap",
        yaw_rad: float = 0.0,
    ) -> None:
        if order not in _ORDERS:
            raise ConfigError(f"order = {order!r}: allowed {', '.join(_ORDERS)}")
        w = np.asarray(waypoints_ned, float).reshape(-1, 3)
        T = np.asarray(segment_times_s, float)
        if len(w) < 2 or len(T) != len(w) - 1:
            raise ConfigError("polynomial: at least 2 waypoints and one time per segment")
        if not (np.all(np.isfinite(w)) and np.all(np.isfinite(T)) and np.all(T > 0)):
            raise ConfigError("polynomial: waypoints finite, segment times positive")
        self.waypoints_ned, self.segment_times_s, self.order = w, T, order
        self.yaw_rad = float(yaw_rad)
        r = _ORDERS[order]
        self._coef = np.stack([_solve_axis(w[:, ax], T, r) for ax in range(3)])  # (3, M, 2r)
        self._t_knots = np.concatenate([[0.0], np.cumsum(T)])

    @property
    def duration_s(self) -> float:
        return float(self._t_knots[-1])

    @classmethod
    def through(
        cls,
        waypoints_ned: Sequence[Sequence[float]] | np.ndarray,
        limits: FlightLimits,
        *,
        order: str = "snap",
        duration_s: float | None = None,
        segment_times_s: Sequence[float] | None = None,
        yaw_rad: float = 0.0,
    ) -> PolynomialTrajectory:
        """The trajectory through the waypoints: with neither ``duration_s`` nor
        ``segment_times_s``, the fastest the limits allow; otherwise the requested timing,
        checked (`ConfigError` naming the shortest feasible duration if it is too fast)."""
        w = np.asarray(waypoints_ned, float).reshape(-1, 3)
        if segment_times_s is not None:
            T = np.asarray(segment_times_s, float)
        else:
            d = np.linalg.norm(np.diff(w, axis=0), axis=1)
            if np.any(d <= 0):
                raise ConfigError("polynomial: consecutive waypoints must differ")
            T = np.sqrt(d)
            if duration_s is not None:
                T = T * (duration_s / T.sum())
        base = cls(w, T, order, yaw_rad)
        k = base._min_scale(limits)  # >= this factor on every time is feasible
        if segment_times_s is None and duration_s is None:
            return cls(w, T * k * 1.001, order, yaw_rad) if k > 0 else base
        if k > 1.0:
            raise ConfigError(
                f"polynomial: the requested {base.duration_s:.2f} s is infeasible for "
                f"T/W {limits.max_thrust_to_weight:g} and tilt "
                f"{math.degrees(limits.tilt_max_rad):.0f} deg: the shortest feasible with "
                f"these proportions is {k * base.duration_s:.2f} s"
            )
        return base

    def _min_scale(self, limits: FlightLimits) -> float:
        """The least factor k on every segment time for which the sampled accelerations
        (which scale as 1 / k^2) are within ``limits`` (bisection; 0 for a path at rest)."""
        t = np.linspace(0.0, self.duration_s, 2001)
        acc = self._eval(t, 2)
        if not np.any(np.abs(acc) > 1e-12):
            return 0.0
        lo, hi = 1e-3, 1.0
        while not np.all(limits.feasible(acc / hi**2)):
            lo, hi = hi, hi * 2.0
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if np.all(limits.feasible(acc / mid**2)) else (mid, hi)
        return hi

    def _eval(self, t: np.ndarray, k: int) -> np.ndarray:
        """The k-th time derivative at times ``t`` (n,): (n, 3); held at the ends."""
        T = self.segment_times_s
        tc = np.clip(t, 0.0, self.duration_s)
        seg = np.clip(np.searchsorted(self._t_knots, tc, side="right") - 1, 0, len(T) - 1)
        tau = (tc - self._t_knots[seg]) / T[seg]
        nc = self._coef.shape[2]
        out = np.zeros((len(t), 3))
        for i in range(k, nc):
            c = factorial(i) / factorial(i - k)
            out += (c * tau ** (i - k) / T[seg] ** k)[:, None] * self._coef[:, seg, i].T
        if k > 0:
            out[(t < 0.0) | (t > self.duration_s)] = 0.0
        return out

    def at(self, t: float) -> Reference:
        tt = np.array([t])
        return Reference(
            t_s=t,
            pos_ned=self._eval(tt, 0)[0],
            vel_ned=self._eval(tt, 1)[0],
            acc_ned=self._eval(tt, 2)[0],
            yaw_rad=self.yaw_rad,
            jerk_ned=self._eval(tt, 3)[0],
        )

    def preview(self, t0: float, dt: float, n: int) -> ReferencePreview:
        check_grid(dt, n)
        t = t0 + dt * np.arange(n)
        p, v, a = (self._eval(t, k) for k in range(3))
        return make_preview(float(t0), float(dt), p, v, a, np.full(n, self.yaw_rad))

    def peak_accel_m_s2(self) -> float:
        """The largest sampled acceleration magnitude, m/s^2."""
        t = np.linspace(0.0, self.duration_s, 2001)
        return float(np.max(np.linalg.norm(self._eval(t, 2), axis=1)))
