"""The paper comparison: scenario `paper` flown by several controllers over many seeds.

Owns the scenario config (`ScenarioConfig`, loaded from ``configs/scenarios/*.toml``), the
objects it builds (helix or take-off-then-helix reference, wind layers, torque pulses,
disturbance events), the Monte Carlo runner (controllers x seeds in a process pool), the
statistics (per-seed metrics, median, 95 % interval, paired comparison of a champion
against every other controller) and the report (``metrics.json``, a Table-3-like markdown
table beside the paper's numbers, plots, one seed's CSV per controller).

Common random numbers: run (controller, seed) draws everything from
``numpy.random.default_rng(seed)``, and the scenario's Dryden layer has fixed altitude and
airspeed, so seed s gives every controller the same wind sample path bit for bit (checked:
``crn.ok`` in metrics.json compares SHA-256 digests of the recorded wind). Differences
between controllers on one seed are then due to the controllers, which is what the paired
comparison exploits.

Robustness: ``mass_scale`` / ``inertia_scale`` scale the flown plant only; controllers are
always designed on the nominal vehicle (the mismatch case).

Conventions: NED/FRD, SI units, simulated time in seconds; plots use ENU.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

from hmmpc_common.configschema import from_table, load_toml, param
from hmmpc_common.vehicle import VehicleParams, load_vehicle
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.evaluation.metrics import (
    Event,
    MetricsConfig,
    merge_events,
    run_metrics,
    running_rmse,
)
from hmmpc_offboard.evaluation.simulate import SimResult, TorquePulses
from hmmpc_offboard.frames import quat_from_euler, wrap_pi
from hmmpc_offboard.trajectory import Helix
from hmmpc_offboard.types import Reference
from sim_bridge.wind import DrydenConfig, GustConfig, WindConfig, WindSum, build_wind

__all__ = [
    "PAPER",
    "ScenarioConfig",
    "TakeoffHelix",
    "aggregate",
    "build_disturbance",
    "build_reference",
    "build_wind_layers",
    "format_table",
    "load_scenario",
    "paired",
    "run_comparison",
    "scenario_events",
]

REPO = Path(__file__).resolve().parents[2]
SCENARIO_DIR = REPO / "configs" / "scenarios"
VARIANTS = ("clean", "faithful", "faithful_jump")
RMSE_DECIMATE = 25  # running-RMSE curves kept at 10 Hz for the plots (250 Hz / 25)

# The paper's numbers (Table 3 and Fig. 10), as printed. Table 3 most likely reports max
# |angle| (PAPER-NOTES section 6); its roll entry for PID is printed signed.
PAPER: dict[str, dict[str, float]] = {
    "pid": {
        "pitch_max": 0.018,
        "pitch_settle": 10.0,
        "roll_max": -0.038,
        "roll_settle": 10.0,
        "yaw_max": 0.1572,
        "yaw_settle": 0.67,
    },
    "adrc": {
        "pitch_max": 0.0156,
        "pitch_settle": 4.4,
        "roll_max": 0.0318,
        "roll_settle": 6.5,
        "yaw_max": 0.1489,
        "yaw_settle": 1.5,
    },
    "hmmpc": {
        "pitch_max": 0.0039,
        "pitch_settle": 4.3,
        "roll_max": 0.0051,
        "roll_settle": 4.8,
        "yaw_max": 0.1391,
        "yaw_settle": 0.25,
        "rmse_x": 0.017712,
        "rmse_y": 0.013494,
        "rmse_z": 0.48828,
    },
}

# Metrics compared seed by seed between the champion and each other controller (lower wins).
PAIRED_KEYS = (
    "attitude.roll.max_abs_err_rad",
    "attitude.pitch.max_abs_err_rad",
    "attitude.yaw.max_abs_err_rad",
    "position.rmse_m.0",
    "position.rmse_m.1",
    "position.rmse_m.2",
    "position.rmse_3d_m",
    "position.rmse_3d_late_m",
)


# --------------------------------------------------------------------------------------
# Scenario config
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True, kw_only=True)
class HelixConfig:
    """``[helix]``: see `hmmpc_offboard.trajectory.Helix`."""

    radius_m: float = param(2.0, lo=0.0, hi=1000.0, unit="m")
    freq_hz: float = param(0.025, lo=0.0, hi=10.0, unit="Hz")
    alt_start_m: float = param(5.0, lo=0.0, hi=1000.0, unit="m")
    alt_end_m: float = param(25.0, lo=0.0, hi=1000.0, unit="m")
    duration_s: float = param(100.0, lo=0.0, lo_open=True, hi=3600.0, unit="s")
    yaw_from_velocity: bool = param(True)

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
    """``[variants]``: the two start variants of PAPER-NOTES section 6."""

    clean: StartConfig = dataclasses.field(default_factory=StartConfig)
    faithful: StartConfig = dataclasses.field(default_factory=StartConfig)
    # The paper's probable set-up: on the ground, the reference jumps to the helix at t = 0.
    faithful_jump: StartConfig = dataclasses.field(default_factory=StartConfig)


@dataclasses.dataclass(frozen=True, kw_only=True)
class DrydenLayerConfig:
    """``[wind.dryden]``: fixed-parameter Dryden layer (fixed so the wind is the same for
    every controller)."""

    enabled: bool = param(True)
    w20_m_s: float = param(lo=0.0, hi=60.0, unit="m/s")
    altitude_m: float = param(lo=0.0, hi=304.8, unit="m")
    airspeed_m_s: float = param(lo=0.0, lo_open=True, hi=200.0, unit="m/s")
    dt_s: float = param(0.01, lo=0.0, lo_open=True, hi=1.0, unit="s")
    direction_from_deg: float = param(0.0, lo=-360.0, hi=360.0, unit="deg")


@dataclasses.dataclass(frozen=True, kw_only=True)
class GustLayerConfig:
    """``[[wind.gusts]]``: a full 1-cosine gust timed by its peak."""

    enabled: bool = param(True)
    t_peak_s: float = param(lo=0.0, hi=3600.0, unit="s")
    peak_m_s: float = param(lo=0.0, hi=60.0, unit="m/s")
    rise_time_s: float = param(lo=0.0, lo_open=True, hi=600.0, unit="s")
    direction_ned: tuple[float, ...] = param(lo=-1e3, hi=1e3, length=3)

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

    enabled: bool = param(True)
    t_start_s: float = param(lo=0.0, hi=3600.0, unit="s")
    duration_s: float = param(lo=0.0, lo_open=True, hi=600.0, unit="s")
    tau_frd_nm: tuple[float, ...] = param(lo=-100.0, hi=100.0, unit="N m", length=3)


@dataclasses.dataclass(frozen=True, kw_only=True)
class DisturbanceConfig:
    """``[disturbance]``: torque pulses, switchable as a whole and one by one."""

    enabled: bool = param(True)
    pulses: tuple[PulseConfig, ...] = param(())


@dataclasses.dataclass(frozen=True, kw_only=True)
class ScenarioConfig:
    """A comparison scenario file (``configs/scenarios/paper.toml`` documents each key)."""

    name: str = param("paper")
    vehicle: str = param(doc="vehicle TOML, relative to the repository root (or absolute)")
    duration_s: float = param(100.0, lo=0.0, lo_open=True, hi=3600.0, unit="s")
    plant_dt_s: float = param(0.001, lo=1e-5, hi=0.1, unit="s")
    control_dt_s: float = param(0.004, lo=1e-5, hi=0.1, unit="s")
    variant: str = param("clean", choices=VARIANTS)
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
        """The vehicle file: absolute, else relative to the repository root, else to the
        scenario file's folder."""
        p = Path(self.vehicle)
        if p.is_absolute():
            return p
        if (REPO / p).exists() or not self.source:
            return REPO / p
        return Path(self.source).parent / p


