"""Trajectories: the reference sources the controllers track, as a public interface.

A trajectory is any object with ``at(t) -> Reference`` (`Trajectory`); ``preview(t0, dt,
n) -> ReferencePreview`` is optional (`preview_of` samples ``at`` when a source has none).
docs/trajectories.md: how to fly your own. Modules, one thing each:

- `base`: the protocol, the generic preview, attaching a preview to a reference;
- `basic`: hover, step, the paper's helix, and the quintic blends that join references;
- `periodic`: `Figure8` (lemniscate of Gerono) and `Circle` at a peak speed, ramped in;
- `polynomial`: minimum-snap / minimum-jerk through waypoints within `FlightLimits`;
- `setpoints`: `WaypointTrajectory`, a time-stamped setpoint CSV.
"""

from hmmpc_offboard.trajectory.base import (
    Trajectory,
    preview_of,
    sample_preview,
    shifted_preview,
    with_preview,
)
from hmmpc_offboard.trajectory.basic import (
    MIN_JERK,
    Helix,
    Hover,
    Step,
    min_jerk_blend,
    quintic_coeffs,
    quintic_eval,
)
from hmmpc_offboard.trajectory.periodic import Circle, Figure8
from hmmpc_offboard.trajectory.polynomial import FlightLimits, PolynomialTrajectory
from hmmpc_offboard.trajectory.setpoints import WaypointTrajectory

__all__ = [
    "MIN_JERK",
    "Circle",
    "Figure8",
    "FlightLimits",
    "Helix",
    "Hover",
    "PolynomialTrajectory",
    "Step",
    "Trajectory",
    "WaypointTrajectory",
    "min_jerk_blend",
    "preview_of",
    "quintic_coeffs",
    "quintic_eval",
    "sample_preview",
    "shifted_preview",
    "with_preview",
]
