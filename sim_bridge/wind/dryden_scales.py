"""Dryden turbulence scales and spectra: MIL-HDBK-1797 low altitude, metre forms.

Owns `DrydenParams` (intensities, length scales and the one-sided PSDs at one (h, V)
operating point) and `dryden_params`, which computes them:

``L_u = h / (0.177 + 0.0027001 h)^1.2``, ``L_v = L_u / 2``, ``L_w = h / 2``,
``sigma_w = 0.1 W20``, ``sigma_u = sigma_v = sigma_w / (0.177 + 0.0027001 h)^0.4``, with h
clipped to [3.048 m, 304.8 m] (10 ft keeps L_w from vanishing near the ground, 1000 ft is
the top of the low-altitude model). H_u is first order, H_v and H_w second order with a
zero; their spectral factors and discretisation: `sim_bridge.wind.dryden_filters`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from sim_bridge.wind.protocol import FT_M

DRYDEN_MIN_ALTITUDE_M = 10.0 * FT_M
DRYDEN_MAX_ALTITUDE_M = 1000.0 * FT_M


@dataclasses.dataclass(frozen=True)
class DrydenParams:
    """Dryden intensities, length scales and spectra at one (h, V) operating point."""

    w20_m_s: float
    altitude_m: float  #: altitude actually used (after clipping / bucketing), m
    airspeed_m_s: float  #: airspeed V used for the time scales L / V, m/s
    L_u_m: float
    L_v_m: float
    L_w_m: float
    sigma_u_m_s: float
    sigma_v_m_s: float
    sigma_w_m_s: float

    @staticmethod
    def _psd_first(omega: Any, sigma: float, length: float, v: float) -> np.ndarray:
        x = length * np.asarray(omega, dtype=float) / v
        return (2.0 * sigma**2 * length / (math.pi * v)) / (1.0 + x * x)

    @staticmethod
    def _psd_second(omega: Any, sigma: float, length: float, v: float) -> np.ndarray:
        x2 = (length * np.asarray(omega, dtype=float) / v) ** 2
        return (2.0 * sigma**2 * length / (math.pi * v)) * (1.0 + 12.0 * x2) / (1.0 + 4.0 * x2) ** 2

    def psd_u(self, omega: Any) -> np.ndarray:
        """One-sided longitudinal PSD, (m/s)^2/(rad/s); integral over 0..inf = sigma_u^2."""
        return self._psd_first(omega, self.sigma_u_m_s, self.L_u_m, self.airspeed_m_s)

    def psd_v(self, omega: Any) -> np.ndarray:
        """One-sided lateral PSD, (m/s)^2/(rad/s); integral over 0..inf = sigma_v^2."""
        return self._psd_second(omega, self.sigma_v_m_s, self.L_v_m, self.airspeed_m_s)

    def psd_w(self, omega: Any) -> np.ndarray:
        """One-sided vertical PSD, (m/s)^2/(rad/s); integral over 0..inf = sigma_w^2."""
        return self._psd_second(omega, self.sigma_w_m_s, self.L_w_m, self.airspeed_m_s)

    def as_dict(self) -> dict[str, Any]:
        """Per-axis sigma and length scale plus the operating point, JSON-ready."""
        return {
            "w20_m_s": self.w20_m_s,
            "altitude_m": self.altitude_m,
            "airspeed_m_s": self.airspeed_m_s,
            "u": {"sigma_m_s": self.sigma_u_m_s, "L_m": self.L_u_m},
            "v": {"sigma_m_s": self.sigma_v_m_s, "L_m": self.L_v_m},
            "w": {"sigma_m_s": self.sigma_w_m_s, "L_m": self.L_w_m},
        }


def dryden_params(
    w20_m_s: float,
    altitude_m: float,
    airspeed_m_s: float,
    *,
    min_altitude_m: float = DRYDEN_MIN_ALTITUDE_M,
    max_altitude_m: float = DRYDEN_MAX_ALTITUDE_M,
) -> DrydenParams:
    """MIL-HDBK-1797 low-altitude Dryden parameters (metre forms).

    Parameters
    ----------
    w20_m_s : float
        Mean wind speed at 6.096 m (15 / 30 / 45 kt = light / moderate / severe).
    altitude_m : float
        Altitude above ground, m; clipped to [min_altitude_m, max_altitude_m].
    airspeed_m_s : float
        Airspeed V > 0 that converts length scales to time scales.

    Returns
    -------
    DrydenParams
    """
    h = min(max(float(altitude_m), min_altitude_m), max_altitude_m)
    d = 0.177 + 0.0027001 * h
    l_u = h / d**1.2
    sigma_w = 0.1 * w20_m_s
    sigma_u = sigma_w / d**0.4
    return DrydenParams(
        w20_m_s=float(w20_m_s),
        altitude_m=h,
        airspeed_m_s=float(airspeed_m_s),
        L_u_m=l_u,
        L_v_m=0.5 * l_u,
        L_w_m=0.5 * h,
        sigma_u_m_s=sigma_u,
        sigma_v_m_s=sigma_u,
        sigma_w_m_s=sigma_w,
    )