def scenario_path(name_or_path: str | Path) -> Path:
    """A scenario name in ``configs/scenarios`` or a path to a TOML file."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.exists():
            raise ConfigError(f"scenario {str(p)!r}: file not found")
        return p
    cand = SCENARIO_DIR / f"{name_or_path}.toml"
    if not cand.exists():
        known = sorted(f.stem for f in SCENARIO_DIR.glob("*.toml"))
        raise ConfigError(
            f"scenario = {str(name_or_path)!r}: no such file or name; known: {', '.join(known)}"
        )
    return cand


def load_scenario(name_or_path: str | Path = "paper") -> ScenarioConfig:
    """Load and validate a scenario; errors name the file and the key."""
    path = scenario_path(name_or_path)
    table = load_toml(path)
    table.setdefault("source", str(path))
    try:
        return from_table(ScenarioConfig, table)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


# --------------------------------------------------------------------------------------
# What a scenario builds
# --------------------------------------------------------------------------------------


def _quintic(
    p0: float, v0: float, a0: float, p1: float, v1: float, a1: float, T: float
) -> tuple[float, ...]:
    """Coefficients c0..c5 of the quintic matching position, velocity, acceleration at 0, T
    (solved as a 6 x 6 system rather than from a closed form, which is easy to misprint)."""
    rows = []
    for t in (0.0, T):
        rows.append([t**k for k in range(6)])
        rows.append([k * t ** (k - 1) if k >= 1 else 0.0 for k in range(6)])
        rows.append([k * (k - 1) * t ** (k - 2) if k >= 2 else 0.0 for k in range(6)])
    c = np.linalg.solve(np.array(rows), np.array([p0, v0, a0, p1, v1, a1]))
    return tuple(float(x) for x in c)


def _poly(c: Sequence[float], t: float) -> tuple[float, float, float]:
    c0, c1, c2, c3, c4, c5 = c
    p = c0 + t * (c1 + t * (c2 + t * (c3 + t * (c4 + t * c5))))
    v = c1 + t * (2 * c2 + t * (3 * c3 + t * (4 * c4 + t * 5 * c5)))
    a = 2 * c2 + t * (6 * c3 + t * (12 * c4 + t * 20 * c5))
    return p, v, a


class TakeoffHelix:
    """Take-off from rest at ``start_ned`` (heading ``start_yaw_rad``) to the helix state at
    ``takeoff_s`` along quintics (C2 position, C1 yaw), then the helix on the same clock."""

    def __init__(
        self, helix: Helix, start_ned: Sequence[float], start_yaw_rad: float, takeoff_s: float
    ) -> None:
        if not takeoff_s > 0.0:
            raise ValueError(f"takeoff_s = {takeoff_s!r}: must be > 0")
        self.helix, self.takeoff_s = helix, float(takeoff_s)
        end = helix.at(self.takeoff_s)
        p0 = np.asarray(start_ned, float)
        T = self.takeoff_s
        self._c = [
            _quintic(p0[i], 0.0, 0.0, end.pos_ned[i], end.vel_ned[i], end.acc_ned[i], T)
            for i in range(3)
        ]
        yaw1 = start_yaw_rad + float(wrap_pi(end.yaw_rad - start_yaw_rad))
        self._cy = _quintic(start_yaw_rad, 0.0, 0.0, yaw1, end.yaw_rate_rad_s, 0.0, T)

    def at(self, t: float) -> Reference:
        if t >= self.takeoff_s:
            return self.helix.at(t)
        tc = max(t, 0.0)
        pva = [_poly(c, tc) for c in self._c]
        y, yr, _ = _poly(self._cy, tc)
        return Reference(
            t_s=t,
            pos_ned=np.array([s[0] for s in pva]),
            vel_ned=np.array([s[1] for s in pva]),
            acc_ned=np.array([s[2] for s in pva]),
            yaw_rad=float(wrap_pi(y)),
            yaw_rate_rad_s=yr,
        )


def build_reference(cfg: ScenarioConfig, variant: str | None = None) -> Helix | TakeoffHelix:
    start = cfg.start(variant)
    helix = cfg.helix.build()
    if start.takeoff_s > 0.0:
        assert start.pos_ned is not None  # StartConfig.validate
        yaw0 = helix.at(0.0).yaw_rad if start.start_yaw_rad is None else start.start_yaw_rad
        return TakeoffHelix(helix, start.pos_ned, yaw0, start.takeoff_s)
    return helix


def build_wind_layers(cfg: ScenarioConfig) -> WindSum:
    """The enabled layers, named ``dryden`` and ``gust[i]`` (i over enabled gusts)."""
    d = cfg.wind.dryden
    dryden = None
    if d is not None and d.enabled:
        dryden = DrydenConfig(
            w20_m_s=d.w20_m_s,
            altitude_m=d.altitude_m,
            airspeed_m_s=d.airspeed_m_s,
            dt_s=d.dt_s,
            direction_from_deg=d.direction_from_deg,
        )
    gusts = tuple(
        GustConfig(
            t_start_s=g.t_start_s,
            peak_m_s=g.peak_m_s,
            direction_ned=g.direction_ned,
            rise_time_s=g.rise_time_s,
        )
        for g in cfg.wind.gusts
        if g.enabled
    )
    return build_wind(WindConfig(dryden=dryden, gusts=gusts))


def build_disturbance(cfg: ScenarioConfig) -> TorquePulses | None:
    if not cfg.disturbance.enabled:
        return None
    pulses = tuple(
        (p.t_start_s, p.duration_s, tuple(p.tau_frd_nm), (0.0, 0.0, 0.0))
        for p in cfg.disturbance.pulses
        if p.enabled
    )
    return TorquePulses(pulses) if pulses else None


def scenario_events(cfg: ScenarioConfig) -> list[Event]:
    """Disturbance onsets (enabled gust starts and pulse starts), unmerged."""
    evs = [Event(g.t_start_s, "gust") for g in cfg.wind.gusts if g.enabled]
    if cfg.disturbance.enabled:
        evs += [Event(p.t_start_s, "pulse") for p in cfg.disturbance.pulses if p.enabled]
    return sorted(evs, key=lambda e: e.t_s)


# --------------------------------------------------------------------------------------
# One run (executed in a worker process)
# --------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RunTask:
    cfg: ScenarioConfig
    nominal: VehicleParams
    controller: str
    seed: int
    variant: str
    mass_scale: float
    inertia_scale: float
    duration_s: float
    keep_history: bool
    csv_path: str | None


@dataclasses.dataclass
class RunOutput:
    controller: str
    seed: int
    metrics: dict[str, Any]
    rmse_t_s: np.ndarray
    running_rmse_m: np.ndarray
    wind_sha256: str
    history: SimResult | None


def _warm_up(cfg: ScenarioConfig, nominal: VehicleParams, controllers: Sequence[str]) -> None:
    """Fly each controller for a few ticks so one-off costs (numba compilation or cache
    loading, first solver calls) do not land in the first run's wall and solve times."""
    from hmmpc_offboard.control.factory import build_controller
    from hmmpc_offboard.evaluation.simulate import simulate
    from hmmpc_offboard.model import NominalModel

    for name in controllers:
        ctrl = build_controller(name, NominalModel.from_params(nominal))
        simulate(
            ctrl,
            nominal,
            cfg.helix.build(),
            duration_s=25 * cfg.control_dt_s,
            rng=np.random.default_rng(0),
            wind=build_wind_layers(cfg),
            plant_dt_s=cfg.plant_dt_s,
            control_dt_s=cfg.control_dt_s,
        )


