"""What ``hmmpc fly`` does, apart from argument parsing.

Owns the one assembly of a flight from user inputs (connection string, vehicle, controller
config, mission) for both backends: the pymavlink `ClientLink` + `Runner` here, the MAVSDK link +
flight from `mavsdk_flight.prepare_mavsdk` (which takes the same `assembly.FlightParts`);
Ctrl-C handling (first: land, second: hold and exit; SIGTERM and SIGHUP -- systemd or docker
stopping it, a dropped SSH session -- the same) and live progress lines. Product
code: it imports nothing of `sim_bridge` (the demo, which starts the bundled SITL, is
`runtime.demo`).
"""

from __future__ import annotations

import math
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, TextIO

from hmmpc_common import configs
from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.mavlink.connection import parse_client_connection
from hmmpc_offboard.runtime.assembly import FlightParts, PreparedFlight, design_meta, flight_log
from hmmpc_offboard.runtime.config import RunnerConfig, load_runner_config
from hmmpc_offboard.runtime.designs import AutopilotDesigns, DesignChoice, user_choice
from hmmpc_offboard.runtime.missions import Mission, load_mission
from hmmpc_offboard.runtime.runner import Runner, RunResult
from hmmpc_offboard.runtime.supervisor import FlightSupervisor

__all__ = ["BACKENDS", "FlyOptions", "ProgressPrinter", "fly", "summary_lines"]

BACKENDS = ("pymavlink", "mavsdk")
# Handled as Ctrl-C (first: land, confirmed; a second of any of them: hold and exit).
INTERRUPT_SIGNALS = tuple(
    getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n)
)

ROOT = Path(__file__).resolve().parents[2]  # the folder holding the packages (PYTHONPATH)


class ProgressPrinter:
    """One status line per ``interval_s`` of wall time: phase, time, error, mode."""

    def __init__(self, stream: TextIO | None = None, interval_s: float = 1.0) -> None:
        # Resolved at call time, not import time: sys.stdout may have been replaced since.
        self.stream = stream if stream is not None else sys.stdout
        self.interval_s = interval_s
        self._last = -math.inf
        self._phase = ""
        self.failed = False  # the stream went away (a dropped terminal): printing stopped

    def _write(self, text: str) -> None:
        """Print, unless the stream is gone: a closed terminal (SIGHUP's EIO) or pipe
        (EPIPE) must never end a flight."""
        if self.failed:
            return
        try:
            self.stream.write(text)
            self.stream.flush()
        except (OSError, ValueError):
            self.failed = True

    def __call__(self, d: dict[str, Any]) -> None:
        if "note" in d:  # a one-off remark (e.g. what the controller design adapted)
            self._write(f"  note: {d['note']}\n")
            return
        now = time.monotonic()
        if now - self._last < self.interval_s and d["phase"] == self._phase:
            return
        self._last, self._phase = now, d["phase"]
        tm = d.get("t_mission_s")
        when = (
            f"{tm:5.1f}/{d['mission_s']:.0f} s"
            if tm is not None and d["phase"] == "MISSION"
            else f"t {d['t_s']:6.1f} s"
        )
        err = f"err {d['err_m']:.3f} m" if d.get("err_m") is not None else "err   -  "
        alt = f"alt {d['alt_m']:5.1f} m" if d.get("alt_m") is not None else ""
        self._write(
            f"  [{d['phase']:<13}] {when}  {err}  {alt}  {d['mode']}"
            f"{' armed' if d['armed'] else ''}  hover {d['hover']:.3f}\n"
        )


@dataclass
class FlyOptions:
    connect: str
    vehicle: Path
    # configs/controllers TOML or a name; None: the design for the autopilot (`designs`)
    controller: str | RunnerConfig | None = None
    mission: str | None = None
    log: Path | None = None
    time_scale: float = 1.0
    target_system: int | None = None
    source_system: int = 245
    source_component: int = 190
    heartbeat: str = "gcs"
    signing_key: str | None = None
    baud: int | None = None
    backend: str = "pymavlink"
    ardupilot_gps: bool = True
    connect_timeout_s: float = 30.0
    quiet: bool = False


