"""hmmpc against PX4's own position controller on real PX4 firmware flying the bridge's physics.

The bundled bridge is PX4 SITL's simulator here (`sim-bridge px4-sim`, lockstep over TCP
4560; docs/px4-hil.md): our plant, rotors, Dryden turbulence and raw sensors; PX4's own
EKF2, commander and controllers. For each mission x seed x controller, a clean start
(`fly_hil`):

1. ``sim-bridge px4-sim --vehicle V --wind W --seed S --speed N --truth-log ...``
   (`BridgeSim`; waits for PX4 on 127.0.0.1:4560);
2. PX4 (`Px4Hil`: ``PX4_SYS_AUTOSTART=10016``, ``PX4_SIM_MODEL=none_iris``: no SIH, no
   Gazebo), its parameters removed first, the vehicle's allocation geometry passed as
   ``PX4_PARAM_*`` (`sim_bridge.hil.px4_airframe_params`), ``PX4_SIM_SPEED_FACTOR = N``;
   wait for "Ready for takeoff" and ``settle_s``;
3. fly: ``hmmpc`` (`realsitl.flights.run_hmmpc`, ``hmmpc fly --time-scale N``) or
   ``px4-own`` (`realsitl.own_flight.fly_px4_own`: position + velocity + acceleration
   setpoints, PX4's mc_pos_control closing the loops; wall-clock paced, so N = 1 for it);
4. stop PX4, then the bridge (it prints its lockstep statistics).

Same seed -> same wind realisation and sensor noise for both controllers (common random
numbers). Metrics: `realsitl.metrics.flight_metrics` (estimate-based, MISSION rows), plus
truth-based RMSE and EKF2's error against the bridge's truth (`hil_truth.truth_metrics`),
the lockstep speed (simulated s per wall s over the whole flight) and the bridge's counters.
`run_hil_flights` flies a campaign of them (``results.json``, ``summary.md``: `summary`);
``benchmarks/px4_hil.py`` and ``hmmpc compare --autopilot px4-sitl`` run it. Units SI; NED.
"""

from __future__ import annotations

import json
import os
import signal
import statistics
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hmmpc_common import configs
from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.evaluation.hil_truth import truth_metrics
from hmmpc_offboard.realsitl.campaign import (
    completed_flights,
    run_campaign,
    summary_markdown,
    tree_state,
)
from hmmpc_offboard.realsitl.flights import ROOT, fly_controller, run_flight, run_hmmpc
from hmmpc_offboard.realsitl.own_flight import fly_px4_own
from hmmpc_offboard.realsitl.process import SitlProcess
from hmmpc_offboard.realsitl.px4 import CONNECT, Px4Sih
from hmmpc_offboard.runtime.missions import load_mission
from sim_bridge.hil import px4_airframe_params
from sim_bridge.px4sim import READY_LINE_PX4SIM

__all__ = ["BridgeSim", "HilOptions", "Px4Hil", "fly_hil", "run_hil_flights", "summary"]

# ``--speed 0`` (as fast as it goes): the speed-up PX4's timeouts and hmmpc's watchdog assume.
MAX_SPEED_GUESS = 4.0


@dataclass
class HilOptions:
    """What every HIL flight of a campaign shares (``benchmarks/px4_hil.py``'s options)."""

    px4: str  # PX4 build dir (px4_sitl_default)
    vehicle: str = configs.default("vehicles", "x500.toml")
    wind: str | None = configs.default("wind", "light_dryden.toml")  # '' / None: calm
    config: str | None = None  # px4-sim [sensors] / [faults] TOML
    hmmpc_controller: str | None = None
    speed: float = 1.0  # lockstep pace for hmmpc flights (0: as fast as it goes)
    settle_s: float = 5.0
    start_at_s: float = 25.0  # both controllers start at this simulated time (0: when ready)


class BridgeSim(SitlProcess):
    """``sim-bridge px4-sim`` as a process group of its own."""

    def start(
        self,
        vehicle: Path,
        wind: Path | None,
        seed: int,
        speed: float,
        truth: Path,
        config: Path | None = None,
    ) -> None:
        cmd = [
            sys.executable, "-m", "sim_bridge.cli", "px4-sim", "--vehicle", str(vehicle),
            "--seed", str(seed), "--speed", f"{speed:g}", "--truth-log", str(truth), "-v",
        ]  # fmt: skip
        if wind is not None:
            cmd += ["--wind", str(wind)]
        if config is not None:
            cmd += ["--config", str(config)]
        self._spawn(cmd, ROOT, READY_LINE_PX4SIM, 120.0)
        SitlProcess._live = None  # the PX4 started next is the one atexit must stop first

    def stats(self) -> dict[str, Any]:
        for ln in reversed(self.console_text().splitlines()):
            if ln.startswith('{"px4sim"'):
                return json.loads(ln)["px4sim"]
        return {}


