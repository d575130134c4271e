"""The paper comparison: scenario `paper` flown by several controllers over many seeds.

Owns the orchestration, `run_comparison`: argument checks, the (controller, seed) runs
(`montecarlo`, on an engine with a progress bar: `run_tasks`), the per-controller statistics
and the paired comparison of a champion against every other controller (`stats`), the
common-random-numbers check, the summary and, with an output folder, the report (`report`:
``metrics.json``, ``table.md``, plots, one seed's CSV per controller) and ``runs.parquet``,
the runs as a campaign's rows. The scenario file is `scenario_config`, what it builds
`scenario_build`. A controller is a stack name or a controller file
(`evaluation.controllers`); the results name it by its label.

Common random numbers: seed s gives every controller the same wind sample path bit for bit
(checked: ``crn.ok`` in metrics.json compares SHA-256 digests of the recorded wind), so
differences between controllers on one seed are due to the controllers, which is what the
paired comparison exploits.

Robustness: ``mass_scale`` / ``inertia_scale`` scale the flown plant only; controllers are
always designed on the nominal vehicle (the mismatch case).

Conventions: NED/FRD, SI units, simulated time in seconds; plots use ENU.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

from hmmpc_common.vehicle import VehicleParams, load_vehicle
from hmmpc_offboard.control.factory import ControllerSpec
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.evaluation import controllers as ctrl_list
from hmmpc_offboard.evaluation.engines import Engine, LocalEngine, RunFailure
from hmmpc_offboard.evaluation.metrics import merge_events
from hmmpc_offboard.evaluation.montecarlo import RunOutput, RunTask, make_tasks
from hmmpc_offboard.evaluation.report import PAPER, json_safe, write_report
from hmmpc_offboard.evaluation.scenario_build import scenario_events
from hmmpc_offboard.evaluation.scenario_config import ScenarioConfig, load_scenario
from hmmpc_offboard.evaluation.stats import aggregate, paired

__all__ = ["run_comparison", "run_tasks"]


def _check_controllers(controllers: Sequence[str | ControllerSpec]) -> list[ControllerSpec]:
    """Names and controller files as specs (`evaluation.controllers`); specs as given. The
    labels must be unique: they key the results."""
    entries = [c for c in controllers if isinstance(c, str)]
    if len(entries) == len(controllers):
        return ctrl_list.specs(ctrl_list.check_entries(entries))
    specs = [c if isinstance(c, ControllerSpec) else ctrl_list.specs([c])[0] for c in controllers]
    labels = [c.label for c in specs]
    if len(set(labels)) != len(labels):
        raise ConfigError(f"controllers: {','.join(labels)} labels two alike")
    return specs


def _check_seeds(seeds: int | Sequence[int]) -> list[int]:
    seed_list = list(range(1, int(seeds) + 1)) if isinstance(seeds, int) else list(seeds)
    if not seed_list or len(set(seed_list)) != len(seed_list):
        raise ConfigError(f"seeds = {seeds!r}: need at least one, all distinct")
    return seed_list


def _check_run_args(
    cfg: ScenarioConfig,
    mass_scale: float,
    inertia_scale: float,
    jobs: int,
    duration_s: float | None,
) -> float:
    """Validate the scales, ``jobs`` and the duration; returns the duration flown (s)."""
    for key, val in (("mass_scale", mass_scale), ("inertia_scale", inertia_scale)):
        if not (math.isfinite(val) and 0.1 <= val <= 10.0):
            raise ConfigError(f"{key} = {val!r}: allowed [0.1, 10]")
    if not (isinstance(jobs, int) and 1 <= jobs <= 256):
        raise ConfigError(f"jobs = {jobs!r}: allowed integers in [1, 256]")
    dur = cfg.duration_s if duration_s is None else float(duration_s)
    if not (math.isfinite(dur) and cfg.control_dt_s <= dur <= 3600.0):
        raise ConfigError(f"duration_s = {dur!r}: allowed [{cfg.control_dt_s:g}, 3600] s")
    return dur


def _nominal_vehicle(cfg: ScenarioConfig, mass_scale: float, inertia_scale: float) -> VehicleParams:
    """The scenario's vehicle, checked to stay a valid vehicle once scaled."""
    nominal = load_vehicle(cfg.vehicle_path())
    try:  # the mismatched plant must still be a valid vehicle (e.g. able to lift itself)
        nominal.scaled(mass=mass_scale, inertia=inertia_scale)
    except ConfigError as exc:
        raise ConfigError(f"mass_scale / inertia_scale: {exc}") from exc
    return nominal


def _results(
    runs: Mapping[tuple[str, int], RunOutput], names: Sequence[str], seeds: Sequence[int]
) -> dict[str, Any]:
    """Per controller: every seed's metrics, their median, 95 % interval and NaN counts."""
    results: dict[str, Any] = {}
    for c in names:
        per = [runs[(c, s)].metrics for s in seeds]
        results[c] = {"per_seed": {str(s): m for s, m in zip(seeds, per, strict=True)}}
        results[c].update(aggregate(per))
    return results


def _paired_section(
    runs: Mapping[tuple[str, int], RunOutput],
    names: Sequence[str],
    seeds: Sequence[int],
    champion: str,
) -> dict[str, Any]:
    pair: dict[str, Any] = {"champion": champion, "vs": {}}
    if champion in names:
        champ = [runs[(champion, s)].metrics for s in seeds]
        for c in names:
            if c != champion:
                pair["vs"][c] = paired(champ, [runs[(c, s)].metrics for s in seeds])
    else:
        pair["note"] = f"{champion!r} not among the controllers: no paired comparison"
    return pair


