"""The comparison's scenario file: `ScenarioConfig`, loaded from ``configs/scenarios/*.toml``.

Owns the schema of a scenario (helix, start variants, wind layers, torque pulses, metrics
settings), its validation and `load_scenario` (a name in ``configs/scenarios`` or a path).
What a scenario builds from this (reference, wind, disturbance, events) is
`hmmpc_offboard.evaluation.scenario_build`.

Robustness: ``mass_scale`` / ``inertia_scale`` (arguments of the comparison, not of the
file) scale the flown plant only; controllers are always designed on the nominal vehicle.

Conventions: NED/FRD, SI units, simulated time in seconds.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from hmmpc_common import configs
from hmmpc_common.configschema import from_table, load_toml, param
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.evaluation.metrics import MetricsConfig
from hmmpc_offboard.trajectory import Helix

__all__ = [
    "SCENARIO_DIR",
    "VARIANTS",
    "DisturbanceConfig",
    "DrydenLayerConfig",
    "GustLayerConfig",
    "HelixConfig",
    "PulseConfig",
    "ScenarioConfig",
    "StartConfig",
    "VariantsConfig",
    "WindLayersConfig",
    "load_scenario",
    "scenario_path",
]

SCENARIO_DIR = configs.root() / "scenarios"  # the packaged scenarios
VARIANTS = ("clean", "faithful", "faithful_jump")


@dataclasses.dataclass(frozen=True, kw_only=True)
class HelixConfig:
    """``[helix]``: see `hmmpc_offboard.trajectory.Helix`."""

    radius_m: float = param(2.0, lo=0.0, hi=1000.0, unit="m", doc="circle radius about the origin")
    freq_hz: float = param(0.025, lo=0.0, hi=10.0, unit="Hz", doc="turns per second")
    alt_start_m: float = param(5.0, lo=0.0, hi=1000.0, unit="m", doc="altitude at t = 0")
    alt_end_m: float = param(
        25.0, lo=0.0, hi=1000.0, unit="m", doc="altitude at t = duration_s (a linear climb)"
    )
    duration_s: float = param(
        100.0,
        lo=0.0,
        lo_open=True,
        hi=3600.0,
        unit="s",
        doc="climb time from alt_start_m to alt_end_m; the reference position holds its end point "
        "after it",
    )
    yaw_from_velocity: bool = param(
        True, doc="yaw along the horizontal velocity; false: yaw 0 (north)"
    )

    def build(self) -> Helix:
        return Helix(
            radius_m=self.radius_m,
            freq_hz=self.freq_hz,
            alt_start_m=self.alt_start_m,
            alt_end_m=self.alt_end_m,
            duration_s=self.duration_s,
            yaw_from_velocity=self.yaw_from_velocity,
        )


@dataclasses.dataclass(frozen=True, kw_only=True)
class StartConfig:
    """``[variants.<name>]``: where and how the run starts."""

    on_ground: bool = param(False, doc="at rest on the ground, rotors stopped")
    pos_ned: tuple[float, ...] | None = param(
        None, lo=-1000.0, hi=1000.0, unit="m", length=3, doc="None: the reference at t = 0"
    )
    start_yaw_rad: float | None = param(
        None, lo=-math.pi, hi=math.pi, unit="rad", doc="None: the reference yaw at t = 0"
    )
    takeoff_s: float = param(0.0, lo=0.0, hi=600.0, unit="s", doc="0: the helix from t = 0")

    def validate(self) -> None:
        if self.takeoff_s > 0.0 and self.pos_ned is None:
            raise ConfigError(f"takeoff_s = {self.takeoff_s!r}: needs pos_ned (the start)")


@dataclasses.dataclass(frozen=True, kw_only=True)
class VariantsConfig:
    """``[variants]``: the start variants of docs/paper-notes.md#benchmark-scenario."""

    clean: StartConfig = dataclasses.field(default_factory=StartConfig)
    faithful: StartConfig = dataclasses.field(default_factory=StartConfig)
    # The paper's probable set-up: on the ground, the reference jumps to the helix at t = 0.
    faithful_jump: StartConfig = dataclasses.field(default_factory=StartConfig)


