"""Time-stamped setpoint files: `WaypointTrajectory`, a reference from a CSV.

Columns ``t_s,n_m,e_m,d_m`` (required), ``yaw_rad`` (optional, held per segment), and
optionally the derivatives ``vn_m_s,ve_m_s,vd_m_s`` and ``an_m_s2,ae_m_s2,ad_m_s2`` (all
three of a group or none). Position is interpolated linearly. Without velocity columns the
velocity is the segment slope (the derivative of that interpolation); without acceleration
columns the acceleration is the slope of the node velocities (the given ones, else central
differences of the positions, `numpy.gradient`), so a densely sampled smooth path gets its
acceleration feed-forward. Before the first / after the last row the end points hold (zero
velocity and acceleration). NED, SI units, seconds from the file's t = 0.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.types import Reference

__all__ = ["WaypointTrajectory"]

_NEED = ("t_s", "n_m", "e_m", "d_m")
_VEL = ("vn_m_s", "ve_m_s", "vd_m_s")
_ACC = ("an_m_s2", "ae_m_s2", "ad_m_s2")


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
    return out


def _columns(fieldnames: list[str] | None, p: Path) -> tuple[str, ...]:
    """The columns to read: the required four, then each optional group present in full."""
    names = set(fieldnames or ())
    if not set(_NEED) <= names:
        raise ConfigError(f"{p}: header must contain {', '.join(_NEED)} (optional yaw_rad)")
    cols: tuple[str, ...] = _NEED + (("yaw_rad",) if "yaw_rad" in names else ())
    for group in (_VEL, _ACC):
        have = [c for c in group if c in names]
        if have and len(have) != 3:
            raise ConfigError(f"{p}: give all of {', '.join(group)} or none")
        cols += tuple(have)
    return cols


def _slopes(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Per-segment slope of ``y`` (n, 3) over ``t`` (n,): (n - 1, 3)."""
    return np.diff(y, axis=0) / np.diff(t)[:, None]


class WaypointTrajectory:
    """Piecewise-linear trajectory through time-stamped rows (see the module docstring)."""

    def __init__(
        self,
        t_s: np.ndarray,
        pos_ned: np.ndarray,
        yaw_rad: np.ndarray,
        vel_ned: np.ndarray | None = None,
        acc_ned: np.ndarray | None = None,
    ) -> None:
        t_s, pos_ned = np.asarray(t_s, float), np.asarray(pos_ned, float).reshape(-1, 3)
        if len(t_s) < 1 or np.any(np.diff(t_s) <= 0) or len(pos_ned) != len(t_s):
            raise ConfigError("waypoints: t_s must be strictly increasing with at least one row")
        extra = [a for a in (vel_ned, acc_ned) if a is not None]
        if not all(np.all(np.isfinite(a)) for a in (pos_ned, yaw_rad, *extra)):
            raise ConfigError("waypoints: non-finite position, yaw, velocity or acceleration")
        self.t_s, self.pos_ned, self.yaw_rad = t_s, pos_ned, np.asarray(yaw_rad, float)
        self.vel_ned = None if vel_ned is None else np.asarray(vel_ned, float).reshape(-1, 3)
        self.acc_ned = None if acc_ned is None else np.asarray(acc_ned, float).reshape(-1, 3)
        one = len(t_s) == 1
        # Per segment: the acceleration (slope of the node velocities).
        if one:
            self._seg_acc = np.zeros((0, 3))
        elif self.vel_ned is not None:
            self._seg_acc = _slopes(t_s, self.vel_ned)
        else:
            node_v = np.gradient(pos_ned, t_s, axis=0) if len(t_s) > 2 else None
            self._seg_acc = np.zeros((1, 3)) if node_v is None else _slopes(t_s, node_v)

    @classmethod
    def from_csv(
        cls, path: str | Path, *, max_t_s: float = 3600.0, max_rows: int = 1_000_000
    ) -> WaypointTrajectory:
        """Read and validate a setpoint CSV: every cell a finite number, ``t_s`` in
        [0, ``max_t_s``] and strictly increasing, values within 1e4. Any problem is a
        `ConfigError` naming the file and line."""
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"{p}: waypoint file not found (or not a regular file)")
        rows = []
        try:
            with p.open(newline="") as fh:
                reader = csv.DictReader(fh)
                cols = _columns(reader.fieldnames, p)  # type: ignore[arg-type]
                for i, row in enumerate(reader, start=2):
                    if len(rows) >= max_rows:
                        raise ConfigError(f"{p}: more than {max_rows} rows")
                    rows.append(_waypoint_row(row, cols, f"{p}:{i}", max_t_s))
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{p}: not a text CSV file ({exc.reason})") from None
        if not rows:
            raise ConfigError(f"{p}: no waypoint rows")
        a = np.array(rows, float).reshape(-1, len(cols))

        def pick(names: tuple[str, ...]) -> np.ndarray | None:
            return a[:, [cols.index(c) for c in names]] if names[0] in cols else None

        yaw = a[:, cols.index("yaw_rad")] if "yaw_rad" in cols else np.zeros(len(a))
        return cls(a[:, 0], a[:, 1:4], yaw, pick(_VEL), pick(_ACC))

    def _hold(self, t: float, i: int) -> Reference:
        return Reference(t_s=t, pos_ned=self.pos_ned[i].copy(), yaw_rad=float(self.yaw_rad[i]))

    def at(self, t: float) -> Reference:
        ts = self.t_s
        if t <= ts[0] or len(ts) == 1:
            return self._hold(t, 0)
        if t >= ts[-1]:
            return self._hold(t, -1)
        i = int(np.searchsorted(ts, t) - 1)
        f = (t - ts[i]) / (ts[i + 1] - ts[i])
        p = self.pos_ned[i] + f * (self.pos_ned[i + 1] - self.pos_ned[i])
        if self.vel_ned is None:
            v = (self.pos_ned[i + 1] - self.pos_ned[i]) / (ts[i + 1] - ts[i])
        else:
            v = self.vel_ned[i] + f * (self.vel_ned[i + 1] - self.vel_ned[i])
        if self.acc_ned is None:
            a = self._seg_acc[min(i, len(self._seg_acc) - 1)].copy()
        else:
            a = self.acc_ned[i] + f * (self.acc_ned[i + 1] - self.acc_ned[i])
        return Reference(t_s=t, pos_ned=p, vel_ned=v, acc_ned=a, yaw_rad=float(self.yaw_rad[i]))
