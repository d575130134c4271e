"""Missions: what the runner flies after take-off, and the take-off transition itself.

Owns `Mission` (a reference with a duration, from ``configs/missions/*.toml``: hover, step,
the paper's helix, or a waypoint/trajectory CSV), its placement (``origin = "takeoff"``:
north/east offsets from the take-off point, altitude above it; ``"local"``: the autopilot's
local NED frame as is) and `Transition`, the quintic (position, velocity and acceleration
continuous, zero end velocity) from where the vehicle stands to the mission's start.

NED, SI units; times are mission seconds (0 = mission start).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.frames import wrap_pi
from hmmpc_offboard.trajectory import Helix, Hover, Step, WaypointTrajectory
from hmmpc_offboard.types import Reference
from sim_bridge.configschema import load_toml

__all__ = ["Mission", "Transition", "load_mission"]


class ReferenceSource(Protocol):
    def at(self, t: float) -> Reference: ...


@dataclass(frozen=True)
class Mission:
    """A reference, how long to fly it, and where it sits."""

    name: str
    reference: ReferenceSource
    duration_s: float
    origin: str = "takeoff"  # or "local"

    def placed(self, origin_ned: np.ndarray) -> PlacedMission:
        off = np.zeros(3) if self.origin == "local" else np.asarray(origin_ned, float)
        return PlacedMission(self, off)


@dataclass(frozen=True)
class PlacedMission:
    mission: Mission
    offset_ned: np.ndarray

    def at(self, t: float) -> Reference:
        r = self.mission.reference.at(t)
        return Reference(
            t_s=t,
            pos_ned=r.pos_ned + self.offset_ned,
            vel_ned=r.vel_ned,
            acc_ned=r.acc_ned,
            yaw_rad=r.yaw_rad,
            yaw_rate_rad_s=r.yaw_rate_rad_s,
        )


class Transition:
    """Quintic from ``p0`` (at rest) to ``p1`` (at rest) over ``duration_s``; yaw likewise
    the short way round. ``at(t)`` with t in [0, duration], held outside."""

    def __init__(
        self, p0: np.ndarray, p1: np.ndarray, yaw0: float, yaw1: float, duration_s: float
    ) -> None:
        self.p0, self.p1 = np.asarray(p0, float), np.asarray(p1, float)
        self.yaw0 = float(yaw0)
        self.dyaw = float(wrap_pi(yaw1 - yaw0))
        self.T = max(float(duration_s), 1e-3)

    @classmethod
    def for_speed(
        cls, p0: np.ndarray, p1: np.ndarray, yaw0: float, yaw1: float, speed_m_s: float
    ) -> Transition:
        # A quintic's peak speed is 1.875 x its mean speed.
        dist = float(np.linalg.norm(np.asarray(p1) - np.asarray(p0)))
        return cls(p0, p1, yaw0, yaw1, max(2.0, 1.875 * dist / speed_m_s))

    def at(self, t: float) -> Reference:
        s = min(max(t / self.T, 0.0), 1.0)
        f = 10 * s**3 - 15 * s**4 + 6 * s**5
        df = (30 * s**2 - 60 * s**3 + 30 * s**4) / self.T
        ddf = (60 * s - 180 * s**2 + 120 * s**3) / self.T**2
        d = self.p1 - self.p0
        return Reference(
            t_s=t,
            pos_ned=self.p0 + f * d,
            vel_ned=df * d,
            acc_ned=ddf * d,
            yaw_rad=float(wrap_pi(self.yaw0 + f * self.dyaw)),
            yaw_rate_rad_s=df * self.dyaw,
        )


def _floats(table: dict, key: str, n: int, default: tuple[float, ...], where: str) -> tuple:
    v = table.get(key, default)
    if not (isinstance(v, list | tuple) and len(v) == n):
        raise ConfigError(f"{where}.{key} = {v!r}: expected {n} numbers")
    try:
        return tuple(float(x) for x in v)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}.{key} = {v!r}: expected numbers") from exc


_KEYS = {
    "hover": {"pos_ned", "yaw_rad"},
    "step": {"start_ned", "end_ned", "t_step_s", "yaw_rad"},
    "helix": {
        "radius_m",
        "freq_hz",
        "alt_start_m",
        "alt_end_m",
        "helix_duration_s",
        "yaw_from_velocity",
    },
    "waypoints": {"file"},
}


def load_mission(path: str | Path) -> Mission:
    """A mission file (see ``configs/missions/``), or a bare waypoint CSV."""
    p = Path(path)
    if p.suffix.lower() == ".csv":
        wp = WaypointTrajectory.from_csv(p)
        return Mission(p.stem, wp, float(wp.t_s[-1]), "takeoff")
    t = load_toml(p)
    where = str(p)
    kind = t.get("kind")
    if kind not in _KEYS:
        raise ConfigError(f"{where}: kind = {kind!r}: allowed {', '.join(_KEYS)}")
    common = {"kind", "name", "duration_s", "origin"}
    unknown = sorted(set(t) - common - _KEYS[kind])
    if unknown:
        raise ConfigError(
            f"{where}: unknown key {unknown[0]!r} for kind {kind!r}; allowed: "
            f"{', '.join(sorted(common | _KEYS[kind]))}"
        )
    origin = t.get("origin", "takeoff")
    if origin not in ("takeoff", "local"):
        raise ConfigError(f"{where}: origin = {origin!r}: allowed 'takeoff', 'local'")
    ref: ReferenceSource
    if kind == "hover":
        ref = Hover(_floats(t, "pos_ned", 3, (0.0, 0.0, -5.0), where), float(t.get("yaw_rad", 0)))
        default_T = 20.0
    elif kind == "step":
        ref = Step(
            _floats(t, "start_ned", 3, (0.0, 0.0, -5.0), where),
            _floats(t, "end_ned", 3, (1.0, 0.0, -5.0), where),
            float(t.get("t_step_s", 5.0)),
            float(t.get("yaw_rad", 0.0)),
        )
        default_T = 15.0
    elif kind == "helix":
        h = Helix()
        ref = Helix(
            radius_m=float(t.get("radius_m", h.radius_m)),
            freq_hz=float(t.get("freq_hz", h.freq_hz)),
            alt_start_m=float(t.get("alt_start_m", h.alt_start_m)),
            alt_end_m=float(t.get("alt_end_m", h.alt_end_m)),
            duration_s=float(t.get("helix_duration_s", h.duration_s)),
            yaw_from_velocity=bool(t.get("yaw_from_velocity", True)),
        )
        default_T = ref.duration_s
    else:
        f = t.get("file")
        if not isinstance(f, str):
            raise ConfigError(f"{where}: file = {f!r}: expected a CSV path")
        fp = Path(f) if Path(f).is_absolute() else p.parent / f
        ref = WaypointTrajectory.from_csv(fp)
        default_T = float(ref.t_s[-1])
    dur = t.get("duration_s", default_T)
    if isinstance(dur, bool) or not isinstance(dur, int | float) or not 0 < dur <= 3600:
        raise ConfigError(f"{where}: duration_s = {dur!r}: allowed (0, 3600] s")
    if not math.isfinite(float(dur)):
        raise ConfigError(f"{where}: duration_s must be finite")
    return Mission(str(t.get("name", p.stem)), ref, float(dur), origin)