@dataclasses.dataclass(frozen=True, kw_only=True)
class DrydenLayerConfig:
    """``[wind.dryden]``: fixed-parameter Dryden layer (fixed so the wind is the same for
    every controller)."""

    enabled: bool = param(
        True, doc="false: no Dryden layer (a wind_w20_m_s sweep turns it back on)"
    )
    w20_m_s: float = param(
        lo=0.0, hi=60.0, unit="m/s", doc="sets the intensities, sigma_w = 0.1 W20"
    )
    altitude_m: float = param(
        lo=0.0,
        hi=304.8,
        unit="m",
        doc="fixed altitude of the Dryden scales, not the flown one (same wind for every "
        "controller)",
    )
    airspeed_m_s: float = param(
        lo=0.0,
        lo_open=True,
        hi=200.0,
        unit="m/s",
        doc="fixed airspeed V of the Dryden scales (Taylor's frozen field), not the flown one",
    )
    dt_s: float = param(
        0.01,
        lo=0.0,
        lo_open=True,
        hi=1.0,
        unit="s",
        doc="the filter's sample time; the output is held between samples",
    )
    direction_from_deg: float = param(
        0.0,
        lo=-360.0,
        hi=360.0,
        unit="deg",
        doc="mean-wind from-direction that orients the u axis, clockwise from north",
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class GustLayerConfig:
    """``[[wind.gusts]]``: a full 1-cosine gust timed by its peak."""

    enabled: bool = param(True, doc="false: neither flown nor a settle event")
    t_peak_s: float = param(
        lo=0.0,
        hi=3600.0,
        unit="s",
        doc="time of the peak; the gust starts rise_time_s earlier (its event onset)",
    )
    peak_m_s: float = param(
        lo=0.0, hi=60.0, unit="m/s", doc="peak gust speed (a gust_scale sweep multiplies it)"
    )
    rise_time_s: float = param(
        lo=0.0,
        lo_open=True,
        hi=600.0,
        unit="s",
        doc="onset to peak; a full 1-cosine, back to zero 2 rise_time_s after the onset",
    )
    direction_ned: tuple[float, ...] = param(
        lo=-1e3, hi=1e3, length=3, doc="gust direction, NED, normalised on load"
    )

    @property
    def t_start_s(self) -> float:
        return self.t_peak_s - self.rise_time_s

    def validate(self) -> None:
        if self.t_start_s < 0.0:
            raise ConfigError(
                f"t_peak_s = {self.t_peak_s!r}: must be >= rise_time_s = {self.rise_time_s!r}"
                " (the gust would start before the run)"
            )
        if not any(self.direction_ned):
            raise ConfigError(f"direction_ned = {list(self.direction_ned)!r}: must be non-zero")


@dataclasses.dataclass(frozen=True, kw_only=True)
class WindLayersConfig:
    """``[wind]``: each layer switchable with ``enabled``."""

    dryden: DrydenLayerConfig | None = dataclasses.field(default=None)
    gusts: tuple[GustLayerConfig, ...] = param(())


@dataclasses.dataclass(frozen=True, kw_only=True)
class PulseConfig:
    """``[[disturbance.pulses]]``: a rectangular body-torque pulse."""

    enabled: bool = param(True, doc="false: this pulse is neither flown nor a settle event")
    t_start_s: float = param(lo=0.0, hi=3600.0, unit="s", doc="onset (a settle event)")
    duration_s: float = param(
        lo=0.0, lo_open=True, hi=600.0, unit="s", doc="length of the rectangle"
    )
    tau_frd_nm: tuple[float, ...] = param(
        lo=-100.0,
        hi=100.0,
        unit="N m",
        length=3,
        doc="body torque added during the pulse, FRD (a pulse_scale sweep multiplies it)",
    )


@dataclasses.dataclass(frozen=True, kw_only=True)
class DisturbanceConfig:
    """``[disturbance]``: torque pulses, switchable as a whole and one by one."""

    enabled: bool = param(True, doc="false: no pulse is flown (nor a settle event)")
    pulses: tuple[PulseConfig, ...] = param(())


@dataclasses.dataclass(frozen=True, kw_only=True)
class ScenarioConfig:
    """A comparison scenario file (``configs/scenarios/paper.toml`` documents each key)."""

    name: str = param("paper", doc="shown in plot titles and the results' name")
    vehicle: str = param(doc="vehicle TOML, relative to the repository root (or absolute)")
    duration_s: float = param(
        100.0,
        lo=0.0,
        lo_open=True,
        hi=3600.0,
        unit="s",
        doc="simulated time per run; `hmmpc compare --duration-s` or a campaign's duration_s "
        "overrides it",
    )
    plant_dt_s: float = param(0.001, lo=1e-5, hi=0.1, unit="s", doc="RK4 plant step")
    control_dt_s: float = param(
        0.004,
        lo=1e-5,
        hi=0.1,
        unit="s",
        doc="the cascade's call period (wind sampled and held at it); a whole multiple of "
        "plant_dt_s",
    )
    variant: str = param(
        "clean",
        choices=VARIANTS,
        doc="the start variant flown unless `hmmpc compare --variant` or a campaign's variant "
        "says otherwise",
    )
    helix: HelixConfig = dataclasses.field(default_factory=HelixConfig)
    variants: VariantsConfig = dataclasses.field(default_factory=VariantsConfig)
    wind: WindLayersConfig = dataclasses.field(default_factory=WindLayersConfig)
    disturbance: DisturbanceConfig = dataclasses.field(default_factory=DisturbanceConfig)
    metrics: MetricsConfig = dataclasses.field(default_factory=MetricsConfig)
    source: str = param("", doc="file it was loaded from (set by load_scenario)")

    def validate(self) -> None:
        ratio = self.control_dt_s / self.plant_dt_s
        if ratio < 1.0 - 1e-9 or abs(ratio - round(ratio)) > 1e-9:
            raise ConfigError(
                f"control_dt_s = {self.control_dt_s!r}: must be an integer multiple of "
                f"plant_dt_s = {self.plant_dt_s!r}"
            )
        for name in VARIANTS:
            start: StartConfig = getattr(self.variants, name)
            if start.takeoff_s >= self.duration_s:
                raise ConfigError(
                    f"variants.{name}.takeoff_s = {start.takeoff_s!r}: must be below "
                    f"duration_s = {self.duration_s!r}"
                )

    def start(self, variant: str | None = None) -> StartConfig:
        v = self.variant if variant is None else variant
        if v not in VARIANTS:
            raise ConfigError(f"variant = {v!r}: allowed {', '.join(VARIANTS)}")
        return getattr(self.variants, v)

    def vehicle_path(self) -> Path:
        """The vehicle file (`hmmpc_common.configs.resolve`): an existing path (relative to
        the working directory, then to the scenario file's folder), else the packaged file
        ``configs/vehicles/NAME.toml`` names, so a scenario works installed as in a
        checkout."""
        base = Path(self.source).parent if self.source else None
        try:
            return configs.resolve(self.vehicle, "vehicles", base=base)
        except ConfigError as exc:
            raise ConfigError(f"{self.source or 'scenario'}: vehicle = {exc}") from None


def scenario_path(name_or_path: str | Path) -> Path:
    """A scenario name in ``configs/scenarios`` or a path to a TOML file
    (`hmmpc_common.configs.resolve`)."""
    return configs.resolve(name_or_path, "scenarios")


def load_scenario(name_or_path: str | Path = "paper") -> ScenarioConfig:
    """Load and validate a scenario; errors name the file and the key."""
    path = scenario_path(name_or_path)
    table = load_toml(path)
    table.setdefault("source", str(path))
    try:
        return from_table(ScenarioConfig, table)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
