"""References: hover, step, the paper's helix, and waypoint/trajectory files, and the quintic
blends used to join them (the comparison's take-off, the runner's transition).

Each reference is an object with ``at(t) -> Reference``. NED: altitude is -z. Yaw in rad
about z_NED (0 = north, positive towards east). Quintic times are seconds from the blend's
start (or normalised time in [0, 1] for `min_jerk_blend`).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.types import Reference, slot_constructor

__all__ = [
    "MIN_JERK",
    "Helix",
    "Hover",
    "Step",
    "WaypointTrajectory",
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


@dataclass(frozen=True)
class Step:
    """Hover at ``start`` then jump to ``end`` at ``t_step_s`` (no feed-forward)."""

    start_ned: tuple[float, float, float] = (0.0, 0.0, -5.0)
    end_ned: tuple[float, float, float] = (1.0, 0.0, -5.0)
    t_step_s: float = 1.0
    yaw_rad: float = 0.0

    def at(self, t: float) -> Reference:
        p = self.end_ned if t >= self.t_step_s else self.start_ned
        return Reference(t_s=t, pos_ned=np.array(p, float), yaw_rad=self.yaw_rad)


@dataclass(frozen=True)
class Helix:
    """The paper's helix (docs/paper-notes.md#benchmark-scenario): radius 2 m at 0.025 Hz,
    climbing linearly from ``alt_start_m`` to ``alt_end_m`` over ``duration_s``; yaw =
    horizontal velocity heading (so it turns at the angular rate of the circle)."""

    radius_m: float = 2.0
    freq_hz: float = 0.025
    alt_start_m: float = 5.0
    alt_end_m: float = 25.0
    duration_s: float = 100.0
    yaw_from_velocity: bool = True

    def __post_init__(self) -> None:
        # The per-tick constants of `at`, each formed as `at` would form it inline (same
        # operations in the same order, so the same floats): `at` runs every control tick.
        w = 2 * math.pi * self.freq_hz
        r = self.radius_m
        rw = -r * w
        consts = (w, r, (self.alt_end_m - self.alt_start_m) / self.duration_s, rw, r * w, rw * w)
        object.__setattr__(self, "_consts", consts)

    def at(self, t: float) -> Reference:
        w, r, climb, m_rw, rw, m_rww = self._consts  # type: ignore[attr-defined]
        dur = self.duration_s
        tc = min(max(t, 0.0), dur)
        wt = w * tc
        c, s = math.cos(wt), math.sin(wt)
        vz = -climb if 0.0 <= t <= dur else 0.0
        # Floats first, then one 9-array whose thirds are the three vectors (one array
        # build instead of three; each tick's arrays are fresh, never reused).
        vn, ve = m_rw * s, rw * c
        pva = np.array(
            [r * c, r * s, -(self.alt_start_m + climb * tc), vn, ve, vz, m_rww * c, m_rww * s, 0.0]
        )
        pos, vel, acc = pva[0:3], pva[3:6], pva[6:9]
        jerk = np.array([-m_rww * w * s, m_rww * w * c, 0.0]) if 0.0 <= t <= dur else _ZERO3
        if self.yaw_from_velocity:
            return _make_reference(t, pos, vel, acc, math.atan2(ve, vn), w, jerk, None)
        return _make_reference(t, pos, vel, acc, 0.0, 0.0, jerk, None)


def _waypoint_row(row: dict, cols: tuple[str, ...], where: str, max_t_s: float) -> list[float]:
    out = []
    for c in cols:
        cell = row.get(c)
        try:
            v = float(cell)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: {c} = {cell!r}: expected a number") from None
        if not math.isfinite(v):
            raise ConfigError(f"{where}: {c} = {cell!r}: must be finite")
        lo, hi = (0.0, max_t_s) if c == "t_s" else (-1e4, 1e4)
        if not lo <= v <= hi:
            raise ConfigError(f"{where}: {c} = {v!r}: out of range, allowed [{lo:g}, {hi:g}]")
        out.append(v)
    if len(out) == 4:
        out.append(0.0)
    return out


class WaypointTrajectory:
    """Piecewise-linear trajectory from a CSV with columns ``t_s,n_m,e_m,d_m[,yaw_rad]``.

    Velocity is the segment slope; before the first / after the last row the end points hold.
    """

    def __init__(self, t_s: np.ndarray, pos_ned: np.ndarray, yaw_rad: np.ndarray) -> None:
        if len(t_s) < 1 or np.any(np.diff(t_s) <= 0):
            raise ConfigError("waypoints: t_s must be strictly increasing with at least one row")
        if not (np.all(np.isfinite(pos_ned)) and np.all(np.isfinite(yaw_rad))):
            raise ConfigError("waypoints: non-finite position or yaw")
        self.t_s, self.pos_ned, self.yaw_rad = t_s, pos_ned, yaw_rad

    @classmethod
    def from_csv(
        cls, path: str | Path, *, max_t_s: float = 3600.0, max_rows: int = 1_000_000
    ) -> WaypointTrajectory:
        """Read and validate a waypoint CSV: every cell a finite number, ``t_s`` in
        [0, ``max_t_s``] and strictly increasing, positions within 10 km. Any problem is a
        `ConfigError` naming the file and line."""
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"{p}: waypoint file not found (or not a regular file)")
        rows = []
        try:
            with p.open(newline="") as fh:
                reader = csv.DictReader(fh)
                need = ("t_s", "n_m", "e_m", "d_m")
                if reader.fieldnames is None or not set(need) <= set(reader.fieldnames):
                    raise ConfigError(
                        f"{p}: header must contain {', '.join(need)} (optional yaw_rad)"
                    )
                cols = (*need, "yaw_rad") if "yaw_rad" in reader.fieldnames else need
                for i, row in enumerate(reader, start=2):
                    if len(rows) >= max_rows:
                        raise ConfigError(f"{p}: more than {max_rows} rows")
                    rows.append(_waypoint_row(row, cols, f"{p}:{i}", max_t_s))
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{p}: not a text CSV file ({exc.reason})") from None
        if not rows:
            raise ConfigError(f"{p}: no waypoint rows")
        a = np.array(rows, float).reshape(-1, 5)
        return cls(a[:, 0], a[:, 1:4], a[:, 4])

    def at(self, t: float) -> Reference:
        ts = self.t_s
        if t <= ts[0] or len(ts) == 1:
            return Reference(t_s=t, pos_ned=self.pos_ned[0].copy(), yaw_rad=float(self.yaw_rad[0]))
        if t >= ts[-1]:
            return Reference(
                t_s=t, pos_ned=self.pos_ned[-1].copy(), yaw_rad=float(self.yaw_rad[-1])
            )
        i = int(np.searchsorted(ts, t) - 1)
        f = (t - ts[i]) / (ts[i + 1] - ts[i])
        p = self.pos_ned[i] + f * (self.pos_ned[i + 1] - self.pos_ned[i])
        v = (self.pos_ned[i + 1] - self.pos_ned[i]) / (ts[i + 1] - ts[i])
        return Reference(t_s=t, pos_ned=p, vel_ned=v, yaw_rad=float(self.yaw_rad[i]))