def _run_task(task: RunTask) -> RunOutput:
    # Imported here so a worker builds controllers from the same factory as the parent.
    from hmmpc_offboard.control.factory import build_controller
    from hmmpc_offboard.evaluation.simulate import simulate
    from hmmpc_offboard.model import NominalModel

    cfg = task.cfg
    start = cfg.start(task.variant)
    plant = task.nominal.scaled(mass=task.mass_scale, inertia=task.inertia_scale)
    ctrl = build_controller(task.controller, NominalModel.from_params(task.nominal))
    ref = build_reference(cfg, task.variant)
    q0 = None
    if not start.on_ground or start.start_yaw_rad is not None:
        yaw0 = ref.at(0.0).yaw_rad if start.start_yaw_rad is None else start.start_yaw_rad
        q0 = quat_from_euler(0.0, 0.0, yaw0)
    res = simulate(
        ctrl,
        plant,
        ref,
        duration_s=task.duration_s,
        rng=np.random.default_rng(task.seed),
        wind=build_wind_layers(cfg),
        disturbance=build_disturbance(cfg),
        plant_dt_s=cfg.plant_dt_s,
        control_dt_s=cfg.control_dt_s,
        initial_pos_ned=None if start.pos_ned is None else np.asarray(start.pos_ned, float),
        initial_q_ned_frd=q0,
        on_ground=start.on_ground,
        wall_clock=time.perf_counter,
    )
    m = run_metrics(res, plant, scenario_events(cfg), cfg.metrics)
    m["non_finite_outputs"] = int(getattr(ctrl, "non_finite_count", 0))
    m["wall_time_s"] = res.wall_time_s
    m["realtime_factor"] = task.duration_s / res.wall_time_s if res.wall_time_s > 0 else math.nan
    rr = running_rmse(res.t_s, res.pos_ned - res.ref_pos_ned)
    if task.csv_path is not None:
        res.to_csv(task.csv_path)
    return RunOutput(
        controller=task.controller,
        seed=task.seed,
        metrics=m,
        rmse_t_s=res.t_s[RMSE_DECIMATE - 1 :: RMSE_DECIMATE].copy(),
        running_rmse_m=rr[RMSE_DECIMATE - 1 :: RMSE_DECIMATE].copy(),
        wind_sha256=hashlib.sha256(np.ascontiguousarray(res.wind_ned).tobytes()).hexdigest(),
        history=res if task.keep_history else None,
    )


