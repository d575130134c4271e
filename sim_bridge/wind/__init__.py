"""Wind for the bundled simulator: steady mean wind, Dryden turbulence, 1-cosine gusts.

Owns the `WindModel` protocol the plant queries every step, the three layer models
(`SteadyWind`, `DrydenWind`, `OneMinusCosineGust`), their sum (`WindSum`), the typed TOML
config (`WindConfig`) and the factories `build_wind` / `load_wind`. One thing per module:

- `protocol`: `WindModel`, the W20 reference height, from-directions, read-only outputs;
- `steady`: `SteadyWind` (mean wind, optional log shear);
- `dryden_scales`: `DrydenParams` / `dryden_params` (MIL-HDBK-1797 sigmas, lengths, PSDs);
- `dryden_filters`: `DrydenDiscretisation` (the exactly discretised shaping filters);
- `dryden_kernels`: the compiled filter steps (numba);
- `dryden`: `DrydenWind` (sampling on its grid, operating-point buckets);
- `gust`: `OneMinusCosineGust`;
- `composite`: `WindSum`;
- `config`: `WindConfig` and its tables, `build_wind`, `load_wind`.

This package re-exports all of them, so ``from sim_bridge.wind import X`` keeps working;
the altitude clip limits and the compiled kernels (which `sim_bridge.jit` lists by these
names) are re-exported outside ``__all__``, as the single module had them.

Conventions
-----------
- World frame NED (x north, y east, z down); altitude ``h = -pos_ned[2]``, ground at z = 0.
  SI units throughout; every wind velocity is the velocity of the air in NED, m/s.
- Directions in config are meteorological: ``direction_from_deg`` is where the wind blows
  FROM, in degrees clockwise from north (270 = westerly wind, blowing towards +east).
- "W20" is the mean wind speed at 20 ft = 6.096 m, as in MIL-F-8785C / MIL-HDBK-1797.
- Turbulence axes: u along the mean wind (the direction it blows towards), v lateral
  (u rotated +90 deg about down, i.e. to the right), w vertical and positive DOWN, so
  (u, v, w) is right-handed like NED and an updraft is negative w.
- Randomness comes only from the `numpy.random.Generator` handed to ``reset``: the same
  seed and the same query times give the same wind bit for bit.

Dryden model (MIL-HDBK-1797, low altitude, metre forms)
-------------------------------------------------------
The intensities, length scales and spectra: `dryden_scales`. The exact discretisation of
the shaping filters, whose state starts from its stationary distribution (the output
variance is sigma^2 from the first sample, at any ``dt_s``): `dryden_filters`. Sampling,
the output held between internal samples, and Taylor's frozen-field caveat for a hovering
vehicle: `dryden`.
"""

from __future__ import annotations

from sim_bridge.wind.composite import WindSum
from sim_bridge.wind.config import (
    DrydenConfig,
    GustConfig,
    SteadyConfig,
    WindConfig,
    build_wind,
    load_wind,
)
from sim_bridge.wind.dryden import DrydenWind
from sim_bridge.wind.dryden_filters import DrydenDiscretisation
from sim_bridge.wind.dryden_kernels import _dryden_run as _dryden_run
from sim_bridge.wind.dryden_kernels import _dryden_run_last as _dryden_run_last
from sim_bridge.wind.dryden_kernels import _dryden_state_step as _dryden_state_step
from sim_bridge.wind.dryden_scales import DRYDEN_MAX_ALTITUDE_M as DRYDEN_MAX_ALTITUDE_M
from sim_bridge.wind.dryden_scales import DRYDEN_MIN_ALTITUDE_M as DRYDEN_MIN_ALTITUDE_M
from sim_bridge.wind.dryden_scales import DrydenParams, dryden_params
from sim_bridge.wind.gust import OneMinusCosineGust
from sim_bridge.wind.protocol import FT_M, H20_M, WindModel
from sim_bridge.wind.steady import SteadyWind

__all__ = [
    "FT_M",
    "H20_M",
    "DrydenConfig",
    "DrydenDiscretisation",
    "DrydenParams",
    "DrydenWind",
    "GustConfig",
    "OneMinusCosineGust",
    "SteadyConfig",
    "SteadyWind",
    "WindConfig",
    "WindModel",
    "WindSum",
    "build_wind",
    "dryden_params",
    "load_wind",
]