def _crn_section(
    runs: Mapping[tuple[str, int], RunOutput], names: Sequence[str], seeds: Sequence[int]
) -> dict[str, Any]:
    """Common random numbers hold when every controller recorded the same wind per seed."""
    digests = {str(s): {c: runs[(c, s)].wind_sha256 for c in names} for s in seeds}
    crn_ok = all(len(set(d.values())) == 1 for d in digests.values())
    return {"ok": crn_ok, "wind_sha256": digests}


def _events(cfg: ScenarioConfig, duration_s: float) -> list[dict[str, Any]]:
    """The disturbance events the metrics settle against, merged, within the run."""
    return [
        dataclasses.asdict(e)
        for e in merge_events(scenario_events(cfg), cfg.metrics.event_merge_s)
        if e.t_s < duration_s
    ]


def run_comparison(
    scenario: str | Path | ScenarioConfig = "paper",
    *,
    controllers: Sequence[str | ControllerSpec],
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
    engine: Engine | None = None,
) -> dict[str, Any]:
    """Fly every controller on every seed; returns (and writes to ``out_dir/metrics.json``)
    the summary. ``controllers``: stack names, controller files (``.toml``) or specs; the
    results name each by its label. ``seeds``: a count N (seeds 1..N) or explicit seeds.
    The history of the first seed is kept per controller for the plots and the CSV files.
    The runs go to ``engine`` (default: the local one with ``jobs`` workers), as a
    campaign's do."""
    cfg = scenario if isinstance(scenario, ScenarioConfig) else load_scenario(scenario)
    specs = _check_controllers(controllers)
    names = [c.label for c in specs]
    seed_list = _check_seeds(seeds)
    v = cfg.variant if variant is None else variant
    cfg.start(v)  # validates the name
    dur = _check_run_args(cfg, mass_scale, inertia_scale, jobs, duration_s)
    nominal = _nominal_vehicle(cfg, mass_scale, inertia_scale)
    out = None if out_dir is None else Path(out_dir)
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)

    tasks = make_tasks(
        cfg,
        nominal,
        [c.name if c.is_default else c for c in specs],
        seed_list,
        variant=v,
        point={"mass_scale": mass_scale, "inertia_scale": inertia_scale},
        duration_s=dur,
        csv_dir=out if csv else None,
    )
    t0 = wall_clock()
    outputs = run_tasks(tasks, engine or LocalEngine(jobs), progress=progress)
    wall = wall_clock() - t0
    runs = {(r.controller, r.seed): r for r in outputs}

    summary: dict[str, Any] = {
        "scenario": {**json_safe(dataclasses.asdict(cfg)), "variant": v, "duration_s": dur},
        "controllers": names,
        "seeds": seed_list,
        "mass_scale": mass_scale,
        "inertia_scale": inertia_scale,
        "nominal_vehicle": nominal.name,
        "events": _events(cfg, dur),
        "results": _results(runs, names, seed_list),
        "paired": _paired_section(runs, names, seed_list, champion),
        "crn": _crn_section(runs, names, seed_list),
        "paper": PAPER,
        "wall_time_s": wall,
        "jobs": jobs if engine is None else engine.workers,
        "engine": "local" if engine is None else engine.name,
        "files": [],
    }
    if out is not None:
        title = f"{cfg.name}/{v} seed {seed_list[0]}"
        write_report(summary, runs, out, csv=csv, plots=plots, title=title)
        _write_table(cfg, tasks, runs, summary, out)
    return summary


def _write_table(
    cfg: ScenarioConfig,
    tasks: Sequence[RunTask],
    runs: Mapping[tuple[str, int], RunOutput],
    summary: dict[str, Any],
    out: Path,
) -> None:
    """``runs.parquet``: the comparison's runs as a campaign's rows (one table format for
    both, so a comparison opens in the same notebook as a campaign)."""
    from hmmpc_offboard.evaluation.campaign import TABLE, make_row, write_parquet
    from hmmpc_offboard.evaluation.campaign_config import CampaignConfig

    # A row reads the campaign's name, outcome and tolerance (its controllers are the runs').
    camp = CampaignConfig(
        name=f"compare-{cfg.name}", scenario=cfg.source or cfg.name, seeds=len(summary["seeds"])
    )
    rows = [make_row(camp, t, runs[(t.label, t.seed)], summary["engine"]) for t in tasks]
    write_parquet(rows, out / TABLE)
    summary["files"].append(TABLE)
    (out / "metrics.json").write_text(
        json.dumps(json_safe(summary), indent=1, allow_nan=False) + "\n"
    )


def run_tasks(
    tasks: Sequence[RunTask], engine: Engine, *, progress: bool, desc: str = "compare"
) -> list[RunOutput]:
    """Run ``tasks`` on ``engine``; outputs in completion order (in task order in this
    process). A run that fails raises, naming it: a comparison needs every run."""
    from tqdm import tqdm

    outputs: list[RunOutput] = []
    failures: list[str] = []
    bar = tqdm(total=len(tasks), desc=desc, unit="run", file=sys.stderr, disable=not progress)

    def done(task: RunTask, out: RunOutput | RunFailure) -> None:
        if isinstance(out, RunFailure):
            failures.append(f"{task.label} seed {task.seed}: {out.kind}: {out.message}")
        else:
            outputs.append(out)
            bar.set_postfix_str(f"{out.controller} seed {out.seed}")
        bar.update(1)

    try:
        engine.run(tasks, done)
    finally:
        bar.close()
    if failures:
        raise RuntimeError(f"{len(failures)} run(s) failed: " + "; ".join(failures[:5]))
    return outputs