def _design(opts: FlyOptions, model: Any) -> tuple[DesignChoice, AutopilotDesigns | None]:
    """The design flown and, with no ``--controller``, the candidates the heartbeat chooses
    among (each designed now, before any link opens). The MAVSDK backend flies PX4 only:
    its design is PX4's, known before connecting (it designs before connecting itself)."""
    if opts.controller is not None:
        return user_choice(opts.controller), None
    designs = AutopilotDesigns(model)
    if opts.backend == "mavsdk":
        choice = designs.choose("px4")
        line = choice.line.replace("chosen for PX4", "chosen for PX4, the MAVSDK backend's")
        return replace(choice, line=line), None
    designs.prebuild()
    # Until the heartbeat names the autopilot (the log's metadata of a flight that never
    # heard one says so: no file).
    pending = DesignChoice(designs.cfgs[None], None, "autopilot", "controller: not chosen yet")
    return pending, designs


def _runner_config(spec: str | RunnerConfig | None) -> RunnerConfig:
    from hmmpc_offboard.control.factory import CONTROLLERS

    if isinstance(spec, RunnerConfig):
        return spec
    if spec is None:
        return RunnerConfig()
    if spec in CONTROLLERS:
        return RunnerConfig(controller=spec)
    return load_runner_config(configs.resolve(spec, "controllers"))


def _mission(spec: str | None) -> Mission:
    return load_mission(configs.resolve(spec or "hover.toml", "missions"))


def fly(opts: FlyOptions, *, stream: TextIO | None = None) -> tuple[RunResult, Path | None]:
    """Fly one mission; returns the result and the log path."""
    return _fly(opts, _mission(opts.mission), stream or sys.stdout), opts.log


def _fly(
    opts: FlyOptions,
    mission: Mission,
    stream: TextIO,
    on_open: Callable[[], None] | None = None,
    latencies_out: list[float] | None = None,
) -> RunResult:
    """The one assembly of a flight, for both backends: vehicle -> model, controller config,
    log, progress, Ctrl-C / SIGTERM / SIGHUP; the backend contributes its link and flight
    object. ``on_open``
    runs once our side of the link is open (the demo starts the bridge there: the autopilot
    speaks first on UDP)."""
    from hmmpc_offboard.model import NominalModel

    if opts.backend not in BACKENDS:
        raise ConfigError(f"--backend {opts.backend}: allowed {', '.join(BACKENDS)}")
    spec = parse_client_connection(opts.connect, baud=opts.baud)
    model = NominalModel.from_params(load_vehicle(opts.vehicle))
    design, designs = _design(opts, model)
    parts = FlightParts(
        opts=opts,
        spec=spec,
        model=model,
        cfg=design.cfg,
        mission=mission,
        progress=None if opts.quiet else ProgressPrinter(stream),
        design=design,
    )
    open_once = _Once(on_open)
    if opts.backend == "mavsdk":
        from hmmpc_offboard.runtime.mavsdk_flight import prepare_mavsdk

        prepared = prepare_mavsdk(parts)
    else:
        prepared = _prepare_pymavlink(parts, designs, open_once)
    # Python only lets the main thread install signal handlers (a flight run from a worker
    # thread, e.g. a test or a GUI, keeps the caller's Ctrl-C behaviour).
    in_main = threading.current_thread() is threading.main_thread()
    previous = {sig: signal.getsignal(sig) for sig in INTERRUPT_SIGNALS} if in_main else {}
    try:
        open_once()
        if in_main:
            # Before asyncio.run (MAVSDK): it keeps a SIGINT handler that is not Python's.
            handler = _signal_handler(prepared.flight, stream)
            for sig in INTERRUPT_SIGNALS:
                signal.signal(sig, handler)
        if not opts.quiet:
            flown = prepared.design or design
            stream.write(
                f"hmmpc fly{prepared.banner}: {flown.cfg.controller} -> {prepared.target} "
                f"({mission.name}, {mission.duration_s:g} s)\n{flown.line}\n"
            )
        return prepared.run()
    finally:
        for sig, prev in previous.items():
            signal.signal(sig, prev if prev is not None else signal.SIG_DFL)
        prepared.close()
        if latencies_out is not None:
            latencies_out.extend(prepared.flight.latencies_s)


