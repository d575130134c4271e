"""One Monte Carlo run and the runs of a comparison: controllers x seeds (x sweep points).

Owns `RunTask` / `RunOutput` (one (controller, seed, point) run and what it sends back), the
per-run work (`run_task`: apply the sweep point, build the plant, controller, reference, wind
and disturbance, simulate, score), `make_tasks` (a comparison's runs) and the warm-up that
keeps one-off compilation out of the first run's times. Where runs execute is
`hmmpc_offboard.evaluation.engines`' (which imports this module, never the other way).

A run's controller is a stack name or a `ControllerSpec` (a stack and its tuning, e.g. from
a controller file); its runs, results and files go by the spec's label.

Common random numbers: run (controller, seed) draws everything from
``numpy.random.default_rng(seed)``, and the scenario's Dryden layer has fixed altitude and
airspeed, so seed s gives every controller the same wind sample path bit for bit (checked
through `RunOutput.wind_sha256`, the SHA-256 of the recorded wind).

Robustness: ``mass_scale`` / ``inertia_scale`` (sweep parameters, `sweep.PARAMS`) scale the
flown plant only; controllers are always designed on the nominal vehicle (the mismatch case).

Conventions: NED/FRD, SI units, simulated time in seconds.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hmmpc_common.vehicle import VehicleParams
from hmmpc_offboard.control.factory import ControllerSpec, as_spec
from hmmpc_offboard.evaluation.metrics import run_metrics, running_rmse
from hmmpc_offboard.evaluation.scenario_build import (
    build_disturbance,
    build_reference,
    build_wind_layers,
    scenario_events,
)
from hmmpc_offboard.evaluation.scenario_config import ScenarioConfig
from hmmpc_offboard.evaluation.simulate import SimResult
from hmmpc_offboard.evaluation.sweep import apply_point
from hmmpc_offboard.frames import quat_from_euler

__all__ = [
    "RMSE_DECIMATE",
    "RunOutput",
    "RunTask",
    "make_tasks",
    "run_id",
    "run_task",
    "warm_up",
]

RMSE_DECIMATE = 25  # running-RMSE curves kept at 10 Hz for the plots (250 Hz / 25)


@dataclasses.dataclass(frozen=True)
class RunTask:
    """One (controller, seed, point) run, picklable for a worker process. ``controller``: a
    stack name or a `ControllerSpec`. ``point``: the sweep parameters' values
    (`sweep.PARAMS`), sorted by name; empty = the base scenario."""

    cfg: ScenarioConfig
    nominal: VehicleParams
    controller: str | ControllerSpec
    seed: int
    variant: str
    duration_s: float
    point: tuple[tuple[str, float], ...] = ()
    keep_history: bool = False
    csv_path: str | None = None
    run_id: str = ""

    @property
    def spec(self) -> ControllerSpec:
        return as_spec(self.controller)

    @property
    def label(self) -> str:
        """What the run's results name its controller by."""
        return self.spec.label


@dataclasses.dataclass
class RunOutput:
    """What a worker sends back: metrics, the decimated running RMSE, the wind digest and,
    for the first seed, the whole history. ``controller``: the run's label."""

    controller: str
    seed: int
    metrics: dict[str, Any]
    rmse_t_s: np.ndarray
    running_rmse_m: np.ndarray
    wind_sha256: str
    history: SimResult | None


def _scenario_content(cfg: ScenarioConfig) -> dict[str, Any]:
    # The file's location is not its content: moving a checkout must not invalidate results.
    return {k: v for k, v in dataclasses.asdict(cfg).items() if k != "source"}


def _controller_content(controller: str | ControllerSpec) -> Any:
    """A stack name, or a bare name's spec, is its name (the digests of runs by name stay
    what they were); any other spec is its label and tuning."""
    spec = as_spec(controller)
    if spec.is_default:
        return spec.name
    return {"label": spec.label, **dataclasses.asdict(spec)}


