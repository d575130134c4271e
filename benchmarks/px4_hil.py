"""hmmpc against PX4's own position controller on real PX4 firmware flying the bridge's physics.

The bundled bridge is PX4 SITL's simulator here (`sim-bridge px4-sim`, lockstep over TCP
4560; docs/px4-hil.md): our plant, rotors, Dryden turbulence and raw sensors; PX4's own
EKF2, commander and controllers. For each mission x seed x controller, a clean start:

1. ``sim-bridge px4-sim --vehicle V --wind W --seed S --speed N --truth-log ...``
   (waits for PX4 on 127.0.0.1:4560);
2. PX4 (``PX4_SYS_AUTOSTART=10016``, ``PX4_SIM_MODEL=none_iris``: no SIH, no Gazebo), its
   parameters removed first, the vehicle's allocation geometry passed as ``PX4_PARAM_*``
   (`sim_bridge.hil.px4_airframe_params`), ``PX4_SIM_SPEED_FACTOR = N``; wait for "Ready for
   takeoff" and ``--settle-s``;
3. fly: ``hmmpc`` (`real_sitl.run_hmmpc`, ``hmmpc fly --time-scale N``) or ``px4-own``
   (`px4_own.fly_px4_own`: position + velocity + acceleration setpoints, PX4's
   mc_pos_control closing the loops; wall-clock paced, so N = 1 for it);
4. stop PX4, then the bridge (it prints its lockstep statistics).

Same seed -> same wind realisation and sensor noise for both controllers (common random
numbers). Metrics: `real_sitl_metrics.flight_metrics` (estimate-based, MISSION rows), plus
truth-based RMSE and EKF2's error against the bridge's truth (which PX4 forwards as
HIL_STATE_QUATERNION, logged by both clients as ``truth_*``), the lockstep speed (simulated
s per wall s over the whole flight) and the bridge's counters.

    python benchmarks/px4_hil.py --px4 /path/to/PX4-Autopilot/build/px4_sitl_default \\
        [--missions hover,helix_paper] [--controllers hmmpc,px4-own] [--seeds 1,2,3] \\
        [--wind configs/wind/light_dryden.toml] [--speed 1] --out DIR

``--px4`` defaults to ``$HMMPC_PX4_BUILD``. Units SI; NED; times s.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path[:0] = [str(HERE), str(ROOT)]

import real_sitl  # noqa: E402
from px4_own import fly_px4_own  # noqa: E402
from real_sitl import (  # noqa: E402
    CONNECT,
    PX4_PORTS,
    READY,
    Px4Sih,
    SitlProcess,
    _mission_path,
    _on_sigterm,
    _tree_state,
    fly_controller,
    run_campaign,
    run_flight,
)

from hmmpc_common.vehicle import load_vehicle  # noqa: E402
from hmmpc_offboard.runtime.flightlog import read_log  # noqa: E402
from hmmpc_offboard.runtime.missions import load_mission  # noqa: E402
from sim_bridge.hil import px4_airframe_params  # noqa: E402
from sim_bridge.px4sim import READY_LINE_PX4SIM  # noqa: E402

__all__ = ["BridgeSim", "Px4Hil", "truth_metrics"]

MISSION_PHASE = 6
# ``--speed 0`` (as fast as it goes): the speed-up PX4's timeouts and hmmpc's watchdog assume.
MAX_SPEED_GUESS = 4.0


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
            sys.executable,
            "-m",
            "sim_bridge.cli",
            "px4-sim",
            "--vehicle",
            str(vehicle),
            "--seed",
            str(seed),
            "--speed",
            f"{speed:g}",
            "--truth-log",
            str(truth),
            "-v",
        ]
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

    def __init__(
        self, build_dir: str | Path, console_log: str | Path, vehicle: Path, speed: float
    ) -> None:
        super().__init__(build_dir, console_log)
        self.env = {
            "PX4_SYS_AUTOSTART": "10016",
            "PX4_SIM_MODEL": "none_iris",
            "HEADLESS": "1",
            # PX4's rcS stretches its link-loss timeouts by this factor (0 would zero them).
            "PX4_SIM_SPEED_FACTOR": f"{speed or MAX_SPEED_GUESS:g}",
        }
        for name, value in px4_airframe_params(load_vehicle(vehicle)).items():
            self.env[f"PX4_PARAM_{name}"] = f"{value:g}"

    def start(self, ready_timeout_s: float = 90.0, ports_timeout_s: float = 60.0) -> None:
        end = time.monotonic() + ports_timeout_s
        while not all(real_sitl._port_free(p) for p in PX4_PORTS):
            if time.monotonic() > end:
                raise RuntimeError("PX4's UDP ports still taken: another PX4 or client runs")
            time.sleep(1.0)
        self.clean()
        env = {k: v for k, v in os.environ.items() if not k.startswith("PX4_")}
        self.ready_after_s = self._spawn(
            ["./bin/px4", "-d", "-i", "0"], self.build, READY, ready_timeout_s, {**env, **self.env}
        )


def px4_origin(ulog: str | Path) -> tuple[float, float, float] | None:
    """PX4's local-frame origin (lat deg, lon deg, alt m): EKF2's, from its ULog."""
    from pyulog import ULog

    d = ULog(str(ulog), ["vehicle_local_position"]).get_dataset("vehicle_local_position").data
    ok = np.isfinite(d["ref_lat"]) & np.isfinite(d["ref_lon"]) & np.isfinite(d["ref_alt"])
    if not ok.any():
        return None
    i = int(np.flatnonzero(ok)[-1])
    return float(d["ref_lat"][i]), float(d["ref_lon"][i]), float(d["ref_alt"][i])


def truth_metrics(
    csv: Path, truth_csv: Path, ulog: str | Path | None, aligned_out: Path | None = None
) -> dict[str, float]:
    """Truth-based RMSE and EKF2's error against truth over the MISSION rows.

    Truth is the bridge's plant (``--truth-log``, 50 Hz, home-relative NED), moved into
    PX4's local frame (its origin: EKF2's first GPS fix, read from the ULog) and
    interpolated at the log's times. Both clients log autopilot time, and PX4's clock is
    the bridge's (lockstep: PX4 time = bridge time + one 4 ms step)."""
    from sim_bridge.hil_sensors import HilSensorConfig

    if ulog is None or not Path(truth_csv).is_file():
        return {}
    origin = px4_origin(ulog)
    if origin is None:
        return {"truth_rows": 0}
    home = HilSensorConfig()
    r = 6378137.0
    off = np.array([
        math.radians(origin[0] - home.home_lat_deg) * r,
        math.radians(origin[1] - home.home_lon_deg) * r * math.cos(math.radians(home.home_lat_deg)),
        -(origin[2] - home.home_alt_m),
    ])  # fmt: skip
    tr = np.genfromtxt(truth_csv, delimiter=",", names=True)
    t_truth = tr["t_s"] + 0.004
    cols = read_log(csv)
    m = cols["phase"] == MISSION_PHASE
    if not m.any():
        return {"truth_rows": 0}
    t = cols["t_s"][m]
    out: dict[str, float] = {"truth_rows": int(m.sum())}
    out["origin_offset_n_m"], out["origin_offset_e_m"], out["origin_offset_d_m"] = map(float, off)
    sq = 0.0
    aligned = {"t_s": t}
    for k, ax in enumerate(("n", "e", "d")):
        truth = np.interp(t, t_truth, tr[f"pos_{ax}_m"]) - off[k]
        aligned[f"truth_pos_{ax}_m"] = truth
        aligned[f"ref_{ax}_m"] = cols[f"ref_{ax}_m"][m]
        ref, est = cols[f"ref_{ax}_m"][m], cols[f"pos_{ax}_m"][m]
        rm = float(np.sqrt(np.mean((truth - ref) ** 2)))
        out[f"truth_rmse_{ax}_m"] = rm
        sq += rm * rm
        out[f"ekf_pos_err_{ax}_std_m"] = float(np.std(est - truth))
        out[f"ekf_pos_err_{ax}_mean_m"] = float(np.mean(est - truth))
        if f"vel_{ax}_m_s" in cols:
            vt = np.interp(t, t_truth, tr[f"vel_{ax}_m_s"])
            out[f"ekf_vel_err_{ax}_std_m_s"] = float(np.std(cols[f"vel_{ax}_m_s"][m] - vt))
    out["truth_rmse_m"] = math.sqrt(sq)
    if aligned_out is not None:  # MISSION rows, PX4's local frame: for plots
        names = list(aligned)
        np.savetxt(aligned_out, np.column_stack([aligned[n] for n in names]), delimiter=",",
                   header=",".join(names), comments="", fmt="%.6g")  # fmt: skip
    for ang in ("roll", "pitch", "yaw"):
        at = np.interp(t, t_truth, np.unwrap(tr[f"{ang}_rad"]))
        d = np.angle(np.exp(1j * (cols[f"{ang}_rad"][m] - at)))
        out[f"ekf_{ang}_err_rms_rad"] = float(np.sqrt(np.mean(d * d)))
        if ang == "yaw":
            # Table 3's yaw entry: the largest true heading error against the reference.
            e = np.angle(np.exp(1j * (at - cols["ref_yaw_rad"][m])))
            out["truth_yaw_err_max_rad"] = float(np.max(np.abs(e)))
        else:
            # Table 3's roll / pitch entries: the largest true |angle| (paper-notes.md).
            out[f"truth_{ang}_max_rad"] = float(np.max(np.abs(at)))
    return out


