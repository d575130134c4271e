"""Monte Carlo campaigns: controllers x seeds x swept parameters, resumable, on any engine.

Owns `run_campaign`: expand a `CampaignConfig` into runs, skip the ones the output folder
already holds, run the rest on an engine (`hmmpc_offboard.evaluation.engines`: the local
pool or Ray), and stream one row per finished run to

* ``DIR/runs.jsonl`` -- the journal: a line appended and flushed to disk as each run
  finishes, so a killed campaign (even SIGKILL) loses only its runs in flight; a torn last
  line is dropped (and counted) when the folder is read back;
* ``DIR/runs.parquet`` -- the table (pyarrow), rewritten from the journal atomically (write,
  then rename) every few seconds and at the end: one row per run with every parameter, seed,
  controller, metric, wall time and outcome; open it with ``pandas.read_parquet``.

A run is identified by `run_id`, a digest of everything that determines its result (the
base scenario's content, the variant, duration, vehicle, controller, seed and point), so a
rerun on the same folder skips finished runs, re-runs only those whose worker crashed, and
never mixes in results of a changed scenario or vehicle file.

Outcomes: ``ok``; ``lost`` (non-finite, tilt or position error beyond `OutcomeConfig`);
``error`` (the run raised); ``crashed`` (its worker process died). ``in_tolerance``: ok and
within `ToleranceConfig`. Common random numbers: seed s draws the same wind for every
controller at a point (as in `hmmpc compare`), which the paired report relies on.

Conventions: SI units in column names; angles in rad.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from hmmpc_common.vehicle import VehicleParams, load_vehicle
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.evaluation.campaign_config import CampaignConfig
from hmmpc_offboard.evaluation.engines import Engine, LocalEngine, RunFailure
from hmmpc_offboard.evaluation.montecarlo import RunOutput, RunTask, run_id
from hmmpc_offboard.evaluation.scenario_config import ScenarioConfig, load_scenario
from hmmpc_offboard.evaluation.sweep import PARAMS, apply_point

__all__ = [
    "METRIC_COLUMNS",
    "read_journal",
    "run_campaign",
    "write_parquet",
]

JOURNAL = "runs.jsonl"
TABLE = "runs.parquet"
SNAPSHOT_EVERY_S = 5.0

# (column, unit) of every metric a row carries, in table order.
METRIC_COLUMNS: tuple[tuple[str, str], ...] = (
    ("rmse_3d_m", "m"),
    ("rmse_n_m", "m"),
    ("rmse_e_m", "m"),
    ("rmse_d_m", "m"),
    ("rmse_3d_late_m", "m"),
    ("max_pos_err_m", "m"),
    ("max_tilt_rad", "rad"),
    ("max_att_err_rad", "rad"),
    ("roll_max_abs_err_rad", "rad"),
    ("pitch_max_abs_err_rad", "rad"),
    ("yaw_max_abs_err_rad", "rad"),
    ("roll_settle_worst_s", "s"),
    ("pitch_settle_worst_s", "s"),
    ("yaw_settle_worst_s", "s"),
    ("angle_constraint_active_frac", "-"),
    ("rotor_saturation_frac", "-"),
    ("max_wind_m_s", "m/s"),
    ("non_finite_outputs", "-"),
    ("wall_time_s", "s"),
    ("realtime_factor", "-"),
)


def expand(camp: CampaignConfig) -> tuple[ScenarioConfig, VehicleParams, list[RunTask]]:
    """The base scenario, the nominal vehicle and every run, point-major then seed, then
    controller: the controllers of one (point, seed) run next to each other, so a partial
    campaign still pairs."""
    cfg = load_scenario(camp.scenario_ref())
    variant = cfg.variant if camp.variant is None else camp.variant
    cfg.start(variant)
    dur = cfg.duration_s if camp.duration_s is None else camp.duration_s
    if dur < cfg.control_dt_s:
        raise ConfigError(f"duration_s = {dur!r}: shorter than one control tick")
    nominal = load_vehicle(cfg.vehicle_path())
    points = camp.points()
    for pt in points:  # fail at load, not in a worker: every point must build a valid run
        setup = apply_point(cfg, pt)
        try:
            nominal.scaled(mass=setup.mass_scale, inertia=setup.inertia_scale)
        except ConfigError as exc:
            raise ConfigError(f"sweep point {pt}: {exc}") from exc
    # A stack by name stays a name: its runs keep their ids (and a campaign its results).
    controllers = [c.name if c.is_default else c for c in camp.controller_specs()]
    runs = []
    for pt in points:
        for seed in range(1, camp.seeds + 1):
            for c in controllers:
                runs.append(
                    RunTask(
                        cfg=cfg,
                        nominal=nominal,
                        controller=c,
                        seed=seed,
                        variant=variant,
                        duration_s=dur,
                        point=tuple(sorted(pt.items())),
                        run_id=run_id(cfg, nominal, variant, dur, c, seed, pt),
                    )
                )
    return cfg, nominal, runs


def _metric_values(m: Mapping[str, Any]) -> dict[str, float]:
    att, pos = m["attitude"], m["position"]
    errs = [att[a]["max_abs_err_rad"] for a in ("roll", "pitch", "yaw")]
    return {
        "rmse_3d_m": pos["rmse_3d_m"],
        "rmse_n_m": pos["rmse_m"][0],
        "rmse_e_m": pos["rmse_m"][1],
        "rmse_d_m": pos["rmse_m"][2],
        "rmse_3d_late_m": pos["rmse_3d_late_m"],
        "max_pos_err_m": float(max(pos["max_abs_err_m"])),
        "max_tilt_rad": m["tilt"]["max_rad"],
        "max_att_err_rad": float(max(errs)),
        "roll_max_abs_err_rad": errs[0],
        "pitch_max_abs_err_rad": errs[1],
        "yaw_max_abs_err_rad": errs[2],
        "roll_settle_worst_s": att["roll"]["settle_worst_s"],
        "pitch_settle_worst_s": att["pitch"]["settle_worst_s"],
        "yaw_settle_worst_s": att["yaw"]["settle_worst_s"],
        "angle_constraint_active_frac": m["angle_constraint_active_frac"],
        "rotor_saturation_frac": m["saturation"]["any"],
        "max_wind_m_s": m["max_wind_m_s"],
        "non_finite_outputs": float(m["non_finite_outputs"]),
        "wall_time_s": m["wall_time_s"],
        "realtime_factor": m["realtime_factor"],
    }


def _classify(values: Mapping[str, float], camp: CampaignConfig) -> tuple[str, bool]:
    """(outcome, in_tolerance) of a run that produced metrics."""
    o, tol = camp.outcome, camp.tolerance
    key = ("rmse_3d_m", "max_tilt_rad", "max_pos_err_m", "max_att_err_rad")
    if not all(math.isfinite(values[k]) for k in key):
        return "lost", False
    if (
        values["max_tilt_rad"] > math.radians(o.lost_tilt_deg)
        or values["max_pos_err_m"] > o.lost_position_error_m
    ):
        return "lost", False
    inside = (
        values["rmse_3d_m"] <= tol.rmse_3d_m and values["max_att_err_rad"] <= tol.max_att_err_rad
    )
    return "ok", inside


def _reclassify(row: dict[str, Any], camp: CampaignConfig) -> dict[str, Any]:
    if row.get("outcome") not in ("ok", "lost"):
        return row
    values = {k: (math.nan if row.get(k) is None else float(row[k])) for k, _ in METRIC_COLUMNS}
    outcome, inside = _classify(values, camp)
    return {**row, "outcome": outcome, "in_tolerance": inside}


def make_row(
    camp: CampaignConfig, t: RunTask, out: RunOutput | RunFailure, engine: str
) -> dict[str, Any]:
    """The table row of one finished run (metrics None when the run produced none)."""
    point = dict(t.point)
    row: dict[str, Any] = {
        "run_id": t.run_id,
        "campaign": camp.name,
        "scenario": t.cfg.name,
        "variant": t.variant,
        "duration_s": t.duration_s,
        "controller": t.label,
        "seed": t.seed,
    }
    for name in PARAMS:
        row[f"p_{name}"] = point.get(name)
    if isinstance(out, RunFailure):
        row.update({"outcome": out.kind, "in_tolerance": False, "message": out.message})
        row.update({k: None for k, _ in METRIC_COLUMNS})
        row["wind_sha256"] = None
    else:
        values = _metric_values(out.metrics)
        outcome, inside = _classify(values, camp)
        row.update({"outcome": outcome, "in_tolerance": inside, "message": ""})
        row.update({k: (None if not math.isfinite(v) else v) for k, v in values.items()})
        row["wind_sha256"] = out.wind_sha256
    row["engine"] = engine
    row["finished_unix_s"] = time.time()
    return row


def read_journal(out_dir: Path) -> tuple[dict[str, dict[str, Any]], int]:
    """The journal's rows by run_id (a later row of a run wins) and the count of lines that
    could not be read (a line torn by a kill mid-write)."""
    rows: dict[str, dict[str, Any]] = {}
    bad = 0
    path = out_dir / JOURNAL
    if not path.exists():
        return rows, 0
    with path.open("r", encoding="utf-8", errors="replace") as fh:
        for line in fh:
            try:
                row = json.loads(line)
                rows[str(row["run_id"])] = row
            except (ValueError, KeyError, TypeError):
                bad += 1
    return rows, bad


def _schema() -> Any:
    import pyarrow as pa

    fields = [
        ("run_id", pa.string()),
        ("campaign", pa.string()),
        ("scenario", pa.string()),
        ("variant", pa.string()),
        ("duration_s", pa.float64()),
        ("controller", pa.string()),
        ("seed", pa.int64()),
        *((f"p_{n}", pa.float64()) for n in PARAMS),
        ("outcome", pa.string()),
        ("in_tolerance", pa.bool_()),
        ("message", pa.string()),
        *((k, pa.float64()) for k, _ in METRIC_COLUMNS),
        ("wind_sha256", pa.string()),
        ("engine", pa.string()),
        ("finished_unix_s", pa.float64()),
    ]
    units = {k: u for k, u in METRIC_COLUMNS} | {f"p_{n}": p.unit for n, p in PARAMS.items()}
    return pa.schema(
        [pa.field(k, t, metadata={"unit": units[k]} if k in units else None) for k, t in fields]
    )


def write_parquet(rows: Iterable[Mapping[str, Any]], path: Path) -> None:
    """All ``rows`` to ``path`` atomically (a reader sees the old table or the new one)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    schema = _schema()
    cols = {f.name: [r.get(f.name) for r in rows] for f in schema}
    table = pa.Table.from_pydict(cols, schema=schema)
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


