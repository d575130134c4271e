"""Missions: what the runner flies after take-off, and the take-off transition itself.

Owns `Mission` (a reference with a duration, from ``configs/missions/*.toml``: hover, step,
the paper's helix, a figure-8, a circle, a minimum-snap polynomial through waypoints, or a
time-stamped setpoint CSV; docs/trajectories.md), its placement (``origin = "takeoff"``:
north/east offsets from the take-off point, altitude above it; ``"local"``: the autopilot's
local NED frame as is) and `Transition`, the quintic (position, velocity and acceleration
continuous, zero end velocity; `hmmpc_offboard.trajectory.min_jerk_blend`) from where the
vehicle stands to the mission's start.

NED, SI units; times are mission seconds (0 = mission start).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from hmmpc_common.configschema import from_table, load_toml, param
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.excitation import Excitation, ExcitationSpec
from hmmpc_offboard.frames import wrap_pi
from hmmpc_offboard.trajectory import (
    Circle,
    Figure8,
    FlightLimits,
    Helix,
    Hover,
    PolynomialTrajectory,
    Step,
    WaypointTrajectory,
    min_jerk_blend,
    preview_of,
    shifted_preview,
)
from hmmpc_offboard.types import Reference, ReferencePreview

__all__ = ["Mission", "Takeoff", "Transition", "load_mission"]


class ReferenceSource(Protocol):
    def at(self, t: float) -> Reference: ...


@dataclass(frozen=True)
class Mission:
    """A reference, how long to fly it, and where it sits."""

    name: str
    reference: ReferenceSource
    duration_s: float
    origin: str = "takeoff"  # or "local"
    excitation: Excitation | None = None  # identification flights (`hmmpc_offboard.excitation`)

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
            jerk_ned=r.jerk_ned,
        )

    def preview(self, t0: float, dt: float, n: int) -> ReferencePreview:
        """The placed reference on the grid ``t0 + k dt`` (mission seconds)."""
        p = preview_of(self.mission.reference, t0, dt, n)
        return shifted_preview(p, t0, self.offset_ned)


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
        f, df_ds, ddf_ds = min_jerk_blend(t / self.T)
        df = df_ds / self.T
        ddf = ddf_ds / self.T**2
        d = self.p1 - self.p0
        return Reference(
            t_s=t,
            pos_ned=self.p0 + f * d,
            vel_ned=df * d,
            acc_ned=ddf * d,
            yaw_rad=float(wrap_pi(self.yaw0 + f * self.dyaw)),
            yaw_rate_rad_s=df * self.dyaw,
        )


class Takeoff:
    """The take-off: straight up from where the vehicle stands to the mission's start height,
    then (airborne) across to the start, along `Transition` quintics; the yaw is held where
    the vehicle points until lift-off, then turns to the start yaw along a min-jerk blend
    whose peak rate is ``yaw_rate_max_rad_s``.

    On the ground the vehicle can neither turn nor tilt (the autopilot's spool-up and landed
    logic): a reference that moves sideways or rotates meanwhile becomes a large attitude
    error at lift-off, which the angle loop answers at full rate (a take-off toward the
    helix's start, 2 m aside and 178 deg round, flipped ArduCopter SITL). ``t`` is seconds
    since the take-off began; ``t_air`` is when lift-off was detected (None: not yet).
    """

    def __init__(
        self,
        p0: np.ndarray,
        p1: np.ndarray,
        yaw0: float,
        yaw1: float,
        speed_m_s: float,
        yaw_rate_max_rad_s: float = 0.8,
    ) -> None:
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        top = np.array([p0[0], p0[1], p1[2]])
        self.climb = Transition.for_speed(p0, top, yaw0, yaw0, speed_m_s)
        aside = float(np.linalg.norm(p1[:2] - p0[:2]))
        self.move = Transition.for_speed(top, p1, yaw0, yaw0, speed_m_s) if aside > 0.01 else None
        self.yaw0 = float(yaw0)
        self.dyaw = float(wrap_pi(yaw1 - yaw0))
        # A min-jerk blend's peak rate is 1.875 x its mean rate.
        self.turn_s = max(1.0, 1.875 * abs(self.dyaw) / yaw_rate_max_rad_s)

    @property
    def T(self) -> float:
        """The climb's duration: lift-off is expected within it."""
        return self.climb.T

    def _move_start(self, t_air: float | None) -> float | None:
        return None if t_air is None else max(self.climb.T, t_air)

    def end_s(self, t_air: float | None) -> float | None:
        """When the climb, the move across and the turn are done (None: not airborne yet)."""
        t_move = self._move_start(t_air)
        if t_move is None or t_air is None:
            return None
        moved = t_move + (self.move.T if self.move is not None else 0.0)
        return max(moved, t_air + self.turn_s)

    def at(self, t: float, t_air: float | None) -> Reference:
        t_move = self._move_start(t_air)
        if self.move is not None and t_move is not None and t >= t_move:
            ref = self.move.at(t - t_move)
        else:
            ref = self.climb.at(t)
        if t_air is None:
            return ref
        f, df_ds, _ = min_jerk_blend((t - t_air) / self.turn_s)
        return replace(
            ref,
            yaw_rad=float(wrap_pi(self.yaw0 + f * self.dyaw)),
            yaw_rate_rad_s=df_ds / self.turn_s * self.dyaw,
        )


# Bounds every mission value must meet, whatever its kind: finite (TOML has nan and inf),
# positions within 10 km of the origin, at most an hour (the runner samples a mission's whole
# path for the geofence check before take-off).
_POS = {"lo": -1e4, "hi": 1e4, "unit": "m", "length": 3}
MAX_DURATION_S = 3600.0
MIN_DURATION_S = 0.1


@dataclass(frozen=True, kw_only=True)
class _Common:
    kind: str = param(
        "hover", choices=("hover", "step", "helix", "waypoints", "figure8", "circle", "polynomial")
    )
    name: str = param("")
    duration_s: float | None = param(
        None, lo=MIN_DURATION_S, hi=MAX_DURATION_S, unit="s", doc="default: the kind's own"
    )
    origin: str = param("takeoff", choices=("takeoff", "local"))
    excitation: ExcitationSpec | None = None  # rate doublets / chirps on top


@dataclass(frozen=True, kw_only=True)
class HoverSpec(_Common):
    pos_ned: tuple[float, ...] = param((0.0, 0.0, -5.0), **_POS)
    yaw_rad: float = param(0.0, lo=-2 * math.pi, hi=2 * math.pi, unit="rad")


@dataclass(frozen=True, kw_only=True)
class StepSpec(_Common):
    start_ned: tuple[float, ...] = param((0.0, 0.0, -5.0), **_POS)
    end_ned: tuple[float, ...] = param((1.0, 0.0, -5.0), **_POS)
    t_step_s: float = param(5.0, lo=0.0, hi=MAX_DURATION_S, unit="s")
    yaw_rad: float = param(0.0, lo=-2 * math.pi, hi=2 * math.pi, unit="rad")
    yaw_end_rad: float | None = param(
        None, lo=-2 * math.pi, hi=2 * math.pi, unit="rad", doc="the yaw after the step"
    )


@dataclass(frozen=True, kw_only=True)
class HelixSpec(_Common):
    radius_m: float = param(2.0, lo=0.0, hi=1000.0, unit="m")
    freq_hz: float = param(0.025, lo=0.0, hi=2.0, unit="Hz")
    alt_start_m: float = param(5.0, lo=-1e4, hi=1e4, unit="m")
    alt_end_m: float = param(25.0, lo=-1e4, hi=1e4, unit="m")
    helix_duration_s: float = param(100.0, lo=MIN_DURATION_S, hi=MAX_DURATION_S, unit="s")
    yaw_from_velocity: bool = param(True)
    ramp_s: float = param(
        0.0,
        lo=0.0,
        hi=MAX_DURATION_S,
        unit="s",
        doc="enter the helix from rest and leave it to rest over this long (no velocity "
        "step at either end); the mission then lasts helix_duration_s + ramp_s",
    )


@dataclass(frozen=True, kw_only=True)
class WaypointsSpec(_Common):
    file: str = param()


_SPEED = {"lo": 0.0, "lo_open": True, "hi": 100.0, "unit": "m/s"}
_YAW = {"lo": -2 * math.pi, "hi": 2 * math.pi, "unit": "rad"}


@dataclass(frozen=True, kw_only=True)
class Figure8Spec(_Common):
    size_n_m: float = param(4.0, lo=0.0, lo_open=True, hi=1e4, unit="m", doc="north extent")
    size_e_m: float = param(2.0, lo=0.0, hi=1e4, unit="m", doc="east extent")
    peak_speed_m_s: float = param(2.0, **_SPEED)
    center_ned: tuple[float, ...] = param((0.0, 0.0, -10.0), **_POS)
    ramp_s: float = param(3.0, lo=0.0, hi=600.0, unit="s", doc="from hover to full speed")
    yaw_rad: float = param(0.0, **_YAW)
    yaw_from_velocity: bool = param(False)


@dataclass(frozen=True, kw_only=True)
class CircleSpec(_Common):
    radius_m: float = param(2.0, lo=0.0, lo_open=True, hi=1e4, unit="m")
    peak_speed_m_s: float = param(2.0, **_SPEED)
    center_ned: tuple[float, ...] = param((0.0, 0.0, -10.0), **_POS)
    ramp_s: float = param(3.0, lo=0.0, hi=600.0, unit="s", doc="from hover to full speed")
    yaw_rad: float = param(0.0, **_YAW)
    yaw_from_velocity: bool = param(False)


@dataclass(frozen=True, kw_only=True)
class PolynomialSpec(_Common):
    waypoints_ned: tuple[tuple[float, ...], ...] = param()
    order: str = param("snap", choices=("snap", "jerk"))
    max_thrust_to_weight: float = param(
        1.5, lo=1.0, lo_open=True, hi=20.0, doc="usable thrust / weight (leave headroom)"
    )
    tilt_max_deg: float = param(35.0, lo=1.0, hi=80.0, unit="deg")
    path_duration_s: float | None = param(
        None, lo=MIN_DURATION_S, hi=MAX_DURATION_S, unit="s", doc="default: the fastest feasible"
    )
    yaw_rad: float = param(0.0, **_YAW)


_SPECS: dict[str, type[_Common]] = {
    "hover": HoverSpec,
    "step": StepSpec,
    "helix": HelixSpec,
    "waypoints": WaypointsSpec,
    "figure8": Figure8Spec,
    "circle": CircleSpec,
    "polynomial": PolynomialSpec,
}

_HOLD_AFTER_S = 2.0  # a polynomial mission's default duration: the path, then a short hover


def _path_reference(spec: _Common, where: Path) -> tuple[ReferenceSource, float]:
    """The reference of a figure-8, circle or polynomial mission, and its default
    duration (ramp + two laps; the polynomial, then a 2 s hover at its end)."""
    if isinstance(spec, Figure8Spec):
        f8 = Figure8(spec.size_n_m, spec.size_e_m, spec.peak_speed_m_s,
                     spec.center_ned, spec.ramp_s, spec.yaw_rad,  # type: ignore[arg-type]
                     spec.yaw_from_velocity)  # fmt: skip
        return f8, f8.ramp_s + 2.0 * f8.period_s
    if isinstance(spec, CircleSpec):
        c = Circle(spec.radius_m, spec.peak_speed_m_s, spec.center_ned,  # type: ignore[arg-type]
                   spec.ramp_s, spec.yaw_rad, spec.yaw_from_velocity)  # fmt: skip
        return c, c.ramp_s + 2.0 * c.period_s
    assert isinstance(spec, PolynomialSpec)
    limits = FlightLimits(spec.max_thrust_to_weight, math.radians(spec.tilt_max_deg))
    try:
        poly = PolynomialTrajectory.through(
            spec.waypoints_ned, limits, order=spec.order, duration_s=spec.path_duration_s,
            yaw_rad=spec.yaw_rad,
        )  # fmt: skip
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return poly, poly.duration_s + _HOLD_AFTER_S


def load_mission(path: str | Path) -> Mission:
    """A mission file (see ``configs/missions/``), or a bare waypoint CSV. Every value is
    validated (type, finite, range) with a `ConfigError` naming the file and the key."""
    p = Path(path)
    if p.suffix.lower() == ".csv":
        wp = WaypointTrajectory.from_csv(p, max_t_s=MAX_DURATION_S)
        return Mission(p.stem, wp, _csv_duration(wp, p), "takeoff")
    t = load_toml(p)
    kind = t.get("kind")
    spec_cls = _SPECS.get(kind) if isinstance(kind, str) else None
    if spec_cls is None:
        raise ConfigError(f"{p}: kind = {kind!r}: allowed {', '.join(_SPECS)}")
    try:
        spec = from_table(spec_cls, t)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None
    ref: ReferenceSource
    if isinstance(spec, HoverSpec):
        ref = Hover(spec.pos_ned, spec.yaw_rad)  # type: ignore[arg-type]
        default_t = 20.0
    elif isinstance(spec, StepSpec):
        ref = Step(spec.start_ned, spec.end_ned, spec.t_step_s, spec.yaw_rad, spec.yaw_end_rad)  # type: ignore[arg-type]
        default_t = 15.0
    elif isinstance(spec, HelixSpec):
        if spec.ramp_s > spec.helix_duration_s:
            raise ConfigError(
                f"{p}: ramp_s = {spec.ramp_s:g}: allowed [0, helix_duration_s = "
                f"{spec.helix_duration_s:g}] s"
            )
        ref = Helix(
            radius_m=spec.radius_m,
            freq_hz=spec.freq_hz,
            alt_start_m=spec.alt_start_m,
            alt_end_m=spec.alt_end_m,
            duration_s=spec.helix_duration_s,
            yaw_from_velocity=spec.yaw_from_velocity,
            ramp_s=spec.ramp_s,
        )
        default_t = ref.total_s
    elif isinstance(spec, (Figure8Spec, CircleSpec, PolynomialSpec)):
        ref, default_t = _path_reference(spec, p)
    else:
        assert isinstance(spec, WaypointsSpec)
        fp = Path(spec.file) if Path(spec.file).is_absolute() else p.parent / spec.file
        ref = WaypointTrajectory.from_csv(fp, max_t_s=MAX_DURATION_S)
        default_t = _csv_duration(ref, fp)
    dur = default_t if spec.duration_s is None else spec.duration_s
    exc = None if spec.excitation is None else Excitation(spec.excitation)
    if exc is not None and exc.end_s > dur:
        raise ConfigError(
            f"{p}: the excitation ends {exc.end_s:.1f} s into the mission, after its "
            f"duration_s = {dur:g} s: shorten it or lengthen the mission"
        )
    return Mission(spec.name or p.stem, ref, float(dur), spec.origin, exc)


def _csv_duration(wp: WaypointTrajectory, path: Path) -> float:
    dur = float(wp.t_s[-1])
    if dur < MIN_DURATION_S:
        raise ConfigError(
            f"{path}: last t_s = {dur!r}: a mission lasts at least {MIN_DURATION_S:g} s "
            "(add a row, or a duration_s in a waypoints mission file)"
        )
    return dur