def fly_one(
    a: argparse.Namespace, mission: Path, controller: str, name: str, seed: int, out: Path
) -> dict[str, Any]:
    csv = out / f"{name}.csv"
    vehicle = Path(a.vehicle)
    speed = a.speed if controller == "hmmpc" else 1.0
    rec: dict[str, Any] = {
        "name": name,
        "mission": mission.stem,
        "controller": controller,
        "seed": seed,
        "csv": str(csv),
        "speed": speed,
    }
    duration = load_mission(mission).duration_s
    bridge = BridgeSim(out / f"{name}.bridge.log")
    px4 = Px4Hil(a.px4, out / f"{name}.px4.log", vehicle, speed)
    wall0 = [0.0]

    def start() -> dict[str, Any]:
        wall0[0] = time.monotonic()
        bridge.start(
            vehicle,
            Path(a.wind) if a.wind else None,
            seed,
            speed,
            out / f"{name}.truth.csv",
            Path(a.config) if a.config else None,
        )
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
            return _run_hmmpc_scaled(
                mission, csv, out / f"{name}.out", hm, speed or MAX_SPEED_GUESS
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
    """A controller file: ``base`` (default: hmmpc's default config) with
    ``[runner] start_at_autopilot_s`` set, written to ``path``."""
    src = Path(base) if base else ROOT / "configs/controllers/hmmpc.toml"
    lines = src.read_text().splitlines()
    key = f"start_at_autopilot_s = {start_s:g}  # set by benchmarks/px4_hil.py --start-at-s"
    if "[runner]" in lines:
        lines.insert(lines.index("[runner]") + 1, key)
    else:
        lines = ["[runner]", key, *lines]
    path.write_text("\n".join(lines) + "\n")
    return path


def _run_hmmpc_scaled(
    mission: Path, csv: Path, stdout: Path, hm: dict[str, Any], speed: float
) -> dict[str, Any]:
    """`real_sitl.run_hmmpc` with ``--time-scale``: its command line gains the flag."""
    orig = real_sitl.sys.executable
    wrapper = csv.with_suffix(".hmmpc.sh")
    wrapper.write_text(f'#!/bin/sh\nexec "{orig}" "$@" --time-scale {speed:g}\n')
    wrapper.chmod(0o755)
    real_sitl.sys.executable = str(wrapper)
    try:
        return real_sitl.run_hmmpc(mission, csv, stdout, connect=CONNECT, **hm)
    finally:
        real_sitl.sys.executable = orig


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
    text = real_sitl.summary_markdown(
        records,
        header,
        title="hmmpc vs PX4's own controller: real PX4 firmware on the bridge's physics",
    )
    lines = ["", "## Truth (the bridge's plant) and lockstep", ""]
    ctrls = list(dict.fromkeys(r["controller"] for r in records))
    for mission in dict.fromkeys(r["mission"] for r in records):
        lines += [f"### {mission}", "", "| metric | " + " | ".join(ctrls) + " |"]
        lines.append("|---|" + "---|" * len(ctrls))
        good = {
            c: [
                r
                for r in records
                if r["mission"] == mission
                and r["controller"] == c
                and r.get("outcome") == "completed"
            ]
            for c in ctrls
        }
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


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--px4", default=os.environ.get("HMMPC_PX4_BUILD"))
    ap.add_argument("--missions", default="hover,helix_paper")
    ap.add_argument("--controllers", default="hmmpc,px4-own")
    ap.add_argument("--seeds", default="1")
    ap.add_argument("--vehicle", default=str(ROOT / "configs/vehicles/x500.toml"))
    ap.add_argument(
        "--wind",
        default=str(ROOT / "configs/wind/light_dryden.toml"),
        help="wind TOML ('' for calm)",
    )
    ap.add_argument("--config", default=None, help="px4-sim [sensors] / [faults] TOML")
    ap.add_argument("--hmmpc-controller", default=None)
    ap.add_argument("--speed", type=float, default=1.0, help="lockstep pace for hmmpc flights")
    ap.add_argument("--settle-s", type=float, default=5.0)
    ap.add_argument(
        "--start-at-s",
        type=float,
        default=25.0,
        help="both controllers start the flight at this simulated time (0: when ready)",
    )
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    if not a.px4:
        ap.error("--px4 or $HMMPC_PX4_BUILD is required")
    return a


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    signal.signal(signal.SIGTERM, _on_sigterm)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    seeds = [int(s) for s in a.seeds.split(",")]
    header = (
        f"PX4 build `{a.px4}` (airframe 10016, simulator_mavlink on the bridge); vehicle "
        f"`{a.vehicle}`; wind `{a.wind or 'calm'}`; config `{a.config or 'default'}`; hmmpc "
        f"controller `{a.hmmpc_controller or 'default'}`; seeds {seeds}; started "
        f"{time.strftime('%Y-%m-%d %H:%M:%S')} on checkout {_tree_state()}."
    )
    seed_of: dict[str, int] = {}

    def one(mission: Path, ctrl: str, name: str) -> dict[str, Any]:
        run = int(name.rsplit("-", 1)[1])
        return fly_one(a, mission, ctrl, name, seeds[run], out)

    missions = [_mission_path(m) for m in a.missions.split(",")]
    del seed_of
    return run_campaign(
        out,
        missions,
        a.controllers.split(","),
        len(seeds),
        header,
        one,
        SitlProcess.stop_live,
        summary=summary,
    )


if __name__ == "__main__":
    raise SystemExit(main())
