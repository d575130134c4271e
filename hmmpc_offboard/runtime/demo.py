"""``hmmpc demo``: the bundled SITL, the paper's helix over MAVLink, compared.

Owns the README's main command. By default the flight is lockstep: the bundled SITL runs
in-process behind the in-memory MAVLink byte pipe (`simlink.InProcessSitl`), the runner's
clock is the simulation's, so the demo takes as long as the CPU needs and prints the same
numbers on any machine, loaded or not. ``--realtime`` keeps the wall-clock path: the bridge
started as a subprocess on loopback (PX4 SITL's port layout, ``--speed`` x real time) and
waited for until it is ready (its kernels compiled), then flown by `app._fly` over UDP.
Either way the helix is flown in Dryden wind, the log and its plots written, and the
tracking compared with the in-process simulation of the same controller, helix, wind file
and seed. The demo requests the SITL's ground truth: the comparison uses the TRUE
trajectory's RMSE (what the in-process simulation measures), the estimate-based one is
printed beside it. Simulation code: allowed to import `sim_bridge`.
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
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

import numpy as np

from hmmpc_common.configs import packaged
from hmmpc_offboard.errors import ConfigError, LinkError
from hmmpc_offboard.runtime.app import (
    INTERRUPT_SIGNALS,
    ROOT,
    FlyOptions,
    ProgressPrinter,
    _fly,
    _signal_handler,
    summary_lines,
)
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.missions import Mission, load_mission

if TYPE_CHECKING:
    from hmmpc_offboard.runtime.runner import RunResult

__all__ = ["bridge_command", "demo", "fly_lockstep"]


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
    from hmmpc_common.configschema import load_toml
    from hmmpc_common.vehicle import load_vehicle
    from hmmpc_offboard.control.factory import build_controller
    from hmmpc_offboard.evaluation.simulate import simulate
    from hmmpc_offboard.model import NominalModel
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
    realtime: bool = False,
    speed: float = 4.0,
    seed: int = 1,
    mission_path: Path | None = None,
    duration_s: float | None = None,
    vehicle: Path | None = None,
    controller: str = "hmmpc",
    ideal_sensors: bool = False,
    stream: TextIO | None = None,
) -> int:
    """The README's main command: lockstep unless ``realtime`` (then the bridge subprocess
    at ``speed`` x real time over UDP). Returns the process exit code."""
    stream = stream or sys.stdout
    # Imported before the flight so a broken plotting stack fails before, not after, it.
    from hmmpc_offboard.runtime.logplots import plot_log

    vehicle = vehicle or packaged("vehicles", "paper_quad.toml")
    mission_path = mission_path or packaged("missions", "helix_demo.toml")
    wind = packaged("missions", "demo_wind.toml")
    mission = load_mission(mission_path)
    if duration_s is not None:
        mission = replace(mission, duration_s=duration_s)
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / "flight.csv"
    cfg = RunnerConfig(controller=controller, ground_truth=True)
    what = (
        f"{controller} flies {mission.name} ({mission.duration_s:g} s) in Dryden wind over MAVLink"
    )
    t0 = time.monotonic()
    if realtime:
        res = _fly_realtime(vehicle, cfg, mission, wind, seed, speed, ideal_sensors, out_dir,
                            what, stream)  # fmt: skip
        how = f"at {speed:g}x real time"
    else:
        stream.write(
            f"hmmpc demo: lockstep (simulated time, same numbers on any machine): bundled SITL "
            f"(PX4 personality, seed {seed}) in-process on an in-memory MAVLink link; {what}\n"
        )
        stream.flush()
        res = fly_lockstep(mission, cfg, vehicle=vehicle, wind=wind, seed=seed,
                           ideal_sensors=ideal_sensors, log_path=log_path,
                           stream=stream)  # fmt: skip
        how = "lockstep (simulated time: the link adds no latency)"
    if res is None:
        return 1
    _write_flight_summary(res, log_path, out_dir, time.monotonic() - t0, how, stream, plot_log)
    if not res.ok:
        return 1
    _write_comparison(
        res,
        vehicle=vehicle,
        controller=controller,
        mission=mission,
        wind=wind,
        seed=seed,
        ideal_sensors=ideal_sensors,
        stream=stream,
    )
    return 0


def _fly_realtime(
    vehicle: Path,
    cfg: RunnerConfig,
    mission: Mission,
    wind: Path,
    seed: int,
    speed: float,
    ideal_sensors: bool,
    out_dir: Path,
    what: str,
    stream: TextIO,
) -> RunResult | None:
    """``--realtime``: the bridge subprocess at ``speed`` x wall clock, flown over UDP."""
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
        f"hmmpc demo: real time (--realtime, {speed:g}x wall clock over UDP): bundled SITL "
        f"(PX4 personality, seed {seed}) as a subprocess on 127.0.0.1:{bridge_port} -> "
        f":{client_port}; {what}\n"
    )
    stream.flush()
    opts = FlyOptions(
        connect=f"udpin://127.0.0.1:{client_port}",
        vehicle=vehicle,
        controller=cfg,
        mission=None,
        log=out_dir / "flight.csv",
        time_scale=speed,
        connect_timeout_s=30.0,
    )
    return _fly_with_bridge(opts, mission, cmd, env, out_dir, stream)


class _SimTimeProgress:
    """`ProgressPrinter` throttled on autopilot (simulated) time, not wall time: a lockstep
    flight then prints the same lines on any machine."""

    def __init__(self, stream: TextIO, interval_s: float = 4.0) -> None:
        self.printer = ProgressPrinter(stream, interval_s=0.0)
        self.interval_s = interval_s
        self._last = -math.inf
        self._phase = ""

    def __call__(self, d: dict[str, Any]) -> None:
        if "note" not in d:
            if d["t_s"] - self._last < self.interval_s and d["phase"] == self._phase:
                return
            self._last, self._phase = d["t_s"], d["phase"]
        self.printer(d)


def fly_lockstep(
    mission: Mission,
    cfg: RunnerConfig,
    *,
    vehicle: Path,
    wind: Path | None,
    seed: int,
    ideal_sensors: bool = False,
    log_path: Path | None = None,
    stream: TextIO | None = None,
    max_sim_s: float = 300.0,
) -> RunResult | None:
    """Fly ``mission`` against the bundled SITL (PX4 personality, ``seed``) in-process on the
    in-memory MAVLink link, on simulated time: deterministic, no sockets, no wall clock.
    ``stream``: progress and errors (None: silent, and an error raises). Ctrl-C / SIGTERM /
    SIGHUP land as in ``hmmpc fly``. None (said on ``stream``) if the flight has not ended
    ``max_sim_s`` simulated seconds after the mission's duration."""
    from hmmpc_common.vehicle import load_vehicle
    from hmmpc_offboard.model import NominalModel
    from hmmpc_offboard.runtime.runner import Runner
    from hmmpc_offboard.runtime.simlink import InProcessSitl
    from sim_bridge.bridge import BridgeConfig
    from sim_bridge.sensors import SensorConfig
    from sim_bridge.wind import load_wind

    params = load_vehicle(vehicle)
    bridge = BridgeConfig(personality="px4", seed=seed)
    if ideal_sensors:
        bridge = replace(bridge, sensors=SensorConfig.ideal())
    say = stream.write if stream is not None else (lambda _text: 0)
    say("  starting the bundled SITL (the first run compiles the plant: ~10 s)\n")
    sitl = InProcessSitl(params, wind=load_wind(wind) if wind else None, config=bridge)
    say(f"  sim-bridge: {sitl.compile_report.describe()}\n")
    log = _lockstep_log(log_path, vehicle, cfg, mission) if log_path is not None else None
    runner = Runner(sitl.make_link(), NominalModel.from_params(params), mission, cfg, log=log,
                    wall=sitl.wall, progress=_SimTimeProgress(stream) if stream else None,
                    connect_timeout_s=30.0)  # fmt: skip
    # Python lets only the main thread install signal handlers (as `app._fly`).
    in_main = stream is not None and threading.current_thread() is threading.main_thread()
    previous = {sig: signal.getsignal(sig) for sig in INTERRUPT_SIGNALS} if in_main else {}
    try:
        if stream is not None and previous:
            handler = _signal_handler(runner, stream)
            for sig in previous:
                signal.signal(sig, handler)
        runner.setup()
        while runner.step(0.002):
            if sitl.t_s > mission.duration_s + max_sim_s:
                if stream is None:
                    raise RuntimeError(f"lockstep flight did not end: {runner.events[-5:]}")
                say(f"hmmpc demo: the flight did not end by t = {sitl.t_s:.0f} s simulated; "
                    f"last events: {runner.events[-3:]}\n")  # fmt: skip
                return None
    finally:
        for sig, prev in previous.items():
            signal.signal(sig, prev if prev is not None else signal.SIG_DFL)
        runner.close()
    return runner.result


