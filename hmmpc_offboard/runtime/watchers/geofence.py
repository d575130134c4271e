"""The geofence (`[runner.geofence]`, relative to the take-off point, NED, m).

In flight a breach holds position where the vehicle is and keeps the controller (the
attitude is fine, only the position is not); before flight a take-off-relative mission
that leaves the fence is refused (`mission_leaves_fence`).
"""

from __future__ import annotations

import numpy as np

from hmmpc_offboard.runtime.config import Geofence, RunnerConfig
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.watchers.base import TickView, Verdict

__all__ = ["GeofenceWatch", "mission_leaves_fence"]


class GeofenceWatch:
    def __init__(self, fence: Geofence) -> None:
        self.fence = fence

    @classmethod
    def from_config(cls, cfg: RunnerConfig) -> GeofenceWatch:
        return cls(cfg.geofence)

    def check(self, view: TickView) -> Verdict | None:
        why = self.fence.breach(view.pos_rel_ned)
        return None if why is None else Verdict(f"geofence: {why}", "control", hold=True)


def mission_leaves_fence(mission: Mission, fence: Geofence) -> str | None:
    """Why ``mission`` leaves ``fence`` (sampled at 10 Hz), or None. Only a take-off-relative
    mission can be checked before the origin is known: any other passes."""
    if mission.origin != "takeoff":
        return None
    for t in np.arange(0.0, mission.duration_s + 1e-9, 0.1):
        why = fence.breach(mission.reference.at(float(t)).pos_ned)
        if why is not None:
            return f"mission {mission.name!r} leaves the geofence at t = {t:.1f} s: {why}"
    return None
