"""What ``hmmpc fly`` and ``hmmpc demo`` do, apart from argument parsing.

Owns assembling a flight from user inputs (connection string, vehicle, controller config,
mission) into a `Link` + `Runner` + `FlightLog`, Ctrl-C handling (first: land, second: hold
and exit), live progress lines, and the demo: the bundled bridge started as a subprocess on
loopback (PX4 SITL's port layout, ``--speed`` x real time), the paper's helix flown over
MAVLink in Dryden wind, the log and its plots written, and the tracking compared with the
in-process simulation of the same controller, helix, wind file and seed. The demo requests the
SITL's ground truth: the comparison uses the TRUE trajectory's RMSE (what the in-process
simulation measures), the estimate-based one is printed beside it.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from hmmpc_offboard.errors import ConfigError, LinkError
from hmmpc_offboard.mavlink.connection import parse_connection
from hmmpc_offboard.runtime.config import RunnerConfig, load_runner_config
from hmmpc_offboard.runtime.flightlog import FlightLog
from hmmpc_offboard.runtime.missions import Mission, load_mission
from hmmpc_offboard.runtime.runner import LOG_COLUMNS, Phase, Runner, RunResult
from hmmpc_offboard.runtime.supervisor import FlightSupervisor

__all__ = ["FlyOptions", "ProgressPrinter", "demo", "fly"]

ROOT = Path(__file__).resolve().parents[2]


class ProgressPrinter:
    """One status line per ``interval_s`` of wall time: phase, time, error, mode."""

    def __init__(self, stream: TextIO | None = None, interval_s: float = 1.0) -> None:
        # Resolved at call time, not import time: sys.stdout may have been replaced since.
        self.stream = stream if stream is not None else sys.stdout
        self.interval_s = interval_s
        self._last = -math.inf
        self._phase = ""

    def __call__(self, d: dict[str, Any]) -> None:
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
        self.stream.write(
            f"  [{d['phase']:<13}] {when}  {err}  {alt}  {d['mode']}"
            f"{' armed' if d['armed'] else ''}  hover {d['hover']:.3f}\n"
        )
        self.stream.flush()


@dataclass
class FlyOptions:
    connect: str
    vehicle: Path
    controller: str | RunnerConfig | None = None  # configs/controllers TOML or a name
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


def _runner_config(spec: str | RunnerConfig | None) -> RunnerConfig:
    from hmmpc_offboard.controllers import CONTROLLERS

    if isinstance(spec, RunnerConfig):
        return spec
    if spec is None:
        return RunnerConfig()
    if spec in CONTROLLERS:
        return RunnerConfig(controller=spec)
    return load_runner_config(spec)


def _mission(spec: str | None) -> Mission:
    if spec is None:
        spec = str(ROOT / "configs/missions/hover.toml")
    return load_mission(spec)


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
    """Build link + runner + log and fly. ``on_open`` runs once our port is bound (the demo
    starts the bridge there: the autopilot speaks first on UDP)."""
    from hmmpc_offboard.mavlink.link import load_signing_key, open_link
    from hmmpc_offboard.model import NominalModel
    from sim_bridge.params import load_vehicle

    if opts.backend == "mavsdk":
        from hmmpc_offboard.runtime.mavsdk_flight import fly_mavsdk

        return fly_mavsdk(opts, mission, stream, on_open, latencies_out)
    if opts.backend != "pymavlink":
        raise ConfigError(f"--backend {opts.backend}: allowed pymavlink, mavsdk")
    spec = parse_connection(opts.connect, baud=opts.baud)
    params = load_vehicle(opts.vehicle)
    model = NominalModel.from_params(params)
    cfg = _runner_config(opts.controller)
    key = load_signing_key(opts.signing_key) if opts.signing_key is not None else None
    log = _flight_log(opts, cfg, mission, str(spec))
    link = open_link(
        spec,
        source_system=opts.source_system,
        source_component=opts.source_component,
        target_system=opts.target_system,
        heartbeat_type=opts.heartbeat,
        signing_key=key,
        time_scale=opts.time_scale,
    )
    if on_open is not None:
        try:
            on_open()
        except BaseException:
            link.close()
            raise
    runner = Runner(
        link,
        model,
        mission,
        cfg,
        log=log,
        time_scale=opts.time_scale,
        ardupilot_gps=opts.ardupilot_gps,
        progress=None if opts.quiet else ProgressPrinter(stream),
        connect_timeout_s=opts.connect_timeout_s,
    )
    previous = signal.getsignal(signal.SIGINT)
    # Python only lets the main thread install signal handlers (a flight run from a worker
    # thread, e.g. a test or a GUI, keeps the caller's Ctrl-C behaviour).
    in_main = threading.current_thread() is threading.main_thread()
    if in_main:
        signal.signal(signal.SIGINT, _sigint_handler(runner, stream))
    try:
        if not opts.quiet:
            stream.write(
                f"hmmpc fly: {cfg.controller} -> {spec} ({mission.name}, "
                f"{mission.duration_s:g} s)\n"
            )
        return runner.run()
    finally:
        if in_main:
            signal.signal(signal.SIGINT, previous)
        link.close()
        if latencies_out is not None:
            latencies_out.extend(runner.latencies_s)


def _sigint_handler(flight: FlightSupervisor, stream: TextIO) -> Callable[[int, Any], None]:
    """SIGINT -> ``flight.interrupt()`` (first: land, second: hold and exit), said on ``stream``."""

    def on_sigint(_sig: int, _frame: Any) -> None:
        flight.interrupt()
        stream.write(
            "\n  Ctrl-C: landing (again: hold and exit)\n"
            if flight.interrupts == 1
            else "\n  Ctrl-C: hold and exit\n"
        )

    return on_sigint


def _flight_log(
    opts: FlyOptions,
    cfg: RunnerConfig,
    mission: Mission,
    connect: str,
    *,
    backend: str | None = None,
) -> FlightLog | None:
    """The unopened `FlightLog` for ``opts.log`` (None: no log) with the run's metadata;
    ``backend`` leads the metadata when given (the MAVSDK backend's logs say so)."""
    if opts.log is None:
        return None
    meta = {
        **({"backend": backend} if backend is not None else {}),
        "connect": connect,
        "vehicle": str(opts.vehicle),
        "controller": cfg.controller,
        "runner_config": repr(cfg),
        "mission": mission.name,
        "mission_duration_s": mission.duration_s,
        "time_scale": opts.time_scale,
        "started_unix_s": time.time(),
        "phase_codes": {p.name: int(p) for p in Phase},
    }
    return FlightLog(opts.log, LOG_COLUMNS, meta=meta)


def summary_lines(res: RunResult) -> list[str]:
    s = res.stats
    out = [f"  outcome: {res.outcome} - {res.reason}"]
    if res.safe_mode:
        out.append(
            f"  final mode: {res.final_mode} (safe mode {res.safe_mode}, "
            f"{'confirmed' if res.confirmed else 'NOT confirmed'} by heartbeat)"
        )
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


# -- demo -------------------------------------------------------------------------------------


def _free_udp_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _in_process_reference(
    vehicle: Path,
    controller: str,
    mission: Mission,
    wind_path: Path,
    seed: int,
    mission_start_s: float,
    *,
    from_rest: bool = True,
) -> np.ndarray:
    """Position RMSE (N, E, D) of the same controller flying the same helix in-process, in
    the same wind file with its gusts shifted by the mission start the flight measured (the
    bridge's clock starts at boot, the in-process one at the mission start).

    ``from_rest``: start where the flight's mission starts, hovering at the helix's first
    point at its first yaw -- not on the path at the path's speed (`simulate`'s default,
    ``from_rest=False``), which scores the flight's start-up transient (about 30 mm in its
    first 5 s) as a cost of the link.
    """
    from hmmpc_offboard.controllers import build_controller
    from hmmpc_offboard.model import NominalModel
    from hmmpc_offboard.simulate import simulate
    from sim_bridge.configschema import load_toml
    from sim_bridge.params import load_vehicle
    from sim_bridge.wind import build_wind

    params = load_vehicle(vehicle)
    table = load_toml(wind_path)
    gusts = []
    for g in table.get("gusts", []):
        t = float(g["t_start_s"]) - mission_start_s
        if t >= 0:
            gusts.append({**g, "t_start_s": t})
    table["gusts"] = gusts
    ctrl = build_controller(controller, NominalModel.from_params(params))
    start = mission.reference.at(0.0)
    half_yaw = 0.5 * start.yaw_rad
    res = simulate(
        ctrl,
        params,
        mission.reference,
        duration_s=mission.duration_s,
        rng=np.random.default_rng(seed),
        wind=build_wind(table),
        initial_vel_ned=np.zeros(3) if from_rest else None,
        initial_q_ned_frd=(
            np.array([np.cos(half_yaw), 0.0, 0.0, np.sin(half_yaw)]) if from_rest else None
        ),
    )
    return res.position_rmse_m()


def _wait_for_bridge(
    proc: subprocess.Popen[bytes], log_path: Path, stream: TextIO, timeout_s: float = 300.0
) -> None:
    """Block until the bridge subprocess logs `READY_LINE` (its kernels compiled, its links
    open), so no timeout of the flight starts while it compiles. Raises `LinkError` naming
    the bridge's last words if it exits first or never gets ready."""
    from sim_bridge.bridge import READY_LINE

    stream.write("  waiting for the bundled SITL (the first run compiles the plant: ~10 s)\n")
    stream.flush()
    t_end = time.monotonic() + timeout_s
    said: set[str] = set()
    while True:
        text = log_path.read_text(errors="replace") if log_path.exists() else ""
        for line in text.splitlines():
            if ("compil" in line or "loaded from the numba cache" in line) and line not in said:
                said.add(line)
                stream.write(f"  sim-bridge: {line.split(' INFO ', 1)[-1]}\n")
                stream.flush()
        if READY_LINE in text:
            return
        code = proc.poll()
        if code is not None:
            last = text.strip().splitlines()[-1:] or ["(no output)"]
            raise LinkError(
                f"the bundled SITL exited with code {code} before it was ready; its last "
                f"line: {last[0]} (full log: {log_path})"
            )
        if time.monotonic() > t_end:
            raise LinkError(
                f"the bundled SITL was not ready within {timeout_s:g} s (log: {log_path})"
            )
        time.sleep(0.05)


def bridge_command(
    bridge_port: int,
    client_port: int,
    *,
    vehicle: Path,
    wind: Path | None,
    speed: float,
    seed: int,
    ideal_sensors: bool = False,
) -> tuple[list[str], dict[str, str]]:
    """argv + environment of a ``sim-bridge run`` subprocess on loopback (PX4 layout)."""
    cmd = [
        sys.executable, "-m", "sim_bridge.cli", "run", "--vehicle", str(vehicle),
        "--personality", "px4", "--speed", f"{speed:g}", "--seed", str(seed),
        "--host", "127.0.0.1", "--onboard-port", str(bridge_port),
        "--onboard-remote", f"127.0.0.1:{client_port}", "--no-gcs",
    ]  # fmt: skip
    if wind is not None:
        cmd += ["--wind", str(wind)]
    if ideal_sensors:
        cmd.append("--ideal-sensors")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), env.get("PYTHONPATH", "")) if p)
    return cmd, env


