"""Collective thrust in newtons -> the normalised 0..1 value SET_ATTITUDE_TARGET carries.

Owns the map and its online refinement. This is the most reported failure of public
offboard controllers (steady altitude errors, "flies away upward"), so it is explicit:

- `HoverThrustMap`: ``u = u_hover * T / T_hover``, clamped to ``[u_min, u_max]``. PX4's own
  multicopter position controller uses the same linear map around MPC_THR_HOVER (its
  THR_MDL_FAC curve sits *below* the normalised thrust, inside the mixer), and ArduPilot
  with GUID_OPTIONS bit 3 treats thrust the same way around MOT_THST_HOVER. ``T_hover`` is
  the controller model's ``m g``; ``u_hover`` is seeded from the autopilot's parameter.
- `HoverThrustEstimator`: a one-state Kalman filter on ``u_hover`` in the spirit of PX4's
  ``mc_hover_thrust_estimator``. Measurement: the specific force along body -z (IMU
  ``-zacc``, m/s^2), which for a thrust-only body force equals ``g u / u_hover`` once the
  commanded thrust ``u`` has reached the rotors (a first-order lag ``tau_s`` models that).
  It only runs airborne, with innovation gating, and its output is clamped to a band around
  the seed so one bad parameter cannot run it away.

Conventions: SI; thrust >= 0 along -z_FRD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["HoverThrustEstimator", "HoverThrustMap"]


@dataclass
class HoverThrustMap:
    """Linear newtons -> normalised thrust through the hover point."""

    hover_thrust_n: float
    hover_norm: float = 0.5
    norm_min: float = 0.0
    norm_max: float = 1.0

    def __post_init__(self) -> None:
        if not (self.hover_thrust_n > 0 and math.isfinite(self.hover_thrust_n)):
            raise ValueError(f"hover_thrust_n = {self.hover_thrust_n!r}: must be > 0")
        self.set_hover_norm(self.hover_norm)

    def set_hover_norm(self, u: float) -> None:
        if not (0.05 <= u <= 0.95 and math.isfinite(u)):
            raise ValueError(f"hover thrust {u!r}: allowed [0.05, 0.95] (normalised)")
        self.hover_norm = float(u)

    def to_norm(self, thrust_n: float) -> float:
        """Newtons -> 0..1 (clamped; non-finite -> hover)."""
        if not math.isfinite(thrust_n):
            return self.hover_norm
        u = self.hover_norm * thrust_n / self.hover_thrust_n
        return min(max(u, self.norm_min), self.norm_max)

    def to_newtons(self, u: float) -> float:
        return u * self.hover_thrust_n / self.hover_norm


class HoverThrustEstimator:
    """Online estimate of the normalised hover thrust from thrust commands and the IMU.

    Parameters
    ----------
    seed : initial estimate (the autopilot's hover-thrust parameter).
    gravity_m_s2 : local gravity.
    tau_s : lag from command to achieved thrust (motors + the autopilot's filters).
    process_std_per_s : random-walk std of the hover thrust (battery sag, payload).
    meas_std_m_s2 : specific-force noise (vibration), per sample.
    band : the estimate stays within ``seed * [1 - band, 1 + band]``.
    gate_sigma : innovations beyond this many sigma are rejected (bumps, ground contact).
    """

    def __init__(
        self,
        seed: float,
        *,
        gravity_m_s2: float = 9.80665,
        tau_s: float = 0.05,
        process_std_per_s: float = 0.01,
        meas_std_m_s2: float = 1.5,
        init_std: float = 0.05,
        band: float = 0.4,
        gate_sigma: float = 4.0,
    ) -> None:
        if not 0.05 <= seed <= 0.95:
            raise ValueError(f"hover thrust seed {seed!r}: allowed [0.05, 0.95]")
        self.seed = float(seed)
        self.g = gravity_m_s2
        self.tau_s = tau_s
        self.q_per_s = process_std_per_s**2
        self.r = meas_std_m_s2**2
        self.init_var = init_std**2
        self.band = band
        self.gate = gate_sigma
        self.reset()

    def reset(self) -> None:
        self.h = self.seed
        self.var = self.init_var
        self._u_eff: float | None = None
        self._t_last: float | None = None
        self._t_meas: float | None = None
        self.accepted = 0
        self.rejected = 0

    @property
    def std(self) -> float:
        return math.sqrt(self.var)

    def command(self, u: float, t_s: float) -> None:
        """The normalised thrust sent at ``t_s`` (advances the actuator-lag model)."""
        if self._u_eff is None or self._t_last is None:
            self._u_eff, self._t_last = u, t_s
            return
        dt = min(max(t_s - self._t_last, 0.0), 0.5)
        a = 1.0 - math.exp(-dt / self.tau_s) if self.tau_s > 0 else 1.0
        self._u_eff += a * (u - self._u_eff)
        self._t_last = t_s

    def update(self, specific_force_up_m_s2: float, t_s: float, *, airborne: bool) -> bool:
        """Fuse one measurement of ``-f_z`` (body, m/s^2). Returns True when accepted."""
        u = self._u_eff
        if not airborne or u is None or u < 0.05 or not math.isfinite(specific_force_up_m_s2):
            return False
        # The variance grows per second of autopilot time, not per sample, so the filter's
        # bandwidth does not depend on the IMU stream rate.
        if self._t_meas is not None:
            self.var += self.q_per_s * min(max(t_s - self._t_meas, 0.0), 1.0)
        self._t_meas = t_s
        h = self.h
        pred = self.g * u / h
        jac = -self.g * u / (h * h)
        s = jac * jac * self.var + self.r
        innov = specific_force_up_m_s2 - pred
        if innov * innov > self.gate * self.gate * s:
            self.rejected += 1
            return False
        k = self.var * jac / s
        self.h = h + k * innov
        self.var = (1.0 - k * jac) * self.var
        lo, hi = self.seed * (1 - self.band), self.seed * (1 + self.band)
        self.h = min(max(self.h, max(lo, 0.05)), min(hi, 0.95))
        self.accepted += 1
        return True
