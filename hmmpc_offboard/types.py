"""Value types that cross module boundaries: states, references, setpoints, solver info.

Conventions (whole package): world frame NED, body frame FRD, quaternions ``[w, x, y, z]``
rotating body -> world (``q_ned_frd``), SI units, times in seconds of the clock that produced
the sample (simulation time or autopilot time, never wall time inside control code).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields
from typing import Any, TypeVar

import numpy as np

_T = TypeVar("_T")

__all__ = [
    "AttitudeSetpoint",
    "RateSetpoint",
    "Reference",
    "ReferencePreview",
    "SolveInfo",
    "TorqueCommand",
    "VehicleState",
    "slot_constructor",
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
class ReferencePreview:
    """The reference sampled ahead on a uniform grid, for controllers that look ahead: row k
    is autopilot time ``t0_s + k * dt_s`` (row 0: the reference's own instant). Arrays
    (n, 3) in NED, m, m/s, m/s^2; yaw (n,) rad."""

    t0_s: float
    dt_s: float
    pos_ned: np.ndarray
    vel_ned: np.ndarray
    acc_ned: np.ndarray
    yaw_rad: np.ndarray


@dataclass(frozen=True, slots=True)
class Reference:
    """Trajectory reference at one instant (flat outputs and their derivatives). ``jerk_ned``
    (m/s^3) feeds flatness feed-forward where the source knows it (zero otherwise);
    ``preview``: the path ahead, attached by the caller when the controller asks for one
    (`Cascade.preview_request`), else None."""

    t_s: float
    pos_ned: np.ndarray = field(default_factory=lambda: _vec(3))
    vel_ned: np.ndarray = field(default_factory=lambda: _vec(3))
    acc_ned: np.ndarray = field(default_factory=lambda: _vec(3))
    yaw_rad: float = 0.0
    yaw_rate_rad_s: float = 0.0
    jerk_ned: np.ndarray = field(default_factory=lambda: _vec(3))
    preview: ReferencePreview | None = None


@dataclass(frozen=True, slots=True)
class AttitudeSetpoint:
    """Attitude + collective thrust (thrust along -z_FRD, newtons, >= 0). ``rate_ff_frd``
    (rad/s, FRD): the body rates the attitude is moving at (flatness feed-forward from the
    jerk and the yaw rate; its z is the yaw rate on the body z axis), None where the producer
    gives only the yaw rate."""

    q_ned_frd: np.ndarray
    thrust_n: float
    yaw_rate_ff_rad_s: float = 0.0
    rate_ff_frd: np.ndarray | None = None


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


def slot_constructor(cls: type[_T]) -> Callable[..., _T]:
    """A positional constructor for one of the frozen slotted value types above that sets
    every field through its slot descriptor: the same object as ``cls(*args)`` with all
    fields given, for a third of the cost (a frozen dataclass's ``__init__`` pays
    ``object.__setattr__`` per field, ~0.3 us each). For per-tick loops (the simulator's
    state, a trajectory's reference); no defaults, no conversion, no ``__post_init__``
    (refused if the class has one)."""
    names = tuple(f.name for f in fields(cls))  # type: ignore[arg-type]
    if getattr(cls, "__slots__", None) != names or hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__}: not a plain frozen slotted dataclass")
    setters = tuple(getattr(cls, n).__set__ for n in names)
    new = object.__new__
    if len(names) == 2:
        s0, s1 = setters

        def make2(a: Any, b: Any) -> _T:
            obj = new(cls)
            s0(obj, a)
            s1(obj, b)
            return obj

        return make2
    if len(names) == 3:
        s0, s1, s2 = setters

        def make3(a: Any, b: Any, c: Any) -> _T:
            obj = new(cls)
            s0(obj, a)
            s1(obj, b)
            s2(obj, c)
            return obj

        return make3
    if len(names) == 5:
        s0, s1, s2, s3, s4 = setters

        def make5(a: Any, b: Any, c: Any, d: Any, e: Any) -> _T:
            obj = new(cls)
            s0(obj, a)
            s1(obj, b)
            s2(obj, c)
            s3(obj, d)
            s4(obj, e)
            return obj

        return make5
    if len(names) == 6:
        s0, s1, s2, s3, s4, s5 = setters

        def make6(a: Any, b: Any, c: Any, d: Any, e: Any, f: Any) -> _T:
            obj = new(cls)
            s0(obj, a)
            s1(obj, b)
            s2(obj, c)
            s3(obj, d)
            s4(obj, e)
            s5(obj, f)
            return obj

        return make6

    def make(*args: Any) -> _T:
        if len(args) != len(setters):
            raise TypeError(f"{cls.__name__}: {len(setters)} fields, {len(args)} given")
        obj = new(cls)
        for setter, value in zip(setters, args, strict=True):
            setter(obj, value)
        return obj

    return make
