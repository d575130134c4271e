"""Telemetry samples -> one `VehicleState`, aligned on autopilot time, with staleness.

Owns `TelemetrySample` (what `mavlink.decode` produces: NED/FRD, ``q_ned_frd`` [w, x, y, z],
SI units, autopilot time in seconds since its boot) and `StateEstimator`, which fuses the
latest sample of each source:

- attitude (ATTITUDE_QUATERNION or ATTITUDE): ``q_ned_frd``, ``omega_frd``;
- position (LOCAL_POSITION_NED): ``pos_ned``, ``vel_ned``;
- odometry (ODOMETRY): both of the above in one message, used where the separate sources
  are missing or older;
- imu (HIGHRES_IMU / SCALED_IMU): specific force, for the hover-thrust estimator.

The state's time is the newest attitude sample's; the position is carried forward to it with
its velocity (sources run at different rates: attitude 100 Hz, position 30-50 Hz). A source
whose newest sample is older than its ``max_age`` (in autopilot time, relative to the newest
sample of any source) makes the state None: a stale estimate is never flown on. Autopilot
time running backwards by more than 1 s (reboot) resets the estimator.

No I/O, no wall clock: callers pass samples in arrival order.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hmmpc_offboard.types import VehicleState

__all__ = ["EstimatorConfig", "StateEstimator", "TelemetrySample"]


@dataclass(frozen=True, slots=True)
class TelemetrySample:
    """One decoded telemetry message. ``kind``: attitude, position, odometry, imu."""

    kind: str
    t_s: float
    pos_ned: np.ndarray | None = None
    vel_ned: np.ndarray | None = None
    q_ned_frd: np.ndarray | None = None
    omega_frd: np.ndarray | None = None
    accel_frd: np.ndarray | None = None  # specific force, m/s^2 (hover: z ~ -g)


@dataclass(frozen=True)
class EstimatorConfig:
    """Maximum ages (s of autopilot time) before a source counts as stale."""

    attitude_max_age_s: float = 0.1
    position_max_age_s: float = 0.25
    reboot_jump_s: float = 1.0


@dataclass
class _Latest:
    t_s: float = -math.inf
    sample: TelemetrySample | None = None


@dataclass
class StateEstimator:
    config: EstimatorConfig = field(default_factory=EstimatorConfig)

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._att = _Latest()
        self._pos = _Latest()
        self._imu = _Latest()
        self.t_newest_s = -math.inf
        self.samples = 0
        self.reboots = 0
        self.out_of_order = 0

    def update(self, s: TelemetrySample) -> None:
        """Fuse one sample (arrival order). Out-of-order samples of a source are dropped."""
        if not math.isfinite(s.t_s):
            return
        if s.t_s < self.t_newest_s - self.config.reboot_jump_s:
            self.reset()
            self.reboots += 1
        self.samples += 1
        self.t_newest_s = max(self.t_newest_s, s.t_s)
        if s.kind in ("attitude", "odometry") and s.q_ned_frd is not None:
            self._put(self._att, s)
        if s.kind in ("position", "odometry") and s.pos_ned is not None:
            self._put(self._pos, s)
        if s.kind == "imu":
            self._put(self._imu, s)

    def _put(self, slot: _Latest, s: TelemetrySample) -> None:
        if s.t_s < slot.t_s:
            self.out_of_order += 1
            return
        slot.t_s, slot.sample = s.t_s, s

    def ages(self) -> dict[str, float]:
        """Age of each source's newest sample relative to the newest sample of any source."""
        t = self.t_newest_s
        return {
            "attitude": t - self._att.t_s,
            "position": t - self._pos.t_s,
            "imu": t - self._imu.t_s,
        }

    def stale_sources(self) -> list[str]:
        a = self.ages()
        c = self.config
        out = []
        if not a["attitude"] <= c.attitude_max_age_s:
            out.append("attitude")
        if not a["position"] <= c.position_max_age_s:
            out.append("position")
        return out

    @property
    def imu(self) -> TelemetrySample | None:
        return self._imu.sample

    def state(self) -> VehicleState | None:
        """The fused state at the newest attitude time, or None if a source is stale."""
        if self.stale_sources():
            return None
        att, pos = self._att.sample, self._pos.sample
        assert att is not None and pos is not None
        t = att.t_s
        dt = min(max(t - pos.t_s, -0.1), 0.25)
        vel = pos.vel_ned if pos.vel_ned is not None else np.zeros(3)
        q = np.asarray(att.q_ned_frd, float)
        n = float(np.linalg.norm(q))
        if not (n > 0.5 and math.isfinite(n)):
            return None
        omega = att.omega_frd if att.omega_frd is not None else np.zeros(3)
        return VehicleState(
            t_s=t,
            pos_ned=np.asarray(pos.pos_ned, float) + dt * vel,
            vel_ned=np.asarray(vel, float),
            q_ned_frd=q / n,
            omega_frd=np.asarray(omega, float),
        )