def run_campaign(
    camp: CampaignConfig,
    out_dir: str | Path,
    *,
    engine: Engine | None = None,
    progress: bool = True,
    report: bool = True,
    max_runs: int | None = None,
    clock: Callable[[], float] = time.monotonic,
) -> dict[str, Any]:
    """Run what ``out_dir`` does not hold yet; returns a summary (counts, wall time, runs/s,
    the report's files). ``max_runs`` stops after that many new runs (a partial campaign,
    resumable like a killed one)."""
    from tqdm import tqdm

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    _cfg, _nominal, runs = expand(camp)
    have, torn = read_journal(out)
    ids = {r.run_id for r in runs}
    finished, todo = _pending(runs, have, ids, max_runs)
    eng = engine or LocalEngine(1)
    # Outcome and tolerance follow the campaign file as it is now (its [outcome] and
    # [tolerance] may have been edited since those runs): they are recomputed from the
    # stored metrics, which do not depend on them.
    rows = {k: _reclassify(v, camp) for k, v in have.items() if k in ids}
    t0 = clock()
    last_snapshot = [t0]
    bar = tqdm(
        total=len(runs),
        initial=len(finished),
        desc=camp.name,
        unit="run",
        file=sys.stderr,
        disable=not progress,
        smoothing=0.1,
    )

    _end_torn_line(out / JOURNAL)
    with (out / JOURNAL).open("a", encoding="utf-8") as journal:

        def done(task: RunTask, res: RunOutput | RunFailure) -> None:
            row = make_row(camp, task, res, eng.name)
            journal.write(json.dumps(row, allow_nan=False) + "\n")
            journal.flush()
            os.fsync(journal.fileno())
            rows[task.run_id] = row
            bar.update(1)
            if clock() - last_snapshot[0] >= SNAPSHOT_EVERY_S:
                write_parquet(_ordered(rows, runs), out / TABLE)
                last_snapshot[0] = clock()

        try:
            eng.run(todo, done)
        finally:
            bar.close()
            write_parquet(_ordered(rows, runs), out / TABLE)
    wall = clock() - t0
    summary: dict[str, Any] = {
        **_peak_memory_mb(),
        "campaign": camp.name,
        "runs_total": len(runs),
        "runs_skipped": len(finished),
        "runs_done_now": len(todo),
        "runs_in_table": len(rows),
        "torn_journal_lines": torn,
        "engine": eng.name,
        "workers": eng.workers,
        "wall_time_s": wall,
        "runs_per_s": len(todo) / wall if wall > 0 else math.nan,
        "outcomes": _count(rows.values(), "outcome"),
        "files": [JOURNAL, TABLE],
    }
    if report and len(rows) == len(runs):
        from hmmpc_offboard.evaluation.campaign_report import write_campaign_report

        summary["files"] += write_campaign_report(camp, list(_ordered(rows, runs)), out)
    return summary


