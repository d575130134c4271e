"""The trajectory interface: what a reference source is, and the preview every source has.

A trajectory is any object with ``at(t) -> Reference`` (t in seconds of the trajectory's own
clock, 0 = its start; NED, SI units; position, velocity, acceleration, jerk, yaw, yaw rate).
A source may also have ``preview(t0, dt, n) -> ReferencePreview`` (the same reference on the
grid ``t0 + k dt``, k = 0..n-1), which controllers that look ahead ask for
(`Cascade.preview_request`); `preview_of` falls back to sampling ``at`` when a source has
none (`sample_preview`), so a user class needs only ``at``.

Owns the `Trajectory` protocol, `sample_preview`, `preview_of` and `with_preview` (a
reference with a preview attached, for the callers that form a controller's reference: the
in-process simulator and the runtime's `Track`). docs/trajectories.md shows how to write one.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from hmmpc_offboard.types import Reference, ReferencePreview, slot_constructor

__all__ = [
    "Trajectory",
    "preview_of",
    "ramp_phase",
    "ramp_phase_array",
    "sample_preview",
    "shifted_preview",
    "with_preview",
]

# `Reference(t, pos, vel, acc, yaw, yaw_rate, jerk, preview)` without the frozen
# dataclass's per-field ``object.__setattr__`` (the per-tick paths use it).
make_reference = slot_constructor(Reference)
make_preview = slot_constructor(ReferencePreview)

MAX_PREVIEW_POINTS = 10_000  # a sanity bound: a horizon of seconds at ms steps is far below


@runtime_checkable
class Trajectory(Protocol):
    """A reference source: ``at(t)`` for t >= 0 in seconds from the trajectory's start.
    Before 0 or after its end a source holds (by convention: hover at the end point)."""

    def at(self, t: float) -> Reference: ...


def check_grid(dt: float, n: int) -> None:
    if not (dt > 0.0 and np.isfinite(dt)):
        raise ValueError(f"preview dt = {dt!r}: must be positive and finite")
    if not (1 <= n <= MAX_PREVIEW_POINTS):
        raise ValueError(f"preview n = {n!r}: allowed [1, {MAX_PREVIEW_POINTS}]")


def sample_preview(source: Trajectory, t0: float, dt: float, n: int) -> ReferencePreview:
    """The generic preview: ``source.at`` called at ``t0 + k dt`` for k = 0..n-1 (about
    3 us a point for the built-ins; a source that can do better defines ``preview``)."""
    check_grid(dt, n)
    pos, vel, acc = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    yaw = np.empty(n)
    at = source.at
    for k in range(n):
        r = at(t0 + k * dt)
        pos[k], vel[k], acc[k], yaw[k] = r.pos_ned, r.vel_ned, r.acc_ned, r.yaw_rad
    return make_preview(float(t0), float(dt), pos, vel, acc, yaw)


def preview_of(source: Trajectory, t0: float, dt: float, n: int) -> ReferencePreview:
    """``source.preview(t0, dt, n)`` if the source has one, else `sample_preview`."""
    fn = getattr(source, "preview", None)
    if fn is None:
        return sample_preview(source, t0, dt, n)
    return fn(t0, dt, n)  # type: ignore[no-any-return]


def shifted_preview(
    p: ReferencePreview, t0_s: float, offset_ned: np.ndarray | None = None
) -> ReferencePreview:
    """``p`` relabelled to start at ``t0_s`` (another clock: the autopilot's for a mission's
    own seconds) and, with ``offset_ned``, moved by it (a mission placed at take-off)."""
    pos = p.pos_ned if offset_ned is None else p.pos_ned + offset_ned
    return make_preview(float(t0_s), p.dt_s, pos, p.vel_ned, p.acc_ned, p.yaw_rad)


def with_preview(ref: Reference, preview: ReferencePreview | None) -> Reference:
    """``ref`` with ``preview`` attached (the same arrays, no copies)."""
    return make_reference(
        ref.t_s,
        ref.pos_ned,
        ref.vel_ned,
        ref.acc_ned,
        ref.yaw_rad,
        ref.yaw_rate_rad_s,
        ref.jerk_ned,
        preview,
    )


def ramp_phase(t: float, w: float, tr: float) -> tuple[float, float, float, float]:
    """A phase phi(t) that starts from rest and reaches the rate ``w`` at ``tr`` s (a quintic in
    its rate: zero rate, acceleration and jerk at 0, the full rate with zero acceleration and
    jerk at ``tr``; phi(t) = w (t - tr / 2) after), and its first three derivatives. Without
    a ramp (``tr`` 0), at full rate from t = 0 on; 0 before t = 0. The figure-8 and circle
    ramp in along it; the helix ramps in and out."""
    if tr <= 0.0:
        return (w * t, w, 0.0, 0.0) if t >= 0.0 else (0.0, 0.0, 0.0, 0.0)
    if t <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if t >= tr:
        return w * (t - 0.5 * tr), w, 0.0, 0.0
    u = t / tr
    u2 = u * u
    u3 = u2 * u
    phi = w * tr * u2 * u2 * (2.5 - 3.0 * u + u2)
    d1 = w * u3 * (10.0 - 15.0 * u + 6.0 * u2)
    d2 = w / tr * u2 * (30.0 - 60.0 * u + 30.0 * u2)
    d3 = w / (tr * tr) * u * (60.0 - 180.0 * u + 120.0 * u2)
    return phi, d1, d2, d3


def ramp_phase_array(t: np.ndarray, w: float, tr: float) -> tuple[np.ndarray, ...]:
    """`ramp_phase` on an array of times."""
    tc = np.maximum(t, 0.0)
    if tr <= 0.0:
        z = np.zeros_like(tc)
        return w * tc, np.where(t >= 0.0, w, 0.0), z, z
    u = np.minimum(tc / tr, 1.0)
    u2 = u * u
    u3 = u2 * u
    ramp = tc < tr
    phi = np.where(ramp, w * tr * u2 * u2 * (2.5 - 3.0 * u + u2), w * (tc - 0.5 * tr))
    d1 = np.where(ramp, w * u3 * (10.0 - 15.0 * u + 6.0 * u2), w)
    d2 = np.where(ramp, w / tr * u2 * (30.0 - 60.0 * u + 30.0 * u2), 0.0)
    d3 = np.where(ramp, w / (tr * tr) * u * (60.0 - 180.0 * u + 120.0 * u2), 0.0)
    return phi, d1, d2, d3