def run_id(
    cfg: ScenarioConfig,
    nominal: VehicleParams,
    variant: str,
    duration_s: float,
    controller: str | ControllerSpec,
    seed: int,
    point: Mapping[str, float],
) -> str:
    """A stable digest of everything that determines the run's result and names its row
    (a campaign resumes by it)."""
    content = {
        "scenario": _scenario_content(cfg),
        "vehicle": dataclasses.asdict(nominal),
        "variant": variant,
        "duration_s": duration_s,
        "controller": _controller_content(controller),
        "seed": seed,
        "point": sorted(point.items()),
    }
    return hashlib.sha256(json.dumps(content, sort_keys=True, default=str).encode()).hexdigest()[
        :20
    ]


def warm_up(
    cfg: ScenarioConfig, nominal: VehicleParams, controllers: Sequence[str | ControllerSpec]
) -> None:
    """Fly each controller for a few ticks so one-off costs (numba compilation or cache
    loading, first solver calls) do not land in the first run's wall and solve times."""
    from hmmpc_offboard.control.factory import build_controller
    from hmmpc_offboard.evaluation.simulate import simulate
    from hmmpc_offboard.model import NominalModel

    for c in controllers:
        ctrl = build_controller(c, NominalModel.from_params(nominal))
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


def run_task(task: RunTask) -> RunOutput:
    """Fly one (controller, seed) and score it; runs in a worker process."""
    # Imported here so a worker builds controllers from the same factory as the parent.
    from hmmpc_offboard.control.factory import build_controller
    from hmmpc_offboard.evaluation.simulate import simulate
    from hmmpc_offboard.model import NominalModel

    setup = apply_point(task.cfg, dict(task.point))
    cfg = setup.cfg
    start = cfg.start(task.variant)
    plant = task.nominal.scaled(mass=setup.mass_scale, inertia=setup.inertia_scale)
    spec = task.spec
    angle = spec.angle
    if setup.angle_horizon is not None:
        angle = dataclasses.replace(angle, horizon=setup.angle_horizon)
    ctrl = build_controller(
        spec,
        NominalModel.from_params(task.nominal),
        angle=angle,
        rate_max_rad_s=setup.rate_max_rad_s,
        accel_limit_frac=setup.accel_limit_frac,
    )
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
        sensor_delay_s=setup.sensor_delay_s,
        actuator_delay_s=setup.actuator_delay_s,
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
        controller=spec.label,
        seed=task.seed,
        metrics=m,
        rmse_t_s=res.t_s[RMSE_DECIMATE - 1 :: RMSE_DECIMATE].copy(),
        running_rmse_m=rr[RMSE_DECIMATE - 1 :: RMSE_DECIMATE].copy(),
        wind_sha256=hashlib.sha256(np.ascontiguousarray(res.wind_ned).tobytes()).hexdigest(),
        history=res if task.keep_history else None,
    )


def make_tasks(
    cfg: ScenarioConfig,
    nominal: VehicleParams,
    controllers: Sequence[str | ControllerSpec],
    seeds: Sequence[int],
    *,
    variant: str,
    point: Mapping[str, float],
    duration_s: float,
    csv_dir: Path | None,
) -> list[RunTask]:
    """Every (controller, seed), seed-major. The first seed keeps its history (plots) and,
    with ``csv_dir``, writes it to ``csv_dir/history_<label>_seed<seed>.csv``."""
    first = seeds[0]
    return [
        RunTask(
            cfg=cfg,
            nominal=nominal,
            controller=c,
            seed=s,
            variant=variant,
            point=tuple(sorted(point.items())),
            duration_s=duration_s,
            run_id=run_id(cfg, nominal, variant, duration_s, c, s, point),
            keep_history=(s == first),
            csv_path=(
                str(csv_dir / f"history_{as_spec(c).label}_seed{s}.csv")
                if (csv_dir is not None and s == first)
                else None
            ),
        )
        for s in seeds
        for c in controllers
    ]
