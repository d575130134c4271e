"""Ground truth (SITL only, ``ground_truth = true``): kept apart from the flight.

Owns `TruthTrack`: the simulator's true state (HIL_STATE_QUATERNION) mapped into the local
frame through HOME_POSITION, scored against the mission's reference and written beside the
estimate in the log (``truth_*`` columns). It never reaches the estimator, the controller or
any failsafe. Units SI; positions NED (``*_ned``), attitudes NED -> FRD, body rates FRD;
times are the autopilot's seconds.
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from hmmpc_offboard.frames import euler_from_quat
from hmmpc_offboard.mavlink.decode import GroundTruth, HomePosition
from hmmpc_offboard.runtime.track import Track
from hmmpc_offboard.types import Reference

__all__ = ["TruthTrack"]

UNSTAMPED_NOTE = (
    "ground truth carries no time (time_usec = 0): stamped with the newest telemetry time on "
    "arrival"
)


class TruthTrack:
    def __init__(self) -> None:
        self.home: HomePosition | None = None
        self.truth: GroundTruth | None = None  # newest sample (never fed to control)
        self._ned: np.ndarray | None = None
        self._sq_err = np.zeros(3)
        self._n = 0
        self.samples = 0
        self.stamped = 0  # samples without a time of their own, stamped on arrival

    def on_truth(
        self, g: GroundTruth, t_newest_s: float, track: Track, scoring: bool, duration_s: float
    ) -> str | None:
        """Keep the newest sample; score it against the placed mission while ``scoring``
        (in the mission, not holding). Returns a note to say once, else None."""
        note = None
        if not math.isfinite(g.t_s):
            # No time of its own (PX4 SIH): it left with the telemetry of this instant, so
            # it takes the newest telemetry's autopilot time (within one stream period).
            if not math.isfinite(t_newest_s):
                return None
            if self.stamped == 0:
                note = UNSTAMPED_NOTE
            self.stamped += 1
            g = replace(g, t_s=t_newest_s)
        self.truth = g
        self.samples += 1
        if self.home is None:
            self._ned = None  # no frame yet: HOME_POSITION ties geodetic to local
            return note
        self._ned = g.local_ned(self.home)
        if scoring and track.placed is not None:
            assert track.t_mission0 is not None
            tm = g.t_s - track.t_mission0
            if 0.0 <= tm <= duration_s:
                e = self._ned - track.placed.at(tm).pos_ned
                self._sq_err += e * e
                self._n += 1
        return note

    def stats(self) -> dict[str, Any]:
        return {
            "truth_samples": self.samples,
            "truth_mission_samples": self._n,
            "truth_stamped_on_arrival": self.stamped,
        }

    def rmse_m(self) -> list[float] | None:
        return np.sqrt(self._sq_err / self._n).tolist() if self._n else None

    def cells(self, row: dict[str, Any], t: float, ref: Reference | None, rate_hz: float) -> None:
        """The log row's ``truth_*`` cells, from a sample within 1.5 ticks of ``t`` (further
        off it would score a different state)."""
        g, g_ned = self.truth, self._ned
        if g is None or g_ned is None or abs(g.t_s - t) > 1.5 / rate_hz:
            return
        row["truth_pos_n_m"], row["truth_pos_e_m"], row["truth_pos_d_m"] = (float(x) for x in g_ned)
        row["truth_vel_n_m_s"], row["truth_vel_e_m_s"], row["truth_vel_d_m_s"] = (
            float(x) for x in g.vel_ned
        )
        if ref is not None:
            row["truth_err_m"] = float(np.linalg.norm(g_ned - ref.pos_ned))
        # The attitude too: how far the estimator's attitude is off shows only here.
        rpy = euler_from_quat(g.q_ned_frd)
        row["truth_roll_rad"], row["truth_pitch_rad"], row["truth_yaw_rad"] = (
            float(x) for x in rpy
        )
        row["truth_omega_x_rad_s"], row["truth_omega_y_rad_s"], row["truth_omega_z_rad_s"] = (
            float(x) for x in g.omega_frd
        )
