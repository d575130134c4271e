"""Telemetry samples -> one `VehicleState`, aligned on autopilot time, with staleness.

Owns `TelemetrySample` (what `mavlink.decode` produces: NED/FRD, ``q_ned_frd`` [w, x, y, z],
SI units, autopilot time in seconds since its boot) and `StateEstimator`, which fuses the
latest sample of each source:

- attitude (ATTITUDE_QUATERNION or ATTITUDE): ``q_ned_frd``, ``omega_frd``;
- position (LOCAL_POSITION_NED): ``pos_ned``, ``vel_ned``;
- odometry (ODOMETRY): both of the above in one message, used where the separate sources
  are missing or older;
- imu (HIGHRES_IMU / SCALED_IMU): specific force, for the hover-thrust estimator.

One validity rule for every sample, applied before anything is fused: every field finite,
the quaternion of unit norm (within `EstimatorConfig.quat_norm_tol`: autopilots send unit
quaternions, and a norm of 0.1 or 3 means a corrupt or hostile source, not one to
normalise), positions, velocities, rates and specific forces within what a multicopter and
its sensors can report. A rejected sample is counted (`rejected`, `last_rejection`) and
does not refresh its source, so garbage makes the source stale -- and the runner's stale
failsafe fires (airborne) or it never arms (on the ground) -- instead of being flown on.

The state's time is the newest attitude sample's; the position is carried forward to it with
its velocity (sources run at different rates: attitude 100 Hz, position 30-50 Hz).

Velocity source (`EstimatorConfig.velocity_source`). ``"autopilot"`` (the default) flies the
velocity the autopilot reports. ``"position"`` flies `PositionConsistentVelocity`: a velocity
consistent with the reported *position* at low frequency. Why: the controller regulates the
reported position, and on PX4 SIH EKF2's velocity is not that position's derivative (they
differ by 0.16 / 0.26 m/s std N / E, almost all of it below 0.3 Hz), so a position loop on
EKF2's velocity fights an error that the position it regulates does not have. Above the
crossover the filter passes the autopilot's velocity, which is clean there, where
differentiating the position would add noise. A source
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

__all__ = [
    "EstimatorConfig",
    "PositionConsistentVelocity",
    "StateEstimator",
    "TelemetrySample",
    "sample_problem",
]

VELOCITY_SOURCES = ("autopilot", "position")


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
    """Maximum ages (s of autopilot time) before a source counts as stale, and the bounds of
    a plausible sample (beyond them it is rejected, never clipped)."""

    attitude_max_age_s: float = 0.1
    position_max_age_s: float = 0.25
    reboot_jump_s: float = 1.0
    quat_norm_tol: float = 0.02
    pos_max_m: float = 1e5  # from the EKF origin
    vel_max_m_s: float = 150.0
    omega_max_rad_s: float = 60.0  # MEMS gyros clip near 2000 deg/s = 35 rad/s
    accel_max_m_s2: float = 400.0  # 16 g accelerometers clip at 157 m/s^2
    # The velocity the state carries (module doc): "autopilot" or "position".
    velocity_source: str = "autopilot"
    # "position" only: the complementary filter's crossover per NED axis, Hz.
    velocity_filter_hz: tuple[float, float, float] = (0.3, 0.3, 0.3)
    # "position" only: how much of the position innovation feeds the velocity directly
    # (0: the autopilot's velocity minus a slow bias; 1: a full second-order split).
    velocity_innovation_gain: float = 0.0

    def __post_init__(self) -> None:
        if self.velocity_source not in VELOCITY_SOURCES:
            raise ValueError(
                f"velocity_source = {self.velocity_source!r}: expected one of {VELOCITY_SOURCES}"
            )


def sample_problem(s: TelemetrySample, c: EstimatorConfig) -> str | None:
    """Why ``s`` is not a plausible sample (None: it is)."""
    if not math.isfinite(s.t_s):
        return f"time {s.t_s!r}"
    for name, v, lim in (
        ("pos_ned", s.pos_ned, c.pos_max_m),
        ("vel_ned", s.vel_ned, c.vel_max_m_s),
        ("omega_frd", s.omega_frd, c.omega_max_rad_s),
        ("accel_frd", s.accel_frd, c.accel_max_m_s2),
    ):
        if v is None:
            continue
        a = np.asarray(v, float)
        if a.shape != (3,) or not np.all(np.isfinite(a)):
            return f"{name} = {np.round(a, 3).tolist()} (not 3 finite numbers)"
        if float(np.max(np.abs(a))) > lim:
            return f"{name} = {np.round(a, 3).tolist()} beyond +-{lim:g}"
    if s.q_ned_frd is not None:
        q = np.asarray(s.q_ned_frd, float)
        if q.shape != (4,) or not np.all(np.isfinite(q)):
            return f"q_ned_frd = {q.tolist()} (not 4 finite numbers)"
        n = float(np.linalg.norm(q))
        if abs(n - 1.0) > c.quat_norm_tol:
            return f"|q_ned_frd| = {n:.3g}, not a unit quaternion"
    return None


class PositionConsistentVelocity:
    """A velocity consistent with a reported position at low frequency, per NED axis.

    A second-order complementary filter on the autopilot's position ``p`` and velocity
    ``v`` at their sample times: the velocity is treated as a rate sensor with a slowly
    varying bias ``b`` that the position corrects,

        p_hat' = v - b + k1 (p - p_hat),    b' = -k2 (p - p_hat),
        k1 = 2 zeta w,  k2 = w^2,  w = 2 pi crossover_hz,  zeta = 1,

    and the output is ``v - b + c k1 (p - p_hat)`` (``c``: ``innovation_gain``). With
    ``c = 1`` the output is ``dp/dt + s^2 / (s^2 + k1 s + k2) (v - dp/dt)``: the
    autopilot's velocity above the crossover, the position's derivative below it, and no
    explicit derivative of ``p`` (its sample-to-sample noise is integrated, not
    differentiated). ``c = 0`` keeps the output the autopilot's velocity minus the bias:
    one zero less of rejection below the crossover, none of ``p``'s noise above it.

    Discretised per sample (Euler on the measured spacing, gains capped so it cannot
    overshoot on a long step). A gap longer than ``max_gap_s`` or a time running backwards
    restarts it from the sample (``p_hat = p``, ``b = 0``): a velocity is never built on a
    stale prediction. Units SI; arrays shape (3,).
    """

    def __init__(
        self,
        crossover_hz: tuple[float, float, float] | float = 0.3,
        innovation_gain: float = 0.0,
        max_gap_s: float = 0.5,
    ) -> None:
        w = 2.0 * math.pi * np.broadcast_to(np.asarray(crossover_hz, float), (3,))
        if not np.all(w > 0.0):
            raise ValueError(f"crossover_hz = {crossover_hz!r}: must be > 0")
        self._k1 = 2.0 * w  # zeta = 1: no overshoot in the split
        self._k2 = w * w
        self.innovation_gain = float(innovation_gain)
        self.max_gap_s = float(max_gap_s)
        self.reset()

    def reset(self) -> None:
        self._t = -math.inf
        self._p_hat = np.zeros(3)
        self._v_prev = np.zeros(3)
        self.bias = np.zeros(3)
        self.velocity = np.zeros(3)

    def update(self, t_s: float, pos_ned: np.ndarray, vel_ned: np.ndarray) -> np.ndarray:
        """Fuse one position sample; returns the consistent velocity at ``t_s``."""
        p = np.asarray(pos_ned, float)
        v = np.asarray(vel_ned, float)
        dt = t_s - self._t
        if not 0.0 < dt <= self.max_gap_s:
            if dt == 0.0:  # a repeated stamp: nothing new to fuse
                return self.velocity
            self._t, self._p_hat, self._v_prev = t_s, p.copy(), v.copy()
            self.bias = np.zeros(3)
            self.velocity = v.copy()
            return self.velocity
        # Predict with the trapezoid of the two velocities, then correct on the position.
        self._p_hat = self._p_hat + dt * (0.5 * (v + self._v_prev) - self.bias)
        e = p - self._p_hat
        k1 = np.minimum(self._k1 * dt, 1.0)
        self._p_hat = self._p_hat + k1 * e
        self.bias = self.bias - np.minimum(self._k2 * dt, 1.0) * e
        self._t, self._v_prev = t_s, v
        self.velocity = v - self.bias + self.innovation_gain * (k1 / dt) * e
        return self.velocity


@dataclass
class _Latest:
    t_s: float = -math.inf
    sample: TelemetrySample | None = None


@dataclass
class StateEstimator:
    config: EstimatorConfig = field(default_factory=EstimatorConfig)

    def __post_init__(self) -> None:
        c = self.config
        self._vel_filter = (
            PositionConsistentVelocity(c.velocity_filter_hz, c.velocity_innovation_gain)
            if c.velocity_source == "position"
            else None
        )
        self.reset()

    def reset(self) -> None:
        if self._vel_filter is not None:
            self._vel_filter.reset()
        self._vel_fused: np.ndarray | None = None  # the filter's velocity at the newest position
        self._att = _Latest()
        self._pos = _Latest()
        self._imu = _Latest()
        self.t_newest_s = -math.inf
        self.samples = 0
        self.reboots = 0
        self.out_of_order = 0
        self.rejected: dict[str, int] = {}
        self.last_rejection = ""

    def update(self, s: TelemetrySample) -> bool:
        """Fuse one sample (arrival order); False if it was rejected as implausible (counted
        in `rejected`, reason in `last_rejection`). Out-of-order samples are dropped."""
        why = sample_problem(s, self.config)
        if why is not None:
            self.rejected[s.kind] = self.rejected.get(s.kind, 0) + 1
            self.last_rejection = f"{s.kind} rejected: {why}"
            return False
        if s.t_s < self.t_newest_s - self.config.reboot_jump_s:
            self.reset()
            self.reboots += 1
        self.samples += 1
        self.t_newest_s = max(self.t_newest_s, s.t_s)
        if s.kind in ("attitude", "odometry") and s.q_ned_frd is not None:
            self._put(self._att, s)
        if s.kind in ("position", "odometry") and s.pos_ned is not None:
            if self._put(self._pos, s) and self._vel_filter is not None:
                self._vel_fused = (
                    None  # no velocity to filter: the state falls back as without the filter
                    if s.vel_ned is None
                    else self._vel_filter.update(s.t_s, s.pos_ned, s.vel_ned).copy()
                )
        if s.kind == "imu":
            self._put(self._imu, s)
        return True

    def _put(self, slot: _Latest, s: TelemetrySample) -> bool:
        if s.t_s < slot.t_s:
            self.out_of_order += 1
            return False
        slot.t_s, slot.sample = s.t_s, s
        return True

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
        if self._vel_filter is not None and self._vel_fused is not None:
            vel = self._vel_fused
        q = np.asarray(att.q_ned_frd, float)
        n = float(np.linalg.norm(q))  # within quat_norm_tol of 1: validated at update
        omega = att.omega_frd if att.omega_frd is not None else np.zeros(3)
        return VehicleState(
            t_s=t,
            pos_ned=np.asarray(pos.pos_ned, float) + dt * vel,
            vel_ned=np.asarray(vel, float),
            q_ned_frd=q / n,
            omega_frd=np.asarray(omega, float),
        )