def _prepare_pymavlink(
    parts: FlightParts, designs: AutopilotDesigns | None, on_open: Callable[[], None]
) -> PreparedFlight:
    """The link and the `Runner`. With ``designs`` (no ``--controller``) the link is opened,
    the autopilot's first heartbeat heard, and the Runner built with the design it names,
    its controllers the ones designed before the link opened."""
    from hmmpc_offboard.mavlink.link import load_signing_key, open_link

    opts = parts.opts
    key = load_signing_key(opts.signing_key) if opts.signing_key is not None else None
    log = flight_log(parts, str(parts.spec))
    if designs is not None and log is not None:
        log.open()  # a log that cannot be written fails before anything is heard
    link = open_link(
        parts.spec,
        source_system=opts.source_system,
        source_component=opts.source_component,
        target_system=opts.target_system,
        heartbeat_type=opts.heartbeat,
        signing_key=key,
        time_scale=opts.time_scale,
    )

    def runner_for(p: FlightParts) -> Runner:
        return Runner(
            link,
            p.model,
            p.mission,
            p.cfg,
            log=log,
            time_scale=opts.time_scale,
            ardupilot_gps=opts.ardupilot_gps,
            progress=p.progress,
            connect_timeout_s=opts.connect_timeout_s,
            controller_factory=None if designs is None else designs.factory(lambda: runner.cfg),
        )

    if designs is not None:
        try:
            on_open()
            hb = link.wait_heartbeat(opts.connect_timeout_s)
        except BaseException:
            try:  # the log ends as the Runner's own set-up ends it: "aborted", naming why
                runner_for(parts).close()
            finally:
                link.close()
            raise
        parts = replace(parts, **_chosen(designs, hb.autopilot))
        if log is not None:
            log.update_meta(**design_meta(parts))
    runner = runner_for(parts)
    return PreparedFlight(runner, str(parts.spec), runner.run, link.close, design=parts.design)


def _chosen(designs: AutopilotDesigns, autopilot_id: int) -> dict[str, Any]:
    """`FlightParts` fields for the design the heartbeat's ``autopilot`` id names."""
    from hmmpc_offboard.mavlink.profiles import make_profile

    try:
        profile: str | None = make_profile(autopilot_id).name
    except ConfigError:
        profile = None  # the Runner's set-up refuses it, naming it
    design = designs.choose(profile, autopilot_id)
    return {"cfg": design.cfg, "design": design}


class _Once:
    """``fn`` (None: nothing) at the first call only."""

    def __init__(self, fn: Callable[[], None] | None) -> None:
        self.fn = fn

    def __call__(self) -> None:
        fn, self.fn = self.fn, None
        if fn is not None:
            fn()


def _signal_name(sig: int) -> str:
    """What a user calls the signal: Ctrl-C for SIGINT, else its name."""
    if sig == signal.SIGINT:
        return "Ctrl-C"
    try:
        return signal.Signals(sig).name
    except ValueError:
        return f"signal {sig}"


def _signal_handler(flight: FlightSupervisor, stream: TextIO) -> Callable[[int, Any], None]:
    """SIGINT, SIGTERM, SIGHUP -> ``flight.interrupt(name)`` (first: land, second: hold and
    exit), said on ``stream`` (a stream gone with the terminal is not an error)."""

    def on_signal(sig: int, _frame: Any) -> None:
        name = _signal_name(sig)
        flight.interrupt(name)
        text = (
            f"\n  {name}: landing (again: hold and exit)\n"
            if flight.interrupts == 1
            else f"\n  {name}: hold and exit\n"
        )
        try:
            stream.write(text)
            stream.flush()
        except (OSError, ValueError):
            pass

    return on_signal


def summary_lines(res: RunResult) -> list[str]:
    s = res.stats
    out = [f"  outcome: {res.outcome} - {res.reason}"]
    if res.safe_mode:
        how = "confirmed" if res.confirmed else "NOT confirmed"
        line = f"  safe mode: {res.safe_mode} ({how} by heartbeat)"
        # PX4 returns to the user-intended mode once a landing has disarmed: the mode it
        # reports at the end is then not the one the flight ended in (seen on PX4 SIH).
        if res.final_mode and res.final_mode != res.safe_mode:
            line += f"; the autopilot reports {res.final_mode} now"
        out.append(line)
    if res.mission_rmse_m:
        r = res.mission_rmse_m
        out.append(
            f"  mission position RMSE  N {r[0]:.3f}  E {r[1]:.3f}  D {r[2]:.3f} m "
            f"(norm {math.sqrt(sum(x * x for x in r)):.3f} m; estimate vs reference)"
        )
    if res.truth_rmse_m:
        r = res.truth_rmse_m
        out.append(
            f"  true position RMSE     N {r[0]:.3f}  E {r[1]:.3f}  D {r[2]:.3f} m "
            f"(norm {math.sqrt(sum(x * x for x in r)):.3f} m; SITL ground truth vs reference)"
        )
    out.append(
        f"  ticks {s['ticks']}, missed {s['missed_ticks']}, telemetry-in -> setpoint-out "
        f"median {1e3 * s['latency_median_s']:.2f} ms, p99 {1e3 * s['latency_p99_s']:.2f} ms"
    )
    out.append(f"  hover thrust {s['hover_thrust']:.3f}, fallback used: {s['fallback_used']}")
    return out
