"""Bridge profiles: what makes the bundled SITL behave like one particular real autopilot.

Owns `BridgeProfile` (a ``configs/bridge/*.toml`` file, validated at load: a wrong value
names its key and the allowed range) and `load_bridge_profile`, which turns one into a
`BridgeConfig`. A profile holds what was read off a real SITL's source or measured on its
recordings: IMU noise (armed and idle), the rate low-pass, the estimator's position error
(magnitude and correlation time, against the SITL's ground truth), the autopilot's loop rate
and the SITL's physics rate, and autopilot parameters the bridge models (``[params]``: the
rate loop's gains and filters). Without a profile the bridge runs its clean defaults.

Units SI; FRD body axes, NED world axes.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from hmmpc_common.configschema import from_table, load_toml, param
from hmmpc_common.errors import ConfigError
from sim_bridge.bridge_config import BridgeConfig
from sim_bridge.personality import DEFAULT as DEFAULT_PERSONALITY
from sim_bridge.personality import NAMES as PERSONALITIES
from sim_bridge.personality import resolve as resolve_personality
from sim_bridge.sensors import SensorConfig

__all__ = ["BridgeProfile", "ProfileSensors", "load_bridge_profile"]

_V3 = {"length": 3}


@dataclass(frozen=True, kw_only=True)
class ProfileSensors:
    """The IMU and estimator model (`sim_bridge.sensors.SensorConfig`), per axis."""

    gyro_noise_rad_s: tuple[float, ...] = param(
        (0.003,) * 3,
        lo=0.0,
        hi=1.0,
        unit="rad/s",
        **_V3,
        doc="white noise per sample on the gyro and the estimate's body rates, armed, per FRD axis",
    )
    gyro_noise_idle_rad_s: float | None = param(
        None,
        lo=0.0,
        hi=1.0,
        unit="rad/s",
        doc="the estimate's body-rate noise while disarmed; unset: as armed",
    )
    gyro_cutoff_hz: float = param(0.0, lo=0.0, hi=120.0, unit="Hz", doc="0: no low-pass")
    accel_noise_m_s2: float = param(
        0.03,
        lo=0.0,
        hi=10.0,
        unit="m/s^2",
        doc="white accelerometer noise per sample (HIGHRES_IMU)",
    )
    pos_error_m: tuple[float, ...] = param(
        (0.01,) * 3,
        lo=0.0,
        hi=10.0,
        unit="m",
        **_V3,
        doc="correlated (Gauss-Markov) estimator position error, 1 sigma per axis",
    )
    pos_error_tau_s: float = param(
        1.5,
        lo=0.01,
        hi=600.0,
        unit="s",
        doc="its correlation time; its mean reversion -e / tau is in the velocity error unless "
        "smoothed with pos_error_in_velocity",
    )
    pos_error_smooth_s: tuple[float, ...] = param(
        (0.0,) * 3, lo=0.0, hi=600.0, unit="s", doc="0: none", **_V3
    )
    pos_error_smooth_order: int = param(1, choices=(1, 2), doc="smoothing stages")
    pos_error_in_velocity: bool = param(
        True, doc="smoothed, the position error's rate shows in the velocity (EKF3: yes)"
    )
    pos_noise_m: float = param(
        0.002, lo=0.0, hi=1.0, unit="m", doc="white part of the position error, 1 sigma"
    )
    vel_noise_m_s: float = param(
        0.005, lo=0.0, hi=1.0, unit="m/s", doc="white part of the velocity error, 1 sigma"
    )
    vel_error_m_s: tuple[float, ...] = param(
        (0.0,) * 3,
        lo=0.0,
        hi=10.0,
        unit="m/s",
        **_V3,
        doc="a Gauss-Markov velocity error of its own, independent of the position error, 1 sigma "
        "per axis",
    )
    vel_error_tau_s: tuple[float, ...] = param(
        (4.0,) * 3, lo=0.01, hi=600.0, unit="s", **_V3, doc="its correlation time, per axis"
    )
    vel_error_smooth_s: float = param(
        0.0, lo=0.0, hi=10.0, unit="s", doc="first-order smoothing of that velocity error; 0: none"
    )
    att_error_rad: tuple[float, ...] = param(
        (0.002,) * 3,
        lo=0.0,
        hi=0.2,
        unit="rad",
        **_V3,
        doc="slowly wandering estimator attitude error, 1 sigma per body axis",
    )
    att_error_tau_s: float = param(
        10.0, lo=0.01, hi=600.0, unit="s", doc="its (first-order) correlation time"
    )
    att_error_smooth_s: float = param(0.0, lo=0.0, hi=600.0, unit="s", doc="0: none")
    att_bias_rad: tuple[float, ...] = param(
        (0.0,) * 3,
        lo=-0.2,
        hi=0.2,
        unit="rad",
        **_V3,
        doc="a constant attitude error on top, body-frame rotation vector",
    )
    vel_bias_heading_m_s: tuple[float, ...] = param(
        (0.0,) * 3, lo=-1.0, hi=1.0, unit="m/s", doc="forward, right, down", **_V3
    )
    error_axes: str = param(
        "ned",
        choices=("ned", "heading"),
        doc="axes of the position / velocity errors: ned, or heading (forward, right, down: they "
        "turn with the yaw)",
    )
    latency_s: float = param(
        0.0,
        lo=0.0,
        hi=1.0,
        unit="s",
        doc="the estimate is delayed by this (a slow estimator or telemetry path)",
    )

    def sensor_config(self) -> SensorConfig:
        # Same field names as SensorConfig, which has no validation of its own.
        return SensorConfig(**{f.name: getattr(self, f.name) for f in fields(self)})


@dataclass(frozen=True, kw_only=True)
class BridgeProfile:
    name: str = param("", doc="a label for the reader; nothing reads it")
    personality: str = param(
        DEFAULT_PERSONALITY,
        choices=PERSONALITIES,
        doc="the autopilot the bundled SITL emulates: its loops, dialect, parameters and habits",
    )
    # The autopilot's inner-loop rate and the plant's step rate (`BridgeConfig`'s); the plant
    # rate must be a whole multiple of the loop rate (checked when the config is built).
    control_rate_hz: float = param(
        250.0, lo=50.0, hi=2000.0, unit="Hz", doc="the emulated autopilot's inner-loop rate"
    )
    plant_rate_hz: float = param(
        1000.0,
        lo=50.0,
        hi=10000.0,
        unit="Hz",
        doc="the plant's RK4 step rate; a whole multiple of control_rate_hz",
    )
    sensors: ProfileSensors = field(default_factory=ProfileSensors)
    params: tuple[tuple[str, float], ...] = ()


def _check_param(path: Path, personality: str, name: str, value: float) -> None:
    specs = {s.name: s for s in resolve_personality(personality).param_specs()}
    spec = specs.get(name)
    if spec is None:
        return  # an unknown name: the bridge refuses it when it boots (`SimCore`)
    if spec.is_int and value != int(value):
        raise ConfigError(f"{path}: params.{name} = {value!r}: must be an integer")
    if not spec.lo <= value <= spec.hi:
        unit = f" {spec.unit}" if spec.unit else ""
        raise ConfigError(
            f"{path}: params.{name} = {value!r}: out of range, allowed [{spec.lo:g}, "
            f"{spec.hi:g}]{unit}"
        )


def load_bridge_profile(
    path: str | Path | None, *, seed: int = 0, **overrides: Any
) -> BridgeConfig:
    """The `BridgeConfig` a profile file describes (None: the bridge's defaults); keyword
    arguments override `BridgeConfig` fields (ports, ``initial_yaw_rad``, ...)."""
    if path is None:
        return BridgeConfig(seed=seed, **overrides)
    p = Path(path)
    table = dict(load_toml(p))
    raw_params = table.pop("params", {})
    if not isinstance(raw_params, dict):
        raise ConfigError(f"{p}: params = {raw_params!r}: expected a table of name = number")
    pairs: list[tuple[str, float]] = []
    for name, value in raw_params.items():
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{p}: params.{name} = {value!r}: expected a number")
        pairs.append((str(name), float(value)))
    try:
        prof = from_table(BridgeProfile, table)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None
    for name, value in pairs:
        _check_param(p, prof.personality, name, value)
    known = {f.name for f in fields(BridgeConfig)}
    bad = sorted(set(overrides) - known)
    if bad:
        raise TypeError(f"load_bridge_profile: unknown BridgeConfig field {bad[0]!r}")
    rates = {"control_rate_hz": prof.control_rate_hz, "plant_rate_hz": prof.plant_rate_hz}
    cfg = BridgeConfig(
        personality=prof.personality,
        seed=seed,
        sensors=prof.sensors.sensor_config(),
        params=tuple(pairs),
        **(rates | overrides),
    )
    try:
        cfg.validate()
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from None
    return cfg
