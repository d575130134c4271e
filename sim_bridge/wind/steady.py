"""The mean-wind layer: `SteadyWind`, constant or MIL-F-8785C log-sheared with altitude."""

from __future__ import annotations

import math

import numpy as np

from sim_bridge.wind.protocol import H20_M, _from_unit_ned, _frozen


class SteadyWind:
    """Mean wind of speed W20 at 6.096 m from a fixed direction, optionally sheared.

    With ``shear`` the speed follows the MIL-F-8785C log profile
    ``u(h) = W20 ln(h / z0) / ln(6.096 / z0)``; ``h`` is floored at ``shear_floor_m`` (> z0)
    so the logarithm stays positive near and below the ground. Without shear the wind is
    W20 at every altitude.

    Parameters
    ----------
    w20_m_s : float
        Mean wind speed at 20 ft (6.096 m), m/s, >= 0.
    direction_from_deg : float
        Direction the wind blows FROM, degrees clockwise from north.
    shear : bool
        Follow the log profile instead of a constant speed.
    z0_m : float
        Surface roughness length (0.15 m ~ MIL-F-8785C "Category C" terminal flight phase).
    shear_floor_m : float
        Lowest altitude used in the profile, m; must exceed ``z0_m``.
    """

    def __init__(
        self,
        w20_m_s: float,
        direction_from_deg: float,
        *,
        shear: bool = False,
        z0_m: float = 0.15,
        shear_floor_m: float = 1.0,
    ) -> None:
        if not (math.isfinite(w20_m_s) and w20_m_s >= 0.0):
            raise ValueError(f"w20_m_s = {w20_m_s!r}: must be finite and >= 0")
        if not (z0_m > 0.0 and shear_floor_m > z0_m):
            raise ValueError(f"need 0 < z0_m ({z0_m}) < shear_floor_m ({shear_floor_m})")
        self.w20_m_s = float(w20_m_s)
        self.direction_from_deg = float(direction_from_deg)
        self.shear = bool(shear)
        self.z0_m = float(z0_m)
        self.shear_floor_m = float(shear_floor_m)
        self.to_unit_ned = _frozen(_from_unit_ned(direction_from_deg))
        self.to_n, self.to_e = float(self.to_unit_ned[0]), float(self.to_unit_ned[1])
        self._log_ref = math.log(H20_M / self.z0_m)
        self._const = _frozen(self.w20_m_s * self.to_unit_ned)
        self._h_last = math.nan
        self._out = self._const
        # Without shear the value never changes; with it, it follows the altitude.
        self.hold_until_s = -math.inf if self.shear else math.inf

    def speed_at(self, altitude_m: float) -> float:
        """Mean wind speed (m/s) at altitude ``altitude_m``."""
        if not self.shear:
            return self.w20_m_s
        h = max(altitude_m, self.shear_floor_m)
        return self.w20_m_s * math.log(h / self.z0_m) / self._log_ref

    def mean_ned(self, altitude_m: float) -> np.ndarray:
        """Mean wind velocity in NED (m/s) at altitude ``altitude_m``."""
        return self.speed_at(altitude_m) * self.to_unit_ned

    def reset(self, rng: np.random.Generator) -> None:
        """No randomness; clears the altitude cache."""
        self._h_last = math.nan
        self._out = self._const

    def wind_ned(self, t_s: float, pos_ned: np.ndarray, vel_ned: np.ndarray) -> np.ndarray:
        """Mean wind at the vehicle's altitude (NED, m/s)."""
        if not self.shear:
            return self._const
        h = -float(pos_ned[2])
        if h != self._h_last:  # a hovering vehicle repeats its altitude: skip the log
            self._h_last = h
            self._out = _frozen(self.speed_at(h) * self.to_unit_ned)
        return self._out
