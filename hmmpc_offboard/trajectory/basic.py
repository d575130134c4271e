"""References: hover, step, the paper's helix, and time-stamped setpoint files, and the
quintic blends used to join them (the comparison's take-off, the runner's transition).

Each reference is an object with ``at(t) -> Reference`` (`hmmpc_offboard.trajectory.base`);
`Hover` and `Helix` also have a vectorised ``preview``. NED: altitude is -z. Yaw in rad
about z_NED (0 = north, positive towards east). Quintic times are seconds from the blend's
start (or normalised time in [0, 1] for `min_jerk_blend`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from hmmpc_offboard.trajectory.base import check_grid, make_preview, ramp_phase, ramp_phase_array
from hmmpc_offboard.types import Reference, ReferencePreview, slot_constructor

__all__ = [
    "MIN_JERK",
    "Helix",
    "Hover",
    "Step",
    "min_jerk_blend",
    "quintic_coeffs",
    "quintic_eval",
]


def quintic_coeffs(
    p0: float, v0: float, a0: float, p1: float, v1: float, a1: float, T: float
) -> tuple[float, ...]:
    """Coefficients c0..c5 of the quintic matching position, velocity, acceleration at 0, T
    (solved as a 6 x 6 system rather than from a closed form, which is easy to misprint)."""
    rows = []
    for t in (0.0, T):
        rows.append([t**k for k in range(6)])
        rows.append([k * t ** (k - 1) if k >= 1 else 0.0 for k in range(6)])
        rows.append([k * (k - 1) * t ** (k - 2) if k >= 2 else 0.0 for k in range(6)])
    c = np.linalg.solve(np.array(rows), np.array([p0, v0, a0, p1, v1, a1]))
    return tuple(float(x) for x in c)


def quintic_eval(c: Sequence[float], t: float) -> tuple[float, float, float]:
    """Position, velocity and acceleration of the quintic ``c`` (c0..c5) at ``t`` (Horner)."""
    c0, c1, c2, c3, c4, c5 = c
    p = c0 + t * (c1 + t * (c2 + t * (c3 + t * (c4 + t * c5))))
    v = c1 + t * (2 * c2 + t * (3 * c3 + t * (4 * c4 + t * 5 * c5)))
    a = 2 * c2 + t * (6 * c3 + t * (12 * c4 + t * 20 * c5))
    return p, v, a


# The rest-to-rest 0 -> 1 quintic over unit time, 10 s^3 - 15 s^4 + 6 s^5. Written out
# rather than solved: `quintic_coeffs` returns it only to within rounding (9.99...98), and
# with the exact integers the blend is exactly 0 and 1, at rest, at its ends.
MIN_JERK: tuple[float, ...] = (0.0, 0.0, 0.0, 10.0, -15.0, 6.0)


# `Reference(t, pos, vel, acc, yaw, yaw_rate, jerk, preview)` without the frozen
# dataclass's per-field ``object.__setattr__``: `Helix.at` runs every control tick.
_make_reference = slot_constructor(Reference)
_ZERO3 = np.zeros(3)
_ZERO3.flags.writeable = False  # shared by every reference that has no jerk


def min_jerk_blend(s: float) -> tuple[float, float, float]:
    """The minimum-jerk blend f(s) and its first two derivatives in ``s``, normalised time
    clamped to [0, 1] (held at rest outside). Divide by T and T^2 for a blend lasting T s."""
    return quintic_eval(MIN_JERK, min(max(s, 0.0), 1.0))


@dataclass(frozen=True)
class Hover:
    pos_ned: tuple[float, float, float] = (0.0, 0.0, -5.0)
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        # Read-only arrays built once: `at` runs every control tick and consumers never
        # write into a reference.
        arrs = [np.array(self.pos_ned, float), np.zeros(3), np.zeros(3)]
        for a in arrs:
            a.flags.writeable = False
        object.__setattr__(self, "_arrays", tuple(arrs))

    def at(self, t: float) -> Reference:
        p, v, a = self._arrays  # type: ignore[attr-defined]
        return _make_reference(t, p, v, a, self.yaw_rad, 0.0, _ZERO3, None)

    def preview(self, t0: float, dt: float, n: int) -> ReferencePreview:
        check_grid(dt, n)
        p = np.broadcast_to(self._arrays[0], (n, 3))  # type: ignore[attr-defined]
        z = np.broadcast_to(_ZERO3, (n, 3))
        return make_preview(float(t0), float(dt), p, z, z, np.full(n, self.yaw_rad))


@dataclass(frozen=True)
class Step:
    """Hover at ``start`` then jump to ``end`` at ``t_step_s`` (no feed-forward); the yaw
    jumps from ``yaw_rad`` to ``yaw_end_rad`` with it (None: it stays), so ``start == end``
    is a pure yaw step."""

    start_ned: tuple[float, float, float] = (0.0, 0.0, -5.0)
    end_ned: tuple[float, float, float] = (1.0, 0.0, -5.0)
    t_step_s: float = 1.0
    yaw_rad: float = 0.0
    yaw_end_rad: float | None = None

    def at(self, t: float) -> Reference:
        after = t >= self.t_step_s
        p = self.end_ned if after else self.start_ned
        yaw = self.yaw_end_rad if after and self.yaw_end_rad is not None else self.yaw_rad
        return Reference(t_s=t, pos_ned=np.array(p, float), yaw_rad=yaw)


@dataclass(frozen=True)
class Helix:
    """The paper's helix (docs/paper-notes.md#benchmark-scenario): radius 2 m at 0.025 Hz,
    climbing linearly from ``alt_start_m`` to ``alt_end_m`` over ``duration_s``; yaw =
    horizontal velocity heading (so it turns at the angular rate of the circle). Outside
    ``[0, duration_s]`` it is a hover at its end point, facing the heading it had there: its
    derivatives are zero, as its clamped position's are (a preview past the end sees a stop,
    not a circle that never moves).

    ``ramp_s`` > 0: the same path entered from rest and left to rest. Its time runs through
    the quintic ramp of `Figure8` (zero speed, acceleration and jerk at the ends) over the
    first and last ``ramp_s``; the path takes ``duration_s + ramp_s`` (`total_s`). Without it
    the reference starts and stops with a velocity step (0.39 m/s and a 0.16 rad/s yaw rate
    for the paper's), which a vehicle answers with a kick."""

    radius_m: float = 2.0
    freq_hz: float = 0.025
    alt_start_m: float = 5.0
    alt_end_m: float = 25.0
    duration_s: float = 100.0
    yaw_from_velocity: bool = True
    ramp_s: float = 0.0

    @property
    def total_s(self) -> float:
        """How long the path takes (its duration plus one ramp: each ramp loses half)."""
        return self.duration_s + self.ramp_s

    def __post_init__(self) -> None:
        if not 0.0 <= self.ramp_s <= self.duration_s:
            raise ValueError(
                f"ramp_s = {self.ramp_s:g}: allowed [0, duration_s = {self.duration_s:g}] s"
            )
        # The per-tick constants of `at`, each formed as `at` would form it inline (same
        # operations in the same order, so the same floats): `at` runs every control tick.
        w = 2 * math.pi * self.freq_hz
        r = self.radius_m
        rw = -r * w
        consts = (w, r, (self.alt_end_m - self.alt_start_m) / self.duration_s, rw, r * w, rw * w)
        object.__setattr__(self, "_consts", consts)

    def _warp(self, t: float) -> tuple[float, float, float, float]:
        """The path's own time at ``t`` and its first three derivatives (`ramp_s`)."""
        tr, end = self.ramp_s, self.total_s
        if t <= 0.5 * end:
            return ramp_phase(t, 1.0, tr)
        tau, d1, d2, d3 = ramp_phase(end - t, 1.0, tr)
        return self.duration_s - tau, d1, -d2, d3

    def _at_ramped(self, t: float) -> Reference:
        w, r, climb, m_rw, rw, m_rww = self._consts  # type: ignore[attr-defined]
        tau, d1, d2, d3 = self._warp(min(max(t, 0.0), self.total_s))
        c, s = math.cos(w * tau), math.sin(w * tau)
        # The unramped path's derivatives in its own time, then the chain rule.
        v = (m_rw * s, rw * c, -climb)
        a = (m_rww * c, m_rww * s, 0.0)
        j = (-m_rww * w * s, m_rww * w * c, 0.0)
        pos = np.array([r * c, r * s, -(self.alt_start_m + climb * tau)])
        vel = np.array([v[i] * d1 for i in range(3)])
        acc = np.array([a[i] * d1 * d1 + v[i] * d2 for i in range(3)])
        jerk = np.array([j[i] * d1**3 + 3.0 * a[i] * d1 * d2 + v[i] * d3 for i in range(3)])
        heading = math.atan2(v[1], v[0]) if self.yaw_from_velocity else 0.0
        yaw_rate = w * d1 if self.yaw_from_velocity else 0.0
        return _make_reference(t, pos, vel, acc, heading, yaw_rate, jerk, None)

    def _preview_ramped(self, t0: float, dt: float, n: int) -> ReferencePreview:
        """`_at_ramped` on the grid, vectorised (the position MPC asks every tick)."""
        w, r, climb, m_rw, rw, m_rww = self._consts  # type: ignore[attr-defined]
        end = self.total_s
        t = np.clip(t0 + dt * np.arange(n), 0.0, end)
        first = t <= 0.5 * end
        tau_in, d1_in, d2_in, _ = ramp_phase_array(t, 1.0, self.ramp_s)
        tau_out, d1_out, d2_out, _ = ramp_phase_array(end - t, 1.0, self.ramp_s)
        tau = np.where(first, tau_in, self.duration_s - tau_out)
        d1 = np.where(first, d1_in, d1_out)
        d2 = np.where(first, d2_in, -d2_out)
        c, s = np.cos(w * tau), np.sin(w * tau)
        v = np.column_stack([m_rw * s, rw * c, np.full(n, -climb)])
        a = np.column_stack([m_rww * c, m_rww * s, np.zeros(n)])
        pos = np.column_stack([r * c, r * s, -(self.alt_start_m + climb * tau)])
        acc = a * (d1 * d1)[:, None] + v * d2[:, None]
        yaw = np.arctan2(v[:, 1], v[:, 0]) if self.yaw_from_velocity else np.zeros(n)
        return make_preview(float(t0), float(dt), pos, v * d1[:, None], acc, yaw)

    def at(self, t: float) -> Reference:
        if self.ramp_s > 0.0:
            return self._at_ramped(t)
        w, r, climb, m_rw, rw, m_rww = self._consts  # type: ignore[attr-defined]
        dur = self.duration_s
        tc = min(max(t, 0.0), dur)
        wt = w * tc
        c, s = math.cos(wt), math.sin(wt)
        vn, ve = m_rw * s, rw * c
        heading = math.atan2(ve, vn) if self.yaw_from_velocity else 0.0
        if not 0.0 <= t <= dur:
            pos = np.array([r * c, r * s, -(self.alt_start_m + climb * tc)])
            return _make_reference(t, pos, np.zeros(3), np.zeros(3), heading, 0.0, _ZERO3, None)
        # Floats first, then one 9-array whose thirds are the three vectors (one array
        # build instead of three; each tick's arrays are fresh, never reused).
        pva = np.array(
            [
                r * c,
                r * s,
                -(self.alt_start_m + climb * tc),
                vn,
                ve,
                -climb,
                m_rww * c,
                m_rww * s,
                0,
            ]
        )
        pos, vel, acc = pva[0:3], pva[3:6], pva[6:9]
        jerk = np.array([-m_rww * w * s, m_rww * w * c, 0.0])
        return _make_reference(t, pos, vel, acc, heading, w if self.yaw_from_velocity else 0.0,
                               jerk, None)  # fmt: skip

    def preview(self, t0: float, dt: float, n: int) -> ReferencePreview:
        """`at` on the grid, vectorised (the same formulas; numpy's sin / cos may differ
        from `math`'s in the last bit)."""
        check_grid(dt, n)
        if self.ramp_s > 0.0:
            return self._preview_ramped(t0, dt, n)
        w, r, climb, m_rw, rw, m_rww = self._consts  # type: ignore[attr-defined]
        dur = self.duration_s
        t = t0 + dt * np.arange(n)
        inside = (t >= 0.0) & (t <= dur)
        tc = np.clip(t, 0.0, dur)
        c, s = np.cos(w * tc), np.sin(w * tc)
        pos = np.column_stack([r * c, r * s, -(self.alt_start_m + climb * tc)])
        vn, ve = m_rw * s, rw * c
        yaw = np.arctan2(ve, vn) if self.yaw_from_velocity else np.zeros(n)
        vel = np.column_stack([vn, ve, np.full(n, -climb)]) * inside[:, None]
        acc = np.column_stack([m_rww * c, m_rww * s, np.zeros(n)]) * inside[:, None]
        return make_preview(float(t0), float(dt), pos, vel, acc, yaw)