# --------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------


def flatten(d: Any, prefix: str = "") -> dict[str, float]:
    """Numeric leaves of nested dicts/lists as ``{"a.b.0": value}`` (strings dropped)."""
    out: dict[str, float] = {}
    if isinstance(d, dict):
        for k, v in d.items():
            out.update(flatten(v, f"{prefix}{k}."))
    elif isinstance(d, list | tuple):
        for i, v in enumerate(d):
            out.update(flatten(v, f"{prefix}{i}."))
    elif isinstance(d, bool):
        pass
    elif isinstance(d, int | float | np.integer | np.floating):
        out[prefix[:-1]] = float(d)
    return out


def _quantiles(v: np.ndarray) -> tuple[float, float, float]:
    """(median, 2.5 %, 97.5 %) with NaN ordered as +inf (undefined / never settles counts
    as worst), so a median is finite only when more than half the seeds are."""
    x = np.where(np.isnan(v), np.inf, v)
    if np.isinf(x).any():
        x = np.sort(x)

        # Linear interpolation would produce inf - inf = NaN; pick order statistics instead.
        def q(p: float) -> float:
            return float(x[min(len(x) - 1, max(0, math.ceil(p * len(x)) - 1))])

        return q(0.5), q(0.025), q(0.975)
    med, lo, hi = np.percentile(x, [50.0, 2.5, 97.5])
    return float(med), float(lo), float(hi)