def demo(
    *,
    out_dir: Path,
    speed: float = 4.0,
    seed: int = 1,
    mission_path: Path | None = None,
    duration_s: float | None = None,
    vehicle: Path | None = None,
    controller: str = "hmmpc",
    ideal_sensors: bool = False,
    stream: TextIO | None = None,
) -> int:
    """The README's main command. Returns the process exit code."""
    stream = stream or sys.stdout
    from dataclasses import replace

    from hmmpc_offboard.runtime.logplots import plot_log

    vehicle = vehicle or ROOT / "configs/vehicles/paper_quad.toml"
    mission_path = mission_path or ROOT / "configs/missions/helix_demo.toml"
    wind = ROOT / "configs/missions/demo_wind.toml"
    mission = load_mission(mission_path)
    if duration_s is not None:
        mission = replace(mission, duration_s=duration_s)
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / "flight.csv"
    bridge_port, client_port = _free_udp_port(), _free_udp_port()
    cmd, env = bridge_command(
        bridge_port,
        client_port,
        vehicle=vehicle,
        wind=wind,
        speed=speed,
        seed=seed,
        ideal_sensors=ideal_sensors,
    )
    stream.write(
        f"hmmpc demo: bundled SITL (PX4 personality, {speed:g}x real time, seed {seed}) on "
        f"127.0.0.1:{bridge_port} -> :{client_port}; {controller} flies "
        f"{mission.name} ({mission.duration_s:g} s) in Dryden wind over MAVLink\n"
    )
    stream.flush()
    opts = FlyOptions(
        connect=f"udpin://127.0.0.1:{client_port}",
        vehicle=vehicle,
        controller=RunnerConfig(controller=controller, ground_truth=True),
        mission=None,
        log=log_path,
        time_scale=speed,
        connect_timeout_s=30.0,
    )
    t0 = time.monotonic()
    bridge_log = (out_dir / "bridge.log").open("w")
    # Our udpin port must exist before the bridge speaks: the bridge starts from the hook
    # `_fly` runs once the link's socket is bound.
    proc: subprocess.Popen[bytes] | None = None

    def start_bridge() -> None:
        nonlocal proc
        proc = subprocess.Popen(cmd, stdout=bridge_log, stderr=subprocess.STDOUT, env=env)
        _wait_for_bridge(proc, out_dir / "bridge.log", stream)

    try:
        res = _fly(opts, mission, stream, on_open=start_bridge)
    except (LinkError, ConfigError) as exc:
        stream.write(f"hmmpc demo: {exc}\n")
        return 1
    finally:
        if proc is not None:
            # The bridge stops at its next step; one still compiling finishes first (killed
            # mid-compile it would leave no cache and the next run would compile again).
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
        bridge_log.close()
    wall = time.monotonic() - t0
    for line in summary_lines(res):
        stream.write(line + "\n")
    plots = plot_log(log_path, out_dir)
    stream.write(f"  log: {log_path}\n  plots: {', '.join(p.name for p in plots)} in {out_dir}\n")
    stream.write(f"  flown in {wall:.1f} s wall\n")
    if not res.ok:
        return 1
    t0 = float(res.stats.get("mission_start_s") or 0.0)
    ref = _in_process_reference(vehicle, controller, mission, wind, seed, t0)
    on_path = _in_process_reference(vehicle, controller, mission, wind, seed, t0, from_rest=False)
    ref_norm = max(float(np.linalg.norm(ref)), 1e-9)
    est_ratio = float(np.linalg.norm(res.mission_rmse_m)) / ref_norm
    stream.write(
        f"  in-process {controller}, same helix, wind file and seed, from the same hover: RMSE "
        f"N {ref[0]:.3f}  E {ref[1]:.3f}  D {ref[2]:.3f} m (norm {np.linalg.norm(ref):.3f} m)\n"
        f"  (started on the path at its speed instead: norm {np.linalg.norm(on_path):.3f} m)\n"
    )
    if res.truth_rmse_m:
        ratio = float(np.linalg.norm(res.truth_rmse_m)) / ref_norm
        stream.write(
            f"  over MAVLink / in-process (true trajectory) = {ratio:.2f} (target <= 2); "
            f"estimate-based {est_ratio:.2f}\n"
        )
    else:
        ratio = est_ratio
        stream.write(
            f"  over MAVLink / in-process (estimate-based: no ground truth) = {ratio:.2f} "
            "(target <= 2)\n"
        )
    if ratio > 2.0 and not ideal_sensors:
        stream.write(
            "  (the SITL's estimator error counts as tracking error over MAVLink; "
            "--ideal-sensors isolates the link itself)\n"
        )
    return 0
