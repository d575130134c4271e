"""``hmmpc tune``: identify the autopilot in flight, write tuned files, fly them, compare.

Owns the sequence and its I/O (the decisions are `tuning`'s, the fit `identify`'s):

1. ``identification``: fly the identification mission (``configs/missions/rate_steps_tune.toml``:
   a hover with body-rate doublets) with the base vehicle and controller files;
2. ``fit``: the rate loop per axis and the hover thrust from its log (`identify.identify`),
   refused with every reason when `tuning.refusal` finds one;
3. ``files``: ``DIR/vehicle.toml`` and ``DIR/controller.toml``, each read back the way
   ``hmmpc fly`` reads it;
4. ``untuned hover`` and 5. ``tuned hover``: the same hover mission with the base files and
   with the written ones;
6. the before / after table (`tuning.table_lines`), printed and in ``DIR/tune.json``, and
   whether the tuned hover is worse on position RMSE or a body-rate RMS (`tuning.worse`:
   said, not an error; the files stay written).

Every flight is `app.fly`, the flight ``hmmpc fly`` makes, with the caller's connection
options; its log goes into ``DIR``. The untuned hover is flown, not cut from the
identification flight: that flight hovers undisturbed only for the 6 s before its first
doublet, and between doublets it is recovering from one, so it is not the hover the tuned
files are compared on. A step that fails raises `TuneStopped` (its step, the reason and the
exit code: 1 a flight, 3 the fit or the files) after ``DIR/tune.json`` says where it stopped;
what was written stays. Configuration errors (a missing file, a bad value) are raised before
the first flight, as `ConfigError`.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any, TextIO

from hmmpc_common import configs
from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.errors import ConfigError, LinkError
from hmmpc_offboard.identify import TRUSTED_R2, Identification, identify
from hmmpc_offboard.runtime.app import FlyOptions, _runner_config, fly, summary_lines
from hmmpc_offboard.runtime.config import load_runner_config
from hmmpc_offboard.runtime.flightlog import read_log
from hmmpc_offboard.runtime.missions import load_mission
from hmmpc_offboard.runtime.runner import RunResult
from hmmpc_offboard.tuning import WORSE_BY, before_after, refusal, table_lines, tuned_files, worse

__all__ = ["EXIT_FLIGHT", "EXIT_REFUSED", "TuneOptions", "TuneStopped", "tune"]

EXIT_FLIGHT = 1  # a flight did not complete (as `hmmpc fly`)
EXIT_REFUSED = 3  # the fit, or the files from it, refused
IDENT_MISSION = configs.packaged("missions", "rate_steps_tune.toml")
HOVER_MISSION = configs.packaged("missions", "hover.toml")

FlyFn = Callable[[FlyOptions], tuple[RunResult, Path | None]]


class TuneStopped(Exception):
    """A step failed: ``step`` names it, ``code`` is the exit code, the message why."""

    def __init__(self, step: str, message: str, code: int) -> None:
        super().__init__(message)
        self.step = step
        self.code = code


@dataclass(frozen=True)
class TuneOptions:
    """``flight``: the connection options of every flight; its ``vehicle`` and
    ``controller`` are the base (untuned) files, its ``mission`` and ``log`` are ignored."""

    flight: FlyOptions
    out_dir: Path
    ident_mission: str = str(IDENT_MISSION)
    hover_mission: str = str(HOVER_MISSION)
    min_r2: float = TRUSTED_R2


def tune(
    opts: TuneOptions, *, stream: TextIO | None = None, fly_fn: FlyFn | None = None
) -> dict[str, Any]:
    """Run the six steps (module doc); returns what ``DIR/tune.json`` holds. ``fly_fn``
    replaces `app.fly` (tests)."""
    stream = stream or sys.stdout
    fly_one: FlyFn = fly_fn or (lambda o: fly(o, stream=stream))
    base_vehicle = load_vehicle(opts.flight.vehicle)
    base_ctrl = _runner_config(opts.flight.controller)
    if base_ctrl.output != "rate":
        raise ConfigError(
            f"--controller {opts.flight.controller}: output = {base_ctrl.output!r}; the "
            "identification flight needs body-rate setpoints (output = 'rate')"
        )
    for spec in (opts.ident_mission, opts.hover_mission):
        load_mission(spec)  # a bad mission fails before the first flight
    out = opts.out_dir
    out.mkdir(parents=True, exist_ok=True)
    report: dict[str, Any] = {
        "status": "running",
        "base": {"vehicle": str(opts.flight.vehicle), "controller": str(opts.flight.controller)},
        "min_r2": opts.min_r2,
        "logs": {},
        "files": {},
    }
    try:
        _steps(opts, report, base_vehicle, base_ctrl, stream, fly_one)
    except TuneStopped as exc:
        report.update(status="stopped", step=exc.step, reason=str(exc), exit_code=exc.code)
        _write_json(out / "tune.json", report)
        raise
    report["status"] = "done"
    _write_json(out / "tune.json", report)
    stream.write(f"hmmpc tune: wrote {out}/: {', '.join(_written(report))}, tune.json\n")
    return report


def _steps(
    opts: TuneOptions,
    report: dict[str, Any],
    base_vehicle: Any,
    base_ctrl: Any,
    stream: TextIO,
    fly_one: FlyFn,
) -> None:
    out, base = opts.out_dir, opts.flight
    ident_log = out / "identification.csv"
    _flight("identification", replace(base, mission=opts.ident_mission, log=ident_log),
            report, stream, fly_one)  # fmt: skip
    ident = _fit(ident_log, opts.min_r2, report, stream)
    try:  # e.g. a hover thrust outside what the runtime accepts
        files = tuned_files(
            ident,
            base_vehicle,
            base_ctrl,
            vehicle_name=Path(base.vehicle).name,
            controller_name=Path(str(base.controller)).name,
            log_name=ident_log.name,
            sha256=hashlib.sha256(ident_log.read_bytes()).hexdigest(),
        )
    except (ConfigError, ValueError) as exc:
        raise TuneStopped("files", f"no files written: {exc}", EXIT_REFUSED) from exc
    vehicle_path, ctrl_path = out / "vehicle.toml", out / "controller.toml"
    for path, text in ((vehicle_path, files.vehicle_toml), (ctrl_path, files.controller_toml)):
        path.write_text(text, encoding="utf-8")
        report["files"][path.stem] = str(path)
    try:  # what `hmmpc fly --vehicle / --controller` will read
        load_vehicle(vehicle_path)
        load_runner_config(ctrl_path)
    except (ConfigError, ValueError) as exc:  # pragma: no cover - the writers check it
        raise TuneStopped("files", f"a written file does not load: {exc}", EXIT_REFUSED) from exc
    stream.write(f"hmmpc tune: wrote {vehicle_path} and {ctrl_path}\n")
    hover = replace(base, mission=opts.hover_mission)
    untuned_log, tuned_log = out / "hover_untuned.csv", out / "hover_tuned.csv"
    _flight("untuned hover", replace(hover, log=untuned_log), report, stream, fly_one)
    tuned = replace(hover, log=tuned_log, vehicle=vehicle_path, controller=str(ctrl_path))
    _flight("tuned hover", tuned, report, stream, fly_one)
    _compare(untuned_log, tuned_log, report, stream)


def _flight(
    step: str, fo: FlyOptions, report: dict[str, Any], stream: TextIO, fly_one: FlyFn
) -> None:
    """One flight through `app.fly`; `TuneStopped` unless it completed."""
    stream.write(
        f"hmmpc tune: {step} flight ({Path(str(fo.mission)).name}, vehicle "
        f"{Path(fo.vehicle).name}, controller {Path(str(fo.controller)).name}) -> {fo.log}\n"
    )
    stream.flush()
    assert fo.log is not None
    report["logs"][step.replace(" ", "_")] = str(fo.log)
    try:
        res, _ = fly_one(fo)
    except LinkError as exc:
        raise TuneStopped(step, f"{step} flight: {exc} (log: {fo.log})", EXIT_FLIGHT) from exc
    for line in summary_lines(res):
        stream.write(line + "\n")
    if not res.ok:
        raise TuneStopped(
            step,
            f"{step} flight did not complete: {res.outcome} - {res.reason} (log: {fo.log})",
            EXIT_FLIGHT,
        )


def _fit(log: Path, min_r2: float, report: dict[str, Any], stream: TextIO) -> Identification:
    """The fit of the identification log, printed and reported; `TuneStopped` when refused."""
    try:
        ident = identify(read_log(log))
    except (ConfigError, ValueError) as exc:  # no rate setpoints, too few rows, no log
        raise TuneStopped("fit", f"{log}: {exc}", EXIT_REFUSED) from exc
    threshold = max(min_r2, TRUSTED_R2)
    stream.write(
        f"hmmpc tune: fit of {log.name}: {ident.rows} rows of body-rate setpoints, tick "
        f"{1e3 * ident.dt_s:.1f} ms (R^2 needed: {threshold:g})\n"
    )
    for f in ident.axes:
        stream.write(
            f"  {f.axis}: delay {1e3 * f.delay_s:5.1f} ms  lag {1e3 * f.tau_s:6.1f} ms  "
            f"gain {f.gain:5.2f}  R^2 {f.r2:.3f}\n"
        )
    if ident.hover_thrust is not None:
        stream.write(f"  hover thrust {ident.hover_thrust:.4f} ({ident.hover_rows} rows)\n")
    report["identification"] = _finite(asdict(ident))
    bad = refusal(ident, min_r2=min_r2)
    if bad:
        raise TuneStopped(
            "fit",
            f"the fit of {log} is too poor to tune from: {'; '.join(bad)}. No vehicle or "
            "controller file written. Fly the identification again in calmer conditions or "
            "with larger doublets (the mission's [excitation] amplitude_rad_s)",
            EXIT_REFUSED,
        )
    return ident


def _compare(untuned: Path, tuned: Path, report: dict[str, Any], stream: TextIO) -> None:
    """Score both hovers over their MISSION rows; print and report the table."""
    from hmmpc_offboard.realsitl.metrics import flight_metrics

    before, after = flight_metrics(untuned), flight_metrics(tuned)
    rows = before_after(before, after)
    report["untuned"], report["tuned"] = _finite(before), _finite(after)
    report["table"] = _finite(rows)
    stream.write("hmmpc tune: before / after (the hover's MISSION rows)\n")
    for line in table_lines(rows):
        stream.write(line + "\n")
    bad = worse(rows)
    report["worse"] = bad
    if bad:  # said, not refused: the files are written and the user decides
        stream.write(
            f"hmmpc tune: the tuned hover is WORSE by more than {100 * WORSE_BY:.0f} % on: "
            f"{', '.join(bad)}; check the fit above before flying the files\n"
        )
    else:
        stream.write(
            f"hmmpc tune: the tuned hover is no worse (within {100 * WORSE_BY:.0f} %) on "
            "position RMSE and body-rate RMS\n"
        )


def _written(report: dict[str, Any]) -> list[str]:
    return [Path(p).name for p in (*report["logs"].values(), *report["files"].values())]


def _finite(obj: Any) -> Any:
    """``obj`` with NaN / inf as None (JSON has neither), tuples as lists."""
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def _write_json(path: Path, report: dict[str, Any]) -> None:
    path.write_text(json.dumps(_finite(report), indent=2) + "\n", encoding="utf-8")