class Px4Hil(Px4Sih):
    """PX4 SITL without a simulator of its own: simulator_mavlink connects to the bridge."""

    BUSY = "PX4's UDP ports still taken: another PX4 or client runs"
    READY_TIMEOUT_S = 90.0

    def __init__(
        self, build_dir: str | Path, console_log: str | Path, vehicle: Path, speed: float
    ) -> None:
        super().__init__(build_dir, console_log)
        self.px4_env = {
            "PX4_SYS_AUTOSTART": "10016",
            "PX4_SIM_MODEL": "none_iris",
            "HEADLESS": "1",
            # PX4's rcS stretches its link-loss timeouts by this factor (0 would zero them).
            "PX4_SIM_SPEED_FACTOR": f"{speed or MAX_SPEED_GUESS:g}",
        }
        for name, value in px4_airframe_params(load_vehicle(vehicle)).items():
            self.px4_env[f"PX4_PARAM_{name}"] = f"{value:g}"

    def env(self) -> dict[str, str]:
        """This process's environment without its PX4_* variables, and the HIL airframe's."""
        env = {k: v for k, v in os.environ.items() if not k.startswith("PX4_")}
        return {**env, **self.px4_env}


def fly_hil(
    a: HilOptions, mission: Path, controller: str, name: str, seed: int, out: Path
) -> dict[str, Any]:
    """One clean bridge + PX4 start, one flight by ``controller``, both stopped; the
    flight's record with its truth metrics."""
    csv = out / f"{name}.csv"
    vehicle = Path(a.vehicle)
    speed = a.speed if controller == "hmmpc" else 1.0
    rec: dict[str, Any] = {
        "name": name, "mission": mission.stem, "controller": controller, "seed": seed,
        "csv": str(csv), "speed": speed,
    }  # fmt: skip
    duration = load_mission(mission).duration_s
    bridge = BridgeSim(out / f"{name}.bridge.log")
    px4 = Px4Hil(a.px4, out / f"{name}.px4.log", vehicle, speed)
    wall0 = [0.0]

    def start() -> dict[str, Any]:
        wall0[0] = time.monotonic()
        wind = Path(a.wind) if a.wind else None
        config = Path(a.config) if a.config else None
        bridge.start(vehicle, wind, seed, speed, out / f"{name}.truth.csv", config)
        px4.start()
        time.sleep(a.settle_s / (speed or MAX_SPEED_GUESS))
        return {"px4_ready_after_s": round(px4.ready_after_s, 2)}

    def fly() -> dict[str, Any]:
        if a.start_at_s > 0:  # both controllers leave the ground at the same simulated time
            if controller == "px4-own":
                return fly_px4_own(mission, csv, connect=CONNECT, start_at_autopilot_s=a.start_at_s)
            ctrl = _with_start_time(a.hmmpc_controller, a.start_at_s, out / f"{name}.ctrl.toml")
        else:
            ctrl = Path(a.hmmpc_controller) if a.hmmpc_controller else None
        hm = {
            "vehicle": vehicle,
            "timeout_s": (duration + 240) / (speed or 1.0),
            "controller": ctrl,
        }
        if controller == "hmmpc" and speed != 1.0:
            scale = ("--time-scale", f"{speed or MAX_SPEED_GUESS:g}")
            return run_hmmpc(
                mission, csv, out / f"{name}.out", connect=CONNECT, extra_args=scale, **hm
            )
        return fly_controller(controller, mission, csv, out / f"{name}.out", hm, CONNECT)

    def stop() -> dict[str, Any]:
        px4.stop()
        if bridge.proc is not None:
            bridge.proc.send_signal(signal.SIGTERM)
            try:
                bridge.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        wall = time.monotonic() - wall0[0]
        st = bridge.stats()
        bridge.stop()
        res = {"px4_noteworthy": px4.noteworthy_lines(), "ulog": px4.newest_ulog(), "bridge": st}
        if st.get("sim_s"):
            res["lockstep_realtime_factor"] = round(st["sim_s"] / wall, 3)
        return res

    rec = run_flight(rec, csv, start, fly, stop)
    if csv.is_file():
        try:
            rec["truth"] = truth_metrics(
                csv, out / f"{name}.truth.csv", rec.get("ulog"), out / f"{name}.truth_local.csv"
            )
        except Exception as exc:
            rec["truth_error"] = f"{type(exc).__name__}: {exc}"
    return rec


def _with_start_time(base: str | None, start_s: float, path: Path) -> Path:
    """A controller file: an overlay of ``base`` (default: hmmpc's default config) that sets
    ``[runner] start_at_autopilot_s``, written to ``path``."""
    src = Path(base) if base else configs.packaged("controllers", "hmmpc.toml")
    key = f"start_at_autopilot_s = {start_s:g}  # set by benchmarks/px4_hil.py --start-at-s"
    lines = [f"extends = {str(src.resolve())!r}", "[runner]", key]
    path.write_text("\n".join(lines) + "\n")
    return path


