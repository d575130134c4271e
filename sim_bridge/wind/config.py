"""Wind files: the typed TOML config (`WindConfig` and its tables) and the factories
`build_wind` (table or config -> `WindSum`) and `load_wind` (``configs/wind/*.toml``)."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hmmpc_common.configschema import from_table, load_toml, param
from hmmpc_common.errors import ConfigError
from sim_bridge.wind.composite import WindSum
from sim_bridge.wind.dryden import DrydenWind
from sim_bridge.wind.dryden_scales import DRYDEN_MAX_ALTITUDE_M, DRYDEN_MIN_ALTITUDE_M
from sim_bridge.wind.gust import OneMinusCosineGust
from sim_bridge.wind.protocol import WindModel
from sim_bridge.wind.steady import SteadyWind


@dataclasses.dataclass(frozen=True, kw_only=True)
class SteadyConfig:
    """``[steady]``: mean wind, see `SteadyWind`."""

    w20_m_s: float = param(lo=0.0, hi=60.0, unit="m/s", doc="mean wind at 6.096 m")
    direction_from_deg: float = param(
        lo=-360.0, hi=360.0, unit="deg", doc="blowing FROM, clockwise from north"
    )
    shear: bool = param(False, doc="MIL-F-8785C log profile")
    z0_m: float = param(0.15, lo=0.0, lo_open=True, hi=3.0, unit="m", doc="roughness length")
    shear_floor_m: float = param(
        1.0,
        lo=0.0,
        lo_open=True,
        hi=100.0,
        unit="m",
        doc="lowest altitude the log profile uses, so the log stays positive near the ground; "
        "must exceed z0_m",
    )

    def validate(self) -> None:
        if self.shear_floor_m <= self.z0_m:
            raise ConfigError(
                f"steady.shear_floor_m = {self.shear_floor_m!r}: must exceed "
                f"steady.z0_m = {self.z0_m!r}"
            )


@dataclasses.dataclass(frozen=True, kw_only=True)
class DrydenConfig:
    """``[dryden]``: turbulence, see `DrydenWind` (omitted optional keys = follow vehicle)."""

    w20_m_s: float = param(lo=0.0, hi=60.0, unit="m/s", doc="sets sigma_w = 0.1 W20")
    altitude_m: float | None = param(
        None,
        lo=0.0,
        hi=DRYDEN_MAX_ALTITUDE_M,
        unit="m",
        doc="fixed altitude of the Dryden scales; unset: follow the vehicle's altitude in "
        "altitude_bucket_m steps",
    )
    airspeed_m_s: float | None = param(
        None,
        lo=0.0,
        lo_open=True,
        hi=200.0,
        unit="m/s",
        doc="fixed airspeed V of the scales; unset: relative mode, V = max(|v - mean wind|, "
        "airspeed_floor_m_s)",
    )
    dt_s: float = param(
        0.01,
        lo=0.0,
        lo_open=True,
        hi=1.0,
        unit="s",
        doc="the filter's sample time; the output is held between samples",
    )
    direction_from_deg: float | None = param(
        None,
        lo=-360.0,
        hi=360.0,
        unit="deg",
        doc="mean-wind from-direction that orients the u axis; unset: the [steady] layer's, else 0",
    )
    airspeed_floor_m_s: float = param(
        1.0,
        lo=0.0,
        lo_open=True,
        hi=50.0,
        unit="m/s",
        doc="relative mode: lowest V, keeping the time scales L / V finite near hover",
    )
    min_altitude_m: float = param(
        DRYDEN_MIN_ALTITUDE_M,
        lo=0.0,
        lo_open=True,
        hi=DRYDEN_MAX_ALTITUDE_M,
        unit="m",
        doc="lower clip of the altitude in the Dryden scale formulas (10 ft)",
    )
    airspeed_bucket_rel: float = param(
        0.05,
        lo=0.0,
        lo_open=True,
        hi=1.0,
        doc="relative mode: V quantised in steps of this relative size, each step's filters "
        "cached; smaller follows V closer",
    )
    altitude_bucket_m: float = param(
        0.5,
        lo=0.0,
        lo_open=True,
        hi=100.0,
        unit="m",
        doc="following the altitude: it is quantised to this, each step's filters cached; smaller "
        "follows it closer",
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class GustConfig:
    """``[[gusts]]``: one 1-cosine gust, see `OneMinusCosineGust`."""

    t_start_s: float = param(lo=0.0, unit="s", doc="onset: zero before")
    peak_m_s: float = param(lo=0.0, hi=60.0, unit="m/s", doc="peak gust speed")
    direction_ned: tuple[float, ...] = param(length=3, doc="NED, normalised on load")
    rise_time_s: float = param(lo=0.0, lo_open=True, hi=600.0, unit="s", doc="onset to peak")
    shape: str = param(
        "full",
        choices=("full", "rise_hold"),
        doc="full: rises and falls back to zero over 2 rise_time_s; rise_hold: holds the peak "
        "after the rise",
    )

    def validate(self) -> None:
        if not any(self.direction_ned):
            raise ConfigError(f"direction_ned = {list(self.direction_ned)!r}: must be non-zero")


@dataclasses.dataclass(frozen=True, kw_only=True)
class WindConfig:
    """A wind file: optional ``[steady]``, ``[dryden]`` and ``[[gusts]]``; empty = calm."""

    steady: SteadyConfig | None = dataclasses.field(default=None)
    dryden: DrydenConfig | None = dataclasses.field(default=None)
    gusts: tuple[GustConfig, ...] = param(())


def build_wind(table: Mapping[str, Any] | WindConfig) -> WindSum:
    """Build the wind from a TOML table (validated) or a `WindConfig`.

    Layers are named ``"steady"``, ``"dryden"`` and ``"gust[i]"`` (their random streams
    depend on these names, see `WindSum`). The Dryden layer takes its direction and, in
    relative-airspeed mode, the mean wind from the steady layer when there is one.

    Raises
    ------
    ConfigError
        On unknown keys, wrong types or out-of-range values (message names the key).
    """
    cfg = table if isinstance(table, WindConfig) else from_table(WindConfig, dict(table))
    layers: dict[str, WindModel] = {}
    steady = None
    if cfg.steady is not None:
        s = cfg.steady
        steady = SteadyWind(
            s.w20_m_s,
            s.direction_from_deg,
            shear=s.shear,
            z0_m=s.z0_m,
            shear_floor_m=s.shear_floor_m,
        )
        layers["steady"] = steady
    if cfg.dryden is not None:
        d = cfg.dryden
        layers["dryden"] = DrydenWind(
            d.w20_m_s,
            altitude_m=d.altitude_m,
            airspeed_m_s=d.airspeed_m_s,
            dt_s=d.dt_s,
            direction_from_deg=d.direction_from_deg,
            mean_wind=steady,
            airspeed_floor_m_s=d.airspeed_floor_m_s,
            min_altitude_m=d.min_altitude_m,
            airspeed_bucket_rel=d.airspeed_bucket_rel,
            altitude_bucket_m=d.altitude_bucket_m,
        )
    for i, g in enumerate(cfg.gusts):
        layers[f"gust[{i}]"] = OneMinusCosineGust(
            g.t_start_s, g.peak_m_s, g.direction_ned, g.rise_time_s, g.shape
        )
    return WindSum(layers)


def load_wind(path: str | Path) -> WindSum:
    """Load and build a wind file (``configs/wind/*.toml``); errors name the file."""
    table = load_toml(path)
    try:
        return build_wind(table)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
