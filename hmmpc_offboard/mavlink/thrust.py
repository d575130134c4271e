"""Collective thrust in newtons -> the normalised 0..1 value SET_ATTITUDE_TARGET carries.

Owns the map and its online refinement. This is the most reported failure of public
offboard controllers (steady altitude errors, "flies away upward"), so it is explicit:

- `HoverThrustMap`: ``u = u_hover * T / T_hover``, clamped to ``[u_min, u_max]``. PX4's own
  multicopter position controller uses the same linear map around MPC_THR_HOVER (its
  THR_MDL_FAC curve sits *below* the normalised thrust, inside the mixer), and ArduPilot
  with GUID_OPTIONS bit 3 treats thrust the same way around MOT_THST_HOVER. ``T_hover`` is
  the controller model's ``m g``; ``u_hover`` is seeded from the autopilot's parameter.
  With ``max_thrust_n`` set, the bound is physical: a command never exceeds the
  controller's maximum thrust in newtons mapped through the *current* hover point (and
  never ``norm_max``), whatever the estimator below has made of that hover point.
- `HoverThrustEstimator`: a one-state Kalman filter on ``u_hover`` in the spirit of PX4's
  ``mc_hover_thrust_estimator``. Measurement: the specific force along body -z (IMU
  ``-zacc``, m/s^2), which for a thrust-only body force equals ``g u / u_hover`` once the
  commanded thrust ``u`` has reached the rotors (a first-order lag ``tau_s`` models that,
  plus, once known, the link's command delay: `set_command_delay`). It only runs
  airborne, with innovation gating; its output moves at most ``max_rate_per_s`` per second
  of autopilot time and stays in a band around the seed (``seed * band``, within
  ``limits``), so neither a bad parameter nor a delayed link (commands and IMU samples
  misaligned: a 57600-baud radio ran an unbounded estimate from 0.574 to 0.787 in 2 s)
  can run it away.

Time bases: ``command(u, t_s)`` and ``update(f, t_s)`` take seconds on one clock, the
autopilot's (the runner's tick time and the IMU sample time). Conventions: SI; thrust >= 0
along -z_FRD.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass

__all__ = ["HoverThrustEstimator", "HoverThrustMap"]

# The hover thrust the map accepts (normalised). The estimator's `limits` sit inside it.
_HOVER_RANGE = (0.05, 0.95)


@dataclass
class HoverThrustMap:
    """Linear newtons -> normalised thrust through the hover point.

    ``max_thrust_n`` (optional): the controller's maximum thrust. With it, `to_norm` clips
    the newtons to it before mapping, so the normalised command never exceeds
    ``hover_norm * max_thrust_n / hover_thrust_n`` (nor ``norm_max``).
    """

    hover_thrust_n: float
    hover_norm: float = 0.5
    norm_min: float = 0.0
    norm_max: float = 1.0
    max_thrust_n: float | None = None

    def __post_init__(self) -> None:
        if not (self.hover_thrust_n > 0 and math.isfinite(self.hover_thrust_n)):
            raise ValueError(f"hover_thrust_n = {self.hover_thrust_n!r}: must be > 0")
        if not (0.0 <= self.norm_min < self.norm_max <= 1.0):
            raise ValueError(
                f"norm_min, norm_max = {self.norm_min!r}, {self.norm_max!r}: need "
                "0 <= norm_min < norm_max <= 1"
            )
        if self.max_thrust_n is not None and not (
            self.max_thrust_n > 0 and math.isfinite(self.max_thrust_n)
        ):
            raise ValueError(f"max_thrust_n = {self.max_thrust_n!r}: must be > 0 (or None)")
        self.set_hover_norm(self.hover_norm)

    def set_hover_norm(self, u: float) -> None:
        lo, hi = _HOVER_RANGE
        if not (lo <= u <= hi and math.isfinite(u)):
            raise ValueError(f"hover thrust {u!r}: allowed [{lo}, {hi}] (normalised)")
        self.hover_norm = float(u)

    @property
    def max_norm(self) -> float:
        """The largest normalised value `to_norm` returns with the current hover point."""
        if self.max_thrust_n is None:
            return self.norm_max
        u = self.hover_norm * self.max_thrust_n / self.hover_thrust_n
        return min(max(u, self.norm_min), self.norm_max)

    def to_norm(self, thrust_n: float) -> float:
        """Newtons -> 0..1 (clamped to ``[norm_min, max_norm]``; non-finite -> hover)."""
        if not math.isfinite(thrust_n):
            return min(self.hover_norm, self.max_norm)
        if self.max_thrust_n is not None:
            thrust_n = min(thrust_n, self.max_thrust_n)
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
    init_std : initial std of the estimate.
    band : the estimate stays within ``seed * band`` (a ``(lo, hi)`` pair of factors; a
        single number ``b`` means ``(1 - b, 1 + b)``), and within ``limits``.
    gate_sigma : innovations beyond this many sigma are rejected (bumps, ground contact).
    max_rate_per_s : the estimate moves at most this much (normalised thrust) per second
        of measurement time (``inf``: no limit).
    limits : absolute bounds of the estimate (normalised), inside [0.05, 0.95].
    command_delay_s : the delay from a command's time stamp to its arrival at the
        autopilot, in the time base of ``t_s`` (None: measurements are paired with the
        newest command, the behaviour without a measured link delay). `set_command_delay`
        changes it (e.g. to the measured round trip).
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
        band: float | tuple[float, float] = (0.7, 1.4),
        gate_sigma: float = 4.0,
        max_rate_per_s: float = 0.05,
        limits: tuple[float, float] = (0.1, 0.9),
        command_delay_s: float | None = None,
    ) -> None:
        if not _HOVER_RANGE[0] <= seed <= _HOVER_RANGE[1]:
            raise ValueError(f"hover thrust seed {seed!r}: allowed {list(_HOVER_RANGE)}")
        if isinstance(band, tuple):
            f_lo, f_hi = float(band[0]), float(band[1])
        else:
            f_lo, f_hi = max(1.0 - float(band), 0.0), 1.0 + float(band)
        if not 0.0 <= f_lo <= 1.0 <= f_hi:
            raise ValueError(f"band {band!r}: need factors lo <= 1 <= hi, lo >= 0")
        l_lo, l_hi = float(limits[0]), float(limits[1])
        if not _HOVER_RANGE[0] <= l_lo < l_hi <= _HOVER_RANGE[1]:
            raise ValueError(
                f"limits {limits!r}: need {_HOVER_RANGE[0]} <= lo < hi <= {_HOVER_RANGE[1]}"
            )
        if not max_rate_per_s > 0:
            raise ValueError(f"max_rate_per_s = {max_rate_per_s!r}: must be > 0 (inf: none)")
        self.seed = float(seed)
        self.g = gravity_m_s2
        self.tau_s = tau_s
        self.q_per_s = process_std_per_s**2
        self.r = meas_std_m_s2**2
        self.init_var = init_std**2
        self.band = (f_lo, f_hi)
        self.gate = gate_sigma
        self.max_rate_per_s = float(max_rate_per_s)
        # The estimate's bounds: the band around the seed, inside the absolute limits. A
        # seed outside the limits keeps its own value reachable (the band still holds).
        self.h_min = min(max(self.seed * f_lo, l_lo), self.seed)
        self.h_max = max(min(self.seed * f_hi, l_hi), self.seed)
        self.command_delay_s = command_delay_s
        self.reset()

    def reset(self) -> None:
        self.h = self.seed
        self.var = self.init_var
        self._u_eff: float | None = None
        self._t_last: float | None = None
        self._t_meas: float | None = None
        self._t_accept: float | None = None
        # (t_s, achieved thrust) after each command, for a delayed pairing.
        self._hist_t: list[float] = []
        self._hist_u: list[float] = []
        self.accepted = 0
        self.rejected = 0
        self.rate_limited = 0  # accepted updates the rate limit clipped
        self.bounded = 0  # accepted updates the band clipped

    @property
    def std(self) -> float:
        return math.sqrt(self.var)

    def set_command_delay(self, delay_s: float | None) -> None:
        """Pair each measurement with the command of ``delay_s`` earlier (None: the newest)."""
        if delay_s is not None and not (delay_s >= 0 and math.isfinite(delay_s)):
            raise ValueError(f"command delay {delay_s!r} s: must be >= 0 (or None)")
        self.command_delay_s = delay_s

    def command(self, u: float, t_s: float) -> None:
        """The normalised thrust sent at ``t_s`` (advances the actuator-lag model)."""
        if self._u_eff is None or self._t_last is None:
            self._u_eff, self._t_last = u, t_s
        else:
            dt = min(max(t_s - self._t_last, 0.0), 0.5)
            a = 1.0 - math.exp(-dt / self.tau_s) if self.tau_s > 0 else 1.0
            self._u_eff += a * (u - self._u_eff)
            self._t_last = t_s
        self._remember(t_s, self._u_eff)

    def _remember(self, t_s: float, u: float) -> None:
        if self._hist_t and t_s < self._hist_t[-1]:
            self._hist_t.clear()  # the time base went back (a reboot): start again
            self._hist_u.clear()
        self._hist_t.append(t_s)
        self._hist_u.append(u)
        # Keep about 3 s of history beyond the delay (and a bounded number of entries).
        horizon = 3.0 + (self.command_delay_s or 0.0)
        drop = bisect.bisect_left(self._hist_t, t_s - horizon)
        if drop > 0 or len(self._hist_t) > 4096:
            drop = max(drop, len(self._hist_t) - 4096)
            del self._hist_t[:drop], self._hist_u[:drop]

    def _thrust_at(self, t_s: float) -> float | None:
        """The achieved-thrust model at the measurement time ``t_s``."""
        if self.command_delay_s is None:
            return self._u_eff
        if not self._hist_t:
            return None
        i = bisect.bisect_right(self._hist_t, t_s - self.command_delay_s) - 1
        if i < 0:
            return None  # older than anything commanded: nothing to pair it with
        return self._hist_u[i]

    def update(self, specific_force_up_m_s2: float, t_s: float, *, airborne: bool) -> bool:
        """Fuse one measurement of ``-f_z`` (body, m/s^2). Returns True when accepted."""
        u = self._thrust_at(t_s)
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
        h_new = h + k * innov
        self.var = (1.0 - k * jac) * self.var
        # Rate limit, per second of measurement time since the last accepted update (the
        # first one may move a step of 0.1 s: a stream that starts is not a licence to jump).
        dt = 0.1 if self._t_accept is None else min(max(t_s - self._t_accept, 0.0), 1.0)
        self._t_accept = t_s
        step = self.max_rate_per_s * dt
        if h_new > h + step or h_new < h - step:
            h_new = min(max(h_new, h - step), h + step)
            self.rate_limited += 1
        if h_new > self.h_max or h_new < self.h_min:
            h_new = min(max(h_new, self.h_min), self.h_max)
            self.bounded += 1
        self.h = h_new
        self.accepted += 1
        return True