TRUTH_KEYS = (
    ("truth_rmse_m", "position RMSE vs truth [m]"),
    ("truth_rmse_n_m", "truth RMSE N [m]"),
    ("truth_rmse_e_m", "truth RMSE E [m]"),
    ("truth_rmse_d_m", "truth RMSE D [m]"),
    ("ekf_pos_err_n_std_m", "EKF2 pos error N std [m]"),
    ("ekf_pos_err_e_std_m", "EKF2 pos error E std [m]"),
    ("ekf_pos_err_d_std_m", "EKF2 pos error D std [m]"),
    ("ekf_vel_err_n_std_m_s", "EKF2 vel error N std [m/s]"),
    ("ekf_roll_err_rms_rad", "EKF2 roll error RMS [rad]"),
    ("ekf_yaw_err_rms_rad", "EKF2 yaw error RMS [rad]"),
)


def summary(records: list[dict[str, Any]], header: str) -> str:
    """`campaign.summary_markdown`, then per mission the truth metrics' and the lockstep
    speed's medians per controller, the paired difference per seed, and every flight's
    bridge counters."""
    text = summary_markdown(
        records,
        header,
        title="hmmpc vs PX4's own controller: real PX4 firmware on the bridge's physics",
    )
    lines = ["", "## Truth (the bridge's plant) and lockstep", ""]
    ctrls = list(dict.fromkeys(r["controller"] for r in records))
    for mission in dict.fromkeys(r["mission"] for r in records):
        lines += [f"### {mission}", "", "| metric | " + " | ".join(ctrls) + " |"]
        lines.append("|---|" + "---|" * len(ctrls))
        good = {c: completed_flights(records, mission, c) for c in ctrls}
        for key, label in TRUTH_KEYS:
            cells = []
            for c in ctrls:
                v = [r["truth"][key] for r in good[c] if key in r.get("truth", {})]
                cells.append(f"{statistics.median(v):.3g}" if v else "-")
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        cells = []
        for c in ctrls:
            v = [r["lockstep_realtime_factor"] for r in good[c] if "lockstep_realtime_factor" in r]
            cells.append(f"{statistics.median(v):.2f}" if v else "-")
        lines.append("| lockstep sim s / wall s | " + " | ".join(cells) + " |")
        lines += [*_paired(good, ctrls), ""]
    lines += [
        "| flight | seed | lockstep timeouts | bad packets | sim s | wall s |",
        "|---|---|---|---|---|---|",
    ]
    for r in records:
        b = r.get("bridge", {})
        lines.append(
            f"| {r['name']} | {r.get('seed')} | {b.get('lockstep_timeouts', '-')} | "
            f"{b.get('bad_packets', '-')} | {b.get('sim_s', '-')} | {b.get('wall_s', '-')} |"
        )
    return text + "\n".join(lines) + "\n"


def _paired(good: dict[str, list[dict[str, Any]]], ctrls: list[str]) -> list[str]:
    """hmmpc - px4-own per seed (same wind and noise), truth RMSE."""
    if not {"hmmpc", "px4-own"} <= set(ctrls):
        return []
    a = {r["seed"]: r["truth"].get("truth_rmse_m") for r in good["hmmpc"] if "truth" in r}
    b = {r["seed"]: r["truth"].get("truth_rmse_m") for r in good["px4-own"] if "truth" in r}
    seeds = sorted(s for s in a if s in b and a[s] is not None and b[s] is not None)
    if not seeds:
        return []
    d = [a[s] - b[s] for s in seeds]
    wins = sum(x < 0 for x in d)
    return [
        "",
        f"Paired over seeds {seeds}: truth RMSE hmmpc - px4-own median "
        f"{statistics.median(d):+.3f} m, "
        f"hmmpc better in {wins}/{len(d)}; per seed: " + ", ".join(f"{x:+.3f}" for x in d),
    ]


def run_hil_flights(
    a: HilOptions, missions: list[Path], controllers: list[str], seeds: list[int], out: Path
) -> int:
    """Every mission x seed x controller (`fly_hil`), ``results.json`` and ``summary.md``
    in ``out`` rewritten after each flight. Exit code 0 only if every flight completed."""
    out.mkdir(parents=True, exist_ok=True)
    header = (
        f"PX4 build `{a.px4}` (airframe 10016, simulator_mavlink on the bridge); vehicle "
        f"`{a.vehicle}`; wind `{a.wind or 'calm'}`; config `{a.config or 'default'}`; hmmpc "
        f"controller `{a.hmmpc_controller or 'default'}`; seeds {seeds}; started "
        f"{time.strftime('%Y-%m-%d %H:%M:%S')} on checkout {tree_state()}."
    )

    def one(mission: Path, ctrl: str, name: str) -> dict[str, Any]:
        run = int(name.rsplit("-", 1)[1])
        return fly_hil(a, mission, ctrl, name, seeds[run], out)

    return run_campaign(
        out, missions, controllers, len(seeds), header, one, SitlProcess.stop_live, summary=summary
    )
