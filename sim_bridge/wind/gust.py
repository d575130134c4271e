"""The discrete-gust layer: `OneMinusCosineGust` (MIL-F-8785C 1-cosine, timed in seconds)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sim_bridge.wind.protocol import _frozen


class OneMinusCosineGust:
    """MIL-F-8785C 1-cosine discrete gust, timed in seconds.

    ``v(t) = (peak / 2) (1 - cos(pi (t - t_start) / rise_time))`` along ``direction_ned``.
    Shape ``"full"`` rises and falls back over 2 rise_time (peak at t_start + rise_time,
    zero from t_start + 2 rise_time); ``"rise_hold"`` is the MIL-F-8785C step-like form that
    holds the peak after t_start + rise_time. The spec writes the rise as a distance d_m
    flown at airspeed V; here rise_time = d_m / V is given directly.

    Parameters
    ----------
    t_start_s : float
        Gust onset, s; zero before.
    peak_m_s : float
        Peak gust speed v_m, m/s.
    direction_ned : array_like
        Direction of the gust velocity in NED (normalised here; must be non-zero).
    rise_time_s : float
        Time from onset to peak, s (> 0).
    shape : {"full", "rise_hold"}
    """

    def __init__(
        self,
        t_start_s: float,
        peak_m_s: float,
        direction_ned: Sequence[float] | np.ndarray,
        rise_time_s: float,
        shape: str = "full",
    ) -> None:
        d = np.asarray(direction_ned, dtype=float).reshape(3)
        norm = float(np.linalg.norm(d))
        if not (math.isfinite(norm) and norm > 0.0):
            raise ValueError(f"direction_ned = {list(d)}: must be a finite non-zero vector")
        if not (math.isfinite(rise_time_s) and rise_time_s > 0.0):
            raise ValueError(f"rise_time_s = {rise_time_s!r}: must be > 0")
        if shape not in ("full", "rise_hold"):
            raise ValueError(f"shape = {shape!r}: allowed 'full', 'rise_hold'")
        self.t_start_s = float(t_start_s)
        self.peak_m_s = float(peak_m_s)
        self.rise_time_s = float(rise_time_s)
        self.shape = shape
        self.unit_ned = _frozen(d / norm)
        self.t_peak_s = self.t_start_s + self.rise_time_s
        self.t_end_s = self.t_start_s + 2.0 * self.rise_time_s if shape == "full" else math.inf
        self._zero = _frozen(np.zeros(3))
        self._peak = _frozen(self.peak_m_s * self.unit_ned)
        self.hold_until_s = -math.inf  # see `WindModel`; set by `wind_ned`

    def magnitude(self, t_s: float) -> float:
        """Gust speed along ``unit_ned`` at time ``t_s``, m/s."""
        if t_s <= self.t_start_s or t_s >= self.t_end_s:
            return 0.0
        if self.shape == "rise_hold" and t_s >= self.t_peak_s:
            return self.peak_m_s
        return (
            0.5
            * self.peak_m_s
            * (1.0 - math.cos(math.pi * (t_s - self.t_start_s) / self.rise_time_s))
        )

    def reset(self, rng: np.random.Generator) -> None:
        """Deterministic layer: nothing to draw."""
        self.hold_until_s = -math.inf

    def wind_ned(self, t_s: float, pos_ned: np.ndarray, vel_ned: np.ndarray) -> np.ndarray:
        """Gust velocity in NED (m/s)."""
        # hold_until_s: zero up to the onset, then zero (or the held peak) for good.
        if t_s <= self.t_start_s:
            self.hold_until_s = self.t_start_s
            return self._zero
        if t_s >= self.t_end_s:
            self.hold_until_s = math.inf
            return self._zero
        if self.shape == "rise_hold" and t_s >= self.t_peak_s:
            self.hold_until_s = math.inf
            return self._peak
        self.hold_until_s = -math.inf
        return _frozen(self.magnitude(t_s) * self.unit_ned)