def _pending(
    runs: list[RunTask], have: Mapping[str, Mapping[str, Any]], ids: set[str], max_runs: int | None
) -> tuple[set[str], list[RunTask]]:
    """The runs the journal holds finished (a crashed one is run again), and the runs to do
    now (at most ``max_runs``)."""
    finished = {k for k, r in have.items() if k in ids and r.get("outcome") != "crashed"}
    todo = [r for r in runs if r.run_id not in finished]
    return finished, (todo if max_runs is None else todo[:max_runs])


def _peak_memory_mb() -> dict[str, float]:
    """Peak resident memory of this process and of its largest finished child (the local
    pool's workers; Ray's workers are not our children and are not counted)."""
    import resource

    kb = 1024.0  # ru_maxrss is in KiB on Linux
    return {
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / kb,
        "peak_child_rss_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / kb,
    }


def _end_torn_line(path: Path) -> None:
    """A kill mid-write leaves a last line without its newline: end it, so the next row
    starts a line of its own instead of being glued to the torn one (and lost with it)."""
    if path.exists() and path.stat().st_size:
        with path.open("rb+") as fh:
            fh.seek(-1, os.SEEK_END)
            if fh.read(1) != b"\n":
                fh.write(b"\n")


def _ordered(rows: Mapping[str, dict[str, Any]], runs: list[RunTask]) -> list[dict[str, Any]]:
    """The rows in the campaign's run order (the table does not depend on finishing order)."""
    return [rows[r.run_id] for r in runs if r.run_id in rows]


def _count(rows: Iterable[Mapping[str, Any]], key: str) -> dict[str, int]:
    out: dict[str, int] = {}
    for r in rows:
        out[str(r.get(key))] = out.get(str(r.get(key)), 0) + 1
    return out