def _lockstep_log(log_path: Path, vehicle: Path, cfg: RunnerConfig, mission: Mission) -> Any:
    """The flight log, with `assembly.flight_log`'s metadata for a lockstep flight."""
    from hmmpc_offboard.runtime.flightlog import FlightLog
    from hmmpc_offboard.runtime.phases import Phase
    from hmmpc_offboard.runtime.supervisor import LOG_COLUMNS

    meta = {
        "connect": "lockstep: bundled SITL in-process, in-memory MAVLink link",
        "vehicle": str(vehicle),
        "controller": cfg.controller,
        "runner_config": repr(cfg),
        "mission": mission.name,
        "mission_duration_s": mission.duration_s,
        "time_scale": 1.0,
        "clock": "simulated (lockstep)",
        "started_unix_s": time.time(),
        "phase_codes": {p.name: int(p) for p in Phase},
    }
    return FlightLog(log_path, LOG_COLUMNS, meta=meta)


def _fly_with_bridge(
    opts: FlyOptions,
    mission: Mission,
    cmd: list[str],
    env: dict[str, str],
    out_dir: Path,
    stream: TextIO,
) -> RunResult | None:
    """Fly ``mission`` against a bridge subprocess (``cmd``, ``env``) logging to
    ``out_dir/bridge.log``; None (the error written to ``stream``) on a link or config error.
    The bridge is stopped whatever happens."""
    bridge_log = (out_dir / "bridge.log").open("w")
    # Our udpin port must exist before the bridge speaks: the bridge starts from the hook
    # `_fly` runs once the link's socket is bound.
    proc: subprocess.Popen[bytes] | None = None

    def start_bridge() -> None:
        nonlocal proc
        proc = subprocess.Popen(cmd, stdout=bridge_log, stderr=subprocess.STDOUT, env=env)
        _wait_for_bridge(proc, out_dir / "bridge.log", stream)

    try:
        return _fly(opts, mission, stream, on_open=start_bridge)
    except (LinkError, ConfigError) as exc:
        stream.write(f"hmmpc demo: {exc}\n")
        return None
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


def _write_flight_summary(
    res: RunResult,
    log_path: Path,
    out_dir: Path,
    wall_s: float,
    how: str,
    stream: TextIO,
    plot_log: Callable[[Path, Path], list[Path]],
) -> None:
    """The runner's summary, the log's plots (``plot_log``, into ``out_dir``), the wall time
    and ``how`` it was flown (lockstep, or at N x real time)."""
    for line in summary_lines(res):
        stream.write(line + "\n")
    plots = plot_log(log_path, out_dir)
    stream.write(f"  log: {log_path}\n  plots: {', '.join(p.name for p in plots)} in {out_dir}\n")
    stream.write(f"  flown {how} in {wall_s:.1f} s wall\n")


def _write_comparison(
    res: RunResult,
    *,
    vehicle: Path,
    controller: str,
    mission: Mission,
    wind: Path,
    seed: int,
    ideal_sensors: bool,
    stream: TextIO,
) -> None:
    """The flight's RMSE over the in-process one (same controller, helix, wind, seed)."""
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
