"""What the vehicle tracks, on autopilot time: the take-off, the mission, or a hold.

Owns `Track`: the take-off point (``origin``, NED, m), the take-off transition from where the
vehicle stands to the mission's start (`missions.Takeoff`, with the lift-off time it waits
for), the mission placed at the take-off point, when the mission started, and a hold (a
hover where the vehicle was when a failsafe chose to keep the controller). Pure: times are
the autopilot's seconds, given by the caller; no clocks, no I/O.
"""

from __future__ import annotations

import numpy as np

from hmmpc_offboard.frames import euler_from_quat
from hmmpc_offboard.runtime.missions import Mission, PlacedMission, Takeoff
from hmmpc_offboard.trajectory import Hover, Trajectory, preview_of, shifted_preview, with_preview
from hmmpc_offboard.types import Reference, VehicleState

__all__ = ["LIFTOFF_CLIMB_M", "Track"]

LIFTOFF_CLIMB_M = 0.3  # climb above the take-off point that counts as airborne


class Track:
    def __init__(self, mission: Mission, takeoff_speed_m_s: float, settle_s: float) -> None:
        self.mission = mission
        self.takeoff_speed_m_s = takeoff_speed_m_s
        self.settle_s = settle_s
        self.origin = np.zeros(3)
        self.takeoff: Takeoff | None = None
        self.t_air: float | None = None  # lift-off, seconds into the take-off (None: not yet)
        self.placed: PlacedMission | None = None
        self.t_mission0: float | None = None  # autopilot time the mission started
        self.hold_ref: Hover | None = None

    def begin_takeoff(self, s: VehicleState) -> None:
        """Take off from where ``s`` stands: the mission is placed there."""
        self.origin = s.pos_ned.copy()
        self.placed = self.mission.placed(self.origin)
        start = self.placed.at(0.0)
        yaw0 = float(euler_from_quat(s.q_ned_frd)[2])
        self.takeoff = Takeoff(s.pos_ned, start.pos_ned, yaw0, start.yaw_rad,
                               self.takeoff_speed_m_s)  # fmt: skip
        self.t_air = None

    def hold_at(self, s: VehicleState) -> None:
        """From now on the reference is a hover where ``s`` is."""
        self.hold_ref = Hover(tuple(float(x) for x in s.pos_ned))  # type: ignore[arg-type]

    def reference(
        self,
        t: float,
        state: VehicleState,
        in_mission: bool,
        phase_t: float | None,
        preview: tuple[float, int] | None = None,
    ) -> Reference:
        """The reference at autopilot time ``t``: a hold first, then the mission (while in
        it), the take-off (``phase_t``: when it began), else a hover where the vehicle is.
        ``preview`` (dt s, n; the controller's `preview_request`): the same source on that
        grid from ``t`` on is attached (`Reference.preview`, on autopilot time)."""
        src, t_src = self._source(t, state, in_mission, phase_t)
        ref = src.at(t_src)
        if preview is None:
            return ref
        dt, n = preview
        return with_preview(ref, shifted_preview(preview_of(src, t_src, dt, n), t))

    def _source(
        self, t: float, state: VehicleState, in_mission: bool, phase_t: float | None
    ) -> tuple[Trajectory, float]:
        """What `reference` samples, and at which of its own times."""
        if self.hold_ref is not None:
            return self.hold_ref, t
        if in_mission and self.placed is not None:
            assert self.t_mission0 is not None
            return self.placed, t - self.t_mission0
        if self.takeoff is not None and phase_t is not None:
            return _TakeoffAt(self.takeoff, self.t_air), t - phase_t
        return Hover(tuple(state.pos_ned)), t  # type: ignore[arg-type]

    def lift_off(self, tt: float, state: VehicleState, in_air: bool) -> str | None:
        """``tt`` s into the take-off: latch lift-off at the autopilot's IN_AIR or 0.3 m of
        climb, whichever comes first; a climb that ends without either counts as airborne
        (a silent land detector cannot stall the flight). Returns the event to say, if any."""
        if self.t_air is not None:
            return None
        climbed = float(self.origin[2] - state.pos_ned[2])
        if in_air or climbed > LIFTOFF_CLIMB_M:
            self.t_air = tt
            return f"lift-off {tt:.2f} s into the take-off ({climbed:.2f} m up)"
        if self.takeoff is not None and tt > self.takeoff.T:
            self.t_air = tt
            return "no lift-off seen by the end of the climb: flying on as airborne"
        return None

    def takeoff_end_s(self) -> float | None:
        """When the take-off (climb, turn and settle) is flown (None: not yet known)."""
        if self.takeoff is None:
            return None
        end = self.takeoff.end_s(self.t_air)
        return None if end is None else end + self.settle_s

    def mission_s(self, t: float) -> float | None:
        """Seconds into the mission at autopilot time ``t`` (None before it started)."""
        return None if self.t_mission0 is None else t - self.t_mission0


class _TakeoffAt:
    """The take-off as a `Trajectory` (its lift-off time fixed for this tick)."""

    def __init__(self, takeoff: Takeoff, t_air: float | None) -> None:
        self.takeoff, self.t_air = takeoff, t_air

    def at(self, t: float) -> Reference:
        return self.takeoff.at(t, self.t_air)