def aggregate(per_seed: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Median and 95 % interval (2.5 / 97.5 percentiles) over seeds of every numeric leaf."""
    flat = [flatten(m) for m in per_seed]
    keys = [k for k in flat[0] if all(k in f for f in flat)] if flat else []
    med: dict[str, float] = {}
    ci: dict[str, list[float]] = {}
    nans: dict[str, int] = {}
    for k in keys:
        v = np.array([f[k] for f in flat], float)
        m, lo, hi = _quantiles(v)
        med[k], ci[k] = m, [lo, hi]
        n = int(np.count_nonzero(np.isnan(v)))
        if n:
            nans[k] = n
    return {"median": med, "ci95": ci, "nan_count": nans}


def paired(
    champion: Sequence[dict[str, Any]], other: Sequence[dict[str, Any]], keys=PAIRED_KEYS
) -> dict[str, dict[str, float]]:
    """Seed-by-seed comparison (lists aligned by seed): median of champion - other and the
    fraction of seeds the champion wins (lower value; ties count half)."""
    out: dict[str, dict[str, float]] = {}
    fa, fb = [flatten(m) for m in champion], [flatten(m) for m in other]
    for k in keys:
        pairs = [(a[k], b[k]) for a, b in zip(fa, fb, strict=True) if k in a and k in b]
        pairs = [(a, b) for a, b in pairs if math.isfinite(a) and math.isfinite(b)]
        if not pairs:
            continue
        a = np.array([p[0] for p in pairs])
        b = np.array([p[1] for p in pairs])
        wins = np.count_nonzero(a < b) + 0.5 * np.count_nonzero(a == b)
        out[k] = {
            "median_diff": float(np.median(a - b)),
            "win_fraction": float(wins / len(a)),
            "n": len(a),
        }
    return out


def _json_safe(x: Any) -> Any:
    """Strict JSON: NaN / inf -> null, numpy scalars and arrays -> Python."""
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    if isinstance(x, np.ndarray):
        return _json_safe(x.tolist())
    if isinstance(x, bool | np.bool_):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else None
    return x


# --------------------------------------------------------------------------------------
# The comparison
# --------------------------------------------------------------------------------------


def _check_controllers(controllers: Sequence[str]) -> list[str]:
    from hmmpc_offboard.control.factory import CONTROLLERS

    names = [c.strip() for c in controllers if c.strip()]
    if not names:
        raise ConfigError(f"controllers: none given; allowed: {', '.join(CONTROLLERS)}")
    bad = [c for c in names if c not in CONTROLLERS]
    if bad:
        raise ConfigError(
            f"controllers: unknown {', '.join(repr(c) for c in bad)}; "
            f"allowed: {', '.join(CONTROLLERS)}"
        )
    if len(set(names)) != len(names):
        raise ConfigError(f"controllers: {','.join(names)} names one twice")
    return names


def run_comparison(
    scenario: str | Path | ScenarioConfig = "paper",
    *,
    controllers: Sequence[str],
    seeds: int | Sequence[int] = 10,
    out_dir: str | Path | None = None,
    variant: str | None = None,
    mass_scale: float = 1.0,
    inertia_scale: float = 1.0,
    jobs: int = 2,
    duration_s: float | None = None,
    champion: str = "hmmpc",
    progress: bool = True,
    plots: bool = True,
    csv: bool = True,
    wall_clock: Callable[[], float] = time.perf_counter,
) -> dict[str, Any]:
    """Fly every controller on every seed; returns (and writes to ``out_dir/metrics.json``)
    the summary. ``seeds``: a count N (seeds 1..N) or explicit seeds. The history of the first
    seed is kept per controller for the plots and the CSV files."""
    from tqdm import tqdm

    cfg = scenario if isinstance(scenario, ScenarioConfig) else load_scenario(scenario)
    names = _check_controllers(controllers)
    seed_list = list(range(1, int(seeds) + 1)) if isinstance(seeds, int) else list(seeds)
    if not seed_list or len(set(seed_list)) != len(seed_list):
        raise ConfigError(f"seeds = {seeds!r}: need at least one, all distinct")
    v = cfg.variant if variant is None else variant
    cfg.start(v)  # validates the name
    for key, val in (("mass_scale", mass_scale), ("inertia_scale", inertia_scale)):
        if not (math.isfinite(val) and 0.1 <= val <= 10.0):
            raise ConfigError(f"{key} = {val!r}: allowed [0.1, 10]")
    if not (isinstance(jobs, int) and 1 <= jobs <= 256):
        raise ConfigError(f"jobs = {jobs!r}: allowed integers in [1, 256]")
    dur = cfg.duration_s if duration_s is None else float(duration_s)
    if not (math.isfinite(dur) and cfg.control_dt_s <= dur <= 3600.0):
        raise ConfigError(f"duration_s = {dur!r}: allowed [{cfg.control_dt_s:g}, 3600] s")
    nominal = load_vehicle(cfg.vehicle_path())
    try:  # the mismatched plant must still be a valid vehicle (e.g. able to lift itself)
        nominal.scaled(mass=mass_scale, inertia=inertia_scale)
    except ConfigError as exc:
        raise ConfigError(f"mass_scale / inertia_scale: {exc}") from exc
    out = None if out_dir is None else Path(out_dir)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)

    tasks = [
        RunTask(
            cfg=cfg,
            nominal=nominal,
            controller=c,
            seed=s,
            variant=v,
            mass_scale=mass_scale,
            inertia_scale=inertia_scale,
            duration_s=dur,
            keep_history=(s == seed_list[0]),
            csv_path=(
                str(out / f"history_{c}_seed{s}.csv")
                if (out is not None and csv and s == seed_list[0])
                else None
            ),
        )
        for s in seed_list
        for c in names
    ]
    t0 = wall_clock()
    outputs: list[RunOutput] = []
    bar = tqdm(total=len(tasks), desc="compare", unit="run", file=sys.stderr, disable=not progress)
    try:
        if jobs == 1 or len(tasks) == 1:
            _warm_up(cfg, nominal, names)
            for task in tasks:
                outputs.append(_run_task(task))
                bar.update(1)
        else:
            with ProcessPoolExecutor(
                max_workers=min(jobs, len(tasks)),
                initializer=_warm_up,
                initargs=(cfg, nominal, names),
            ) as pool:
                futs = [pool.submit(_run_task, task) for task in tasks]
                for fut in as_completed(futs):
                    r = fut.result()
                    outputs.append(r)
                    bar.set_postfix_str(f"{r.controller} seed {r.seed}")
                    bar.update(1)
    finally:
        bar.close()
    wall = wall_clock() - t0

    by = {(r.controller, r.seed): r for r in outputs}
    results: dict[str, Any] = {}
    for c in names:
        per = [by[(c, s)].metrics for s in seed_list]
        results[c] = {"per_seed": {str(s): m for s, m in zip(seed_list, per, strict=True)}}
        results[c].update(aggregate(per))
    pair: dict[str, Any] = {"champion": champion, "vs": {}}
    if champion in names:
        champ = [by[(champion, s)].metrics for s in seed_list]
        for c in names:
            if c != champion:
                pair["vs"][c] = paired(champ, [by[(c, s)].metrics for s in seed_list])
    else:
        pair["note"] = f"{champion!r} not among the controllers: no paired comparison"
    digests = {str(s): {c: by[(c, s)].wind_sha256 for c in names} for s in seed_list}
    crn_ok = all(len(set(d.values())) == 1 for d in digests.values())

    summary: dict[str, Any] = {
        "scenario": {**_json_safe(dataclasses.asdict(cfg)), "variant": v, "duration_s": dur},
        "controllers": names,
        "seeds": seed_list,
        "mass_scale": mass_scale,
        "inertia_scale": inertia_scale,
        "nominal_vehicle": nominal.name,
        "events": [
            dataclasses.asdict(e)
            for e in merge_events(scenario_events(cfg), cfg.metrics.event_merge_s)
            if e.t_s < dur
        ],
        "results": results,
        "paired": pair,
        "crn": {"ok": crn_ok, "wind_sha256": digests},
        "paper": PAPER,
        "wall_time_s": wall,
        "jobs": jobs,
        "files": [],
    }
    if out is not None:
        files = ["metrics.json", "table.md"]
        if csv:
            files += [f"history_{c}_seed{seed_list[0]}.csv" for c in names]
        if plots:
            from hmmpc_offboard.evaluation import plots as P

            hist = {c: by[(c, seed_list[0])].history for c in names}
            hist = {c: h for c, h in hist.items() if h is not None}
            curves = {
                c: (
                    by[(c, seed_list[0])].rmse_t_s,
                    np.stack([by[(c, s)].running_rmse_m for s in seed_list]),
                )
                for c in names
            }
            ev_t = [e["t_s"] for e in summary["events"]]
            files += [
                p.name
                for p in P.all_plots(
                    hist,
                    curves,
                    out,
                    events_s=ev_t,
                    paper_rmse=PAPER["hmmpc"],
                    title=f"{cfg.name}/{v} seed {seed_list[0]}",
                )
            ]
        summary["files"] = files
        (out / "table.md").write_text(format_table(summary) + "\n")
        (out / "metrics.json").write_text(
            json.dumps(_json_safe(summary), indent=1, allow_nan=False) + "\n"
        )
    return summary


# --------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------


def _fmt(x: float | None, digits: int = 4, inf_text: str = "n/a") -> str:
    """Number for the table; None / NaN -> "n/a", inf -> ``inf_text`` ("never" for settle
    times, whose NaN is ordered as +inf by the aggregation)."""
    if x is None or not math.isfinite(x):
        return inf_text if x is not None and math.isinf(x) else "n/a"
    if x == 0.0:
        return "0"
    return f"{x:.{digits}g}"


def format_table(summary: dict[str, Any]) -> str:
    """Markdown: one row per metric, one column per controller, "median [2.5 %, 97.5 %]"
    over seeds, the paper's value in parentheses where it printed one."""
    names: list[str] = summary["controllers"]
    res = summary["results"]
    n = len(summary["seeds"])
    sc = summary["scenario"]

    def cell(c: str, key: str, paper_key: str | None = None, digits: int = 4) -> str:
        med = res[c]["median"].get(key)
        lo, hi = res[c]["ci95"].get(key, [None, None])
        settle = "settle" in key
        inf_text = "never" if settle else "n/a"
        s = _fmt(med, digits, inf_text)
        if n > 1 and med is not None:
            s += f" [{_fmt(lo, 3, inf_text)}, {_fmt(hi, 3, inf_text)}]"
        nan = res[c]["nan_count"].get(key)
        if nan and (settle or nan < n):
            s += f" ({nan}/{n} {inf_text})"
        pv = PAPER.get(c, {}).get(paper_key) if paper_key else None
        if pv is not None:
            s += f" (paper {pv:g})"
        return s

    rows: list[tuple[str, str, str | None]] = []
    for axis in ("pitch", "roll"):
        rows += [
            (f"max \\|{axis}\\| (rad)", f"attitude.{axis}.max_abs_rad", f"{axis}_max"),
            (f"max \\|{axis} - sp\\| (rad)", f"attitude.{axis}.max_abs_err_rad", None),
            (
                f"{axis} settle, worst event (s)",
                f"attitude.{axis}.settle_worst_s",
                f"{axis}_settle",
            ),
        ]
    rows += [
        ("max \\|yaw - sp\\| (rad)", "attitude.yaw.max_abs_err_rad", "yaw_max"),
        ("yaw settle, worst event (s)", "attitude.yaw.settle_worst_s", "yaw_settle"),
        ("position RMSE X/N (m)", "position.rmse_m.0", "rmse_x"),
        ("position RMSE Y/E (m)", "position.rmse_m.1", "rmse_y"),
        ("position RMSE Z/D (m)", "position.rmse_m.2", "rmse_z"),
    ]
    late = f"t >= {_fmt(sc['metrics']['rmse_exclude_s'])} s"
    rows += [
        (f"position RMSE X/N, {late} (m)", "position.rmse_late_m.0", None),
        (f"position RMSE Y/E, {late} (m)", "position.rmse_late_m.1", None),
        (f"position RMSE Z/D, {late} (m)", "position.rmse_late_m.2", None),
        ("torque effort, int \\|tau\\|^2 (N^2 m^2 s)", "effort.torque_sq_int_total_nm2_s", None),
        ("rotor speed dev. RMS (rad/s)", "effort.rotor_dev_rms_rad_s", None),
        ("saturated ticks (fraction)", "saturation.any", None),
        ("real-time factor", "realtime_factor", None),
    ]
    loops = sorted(
        {k.split(".")[1] for c in names for k in res[c]["median"] if k.startswith("solve_time.")}
    )
    for loop in loops:
        for st in ("median_s", "p99_s", "max_s"):
            rows.append((f"{loop} solve {st[:-2]} (s)", f"solve_time.{loop}.{st}", None))
    head = (
        f"Scenario {sc['name']}/{sc['variant']}, {sc['duration_s']:g} s, {n} seed(s); "
        f"plant mass x{summary['mass_scale']:g}, inertia x{summary['inertia_scale']:g} "
        "(controllers designed on nominal). Cells: median [2.5 %, 97.5 %] over seeds "
        "(paper's value). Paper: Table 3 (probably max |angle|; its yaw number is set beside"
        " our max |yaw error|, as max |yaw| on the helix is ~pi) and Fig. 10 (final RMSE, "
        "its Z includes a take-off: compare Z with --variant faithful_jump)."
    )
    lines = [head, "", "| metric | " + " | ".join(names) + " |", "|---" * (len(names) + 1) + "|"]
    for label, key, pk in rows:
        if not any(key in res[c]["median"] for c in names):
            continue
        digits = 3 if "solve" in key or "realtime" in key else 4
        lines.append(f"| {label} | " + " | ".join(cell(c, key, pk, digits) for c in names) + " |")
    vs = summary["paired"].get("vs", {})
    if vs:
        ch = summary["paired"]["champion"]
        lines += [
            "",
            f"Paired over seeds, {ch} minus other (negative = {ch} better), "
            f"and fraction of seeds {ch} wins:",
            "",
        ]
        keys = list(next(iter(vs.values())).keys())
        lines += ["| metric | " + " | ".join(vs) + " |", "|---" * (len(vs) + 1) + "|"]
        for k in keys:
            cells = []
            for o in vs:
                p = vs[o].get(k)
                cells.append(
                    "n/a"
                    if p is None
                    else f"{_fmt(p['median_diff'], 3)} (wins {p['win_fraction']:.0%})"
                )
            lines.append(f"| {k} | " + " | ".join(cells) + " |")
    if not summary["crn"]["ok"]:
        lines += ["", "WARNING: common random numbers broken: wind differs across controllers"]
    return "\n".join(lines)
