"""A real ArduCopter SITL (instance 0), started clean, and one flight on it.

Owns `ArduCopterSitl`: ``arducopter --model + --speedup 1 --defaults
<ardupilot>/Tools/autotest/default_params/copter.parm -I0 --home <CMAC>,<heading>`` in a fresh
working directory (no eeprom.bin, logs or terrain from an earlier flight), ``GUID_OPTIONS =
8`` set over a short connection of its own (SET_ATTITUDE_TARGET's thrust is thrust, which
hmmpc requires; position setpoints do not read it), stopped by the pid started here
(`process.SitlProcess`). And `fly_ardupilot`: a clean start, one flight
(`flights.run_flight`; hmmpc or ``ap-own``, `own_flight.fly_ap_own`), ArduCopter stopped.

ArduCopter SITL blocks until a client connects to TCP 5760 and exits when its parent process
does: this process stays its parent for the flight. Only one can run at a time (fixed TCP
ports 5760, 5762, 5763): a start waits for them to be free.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink

from pymavlink import mavutil

from hmmpc_offboard.realsitl.flights import fly_controller, run_flight
from hmmpc_offboard.realsitl.own_flight import fly_ap_own
from hmmpc_offboard.realsitl.process import (
    SitlProcess,
    noteworthy_lines,
    tcp_port_free,
    wait_ports,
)
from hmmpc_offboard.runtime.missions import load_mission

__all__ = ["CONNECT", "HEADING_DEG", "ArduCopterSitl", "fly_ardupilot", "wait_idle"]

CONNECT = "tcp:127.0.0.1:5760"
AP_PORTS = (5760, 5762, 5763)  # SERIAL0..2 of instance 0
HOME = "-35.363261,149.165230,584"  # CMAC, ArduPilot's usual SITL home (lat, lon, alt m)
HEADING_DEG = 353.0
BINARY = Path("build/sitl/bin/arducopter")
DEFAULTS = Path("Tools/autotest/default_params/copter.parm")
LISTENING = "Waiting for connection"
PARAMS = {"GUID_OPTIONS": 8}
NOTEWORTHY = ("ERROR", "rror", "fail", "Fail", "crash", "Crash", "INTERNAL", "panic")
# Other benchmarks on this machine (`--wait-idle`): their timing is measured, ours waits (and
# a CPU-starved SITL misses heartbeats: hmmpc then fails safe on link loss).
BUSY_PATTERNS = ("bin/px4 -d", "benchmarks/real_sitl.py", "benchmarks/loaded_suite.sh")


class ArduCopterSitl(SitlProcess):
    """One ArduCopter SITL instance 0 from ``ardupilot``'s build, started clean in
    ``work_dir`` (see the module doc)."""

    def __init__(
        self,
        ardupilot: str | Path,
        work_dir: str | Path,
        console_log: str | Path,
        heading_deg: float = HEADING_DEG,
    ) -> None:
        super().__init__(console_log)
        self.ardupilot = Path(ardupilot).resolve()
        self.work_dir = Path(work_dir).resolve()
        self.heading_deg = heading_deg
        self.listening_after_s = math.nan
        self.params_after_s = math.nan

    def command(self) -> list[str]:
        return [
            str(self.ardupilot / BINARY), "--model", "+", "--speedup", "1",
            "--defaults", str(self.ardupilot / DEFAULTS), "-I0",
            "--home", f"{HOME},{self.heading_deg:g}",
        ]  # fmt: skip

    def start(self, listen_timeout_s: float = 30.0, ports_timeout_s: float = 60.0) -> None:
        """Started and booted (a first client connected), its parameters set."""
        if not (self.ardupilot / BINARY).is_file():
            raise FileNotFoundError(f"{self.ardupilot / BINARY}: no ArduCopter SITL build there")
        busy = "TCP ports {busy} still taken: another ArduCopter SITL runs"
        wait_ports(tcp_port_free, AP_PORTS, ports_timeout_s, busy)
        shutil.rmtree(self.work_dir, ignore_errors=True)  # clean: no eeprom.bin, logs
        self.work_dir.mkdir(parents=True)
        self.listening_after_s = self._spawn(
            self.command(), self.work_dir, LISTENING, listen_timeout_s
        )
        self.set_params(PARAMS)
        self.params_after_s = time.monotonic() - self.t_start_w

    def set_params(self, params: dict[str, float], timeout_s: float = 30.0) -> None:
        """PARAM_SET each over a short connection (this first client boots the SITL); each
        confirmed by its PARAM_VALUE echo, or RuntimeError."""
        conn = mavutil.mavlink_connection(CONNECT, source_system=250, source_component=190)
        try:
            if conn.wait_heartbeat(timeout=timeout_s) is None:
                raise RuntimeError(f"no heartbeat on {CONNECT} in {timeout_s:g} s")
            for name, value in params.items():
                for _ in range(5):
                    conn.mav.param_set_send(
                        conn.target_system, conn.target_component, name.encode(), float(value),
                        mavutil.mavlink.MAV_PARAM_TYPE_INT32,
                    )  # fmt: skip
                    r = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=2.0)
                    if r is not None and r.param_id == name and r.param_value == value:
                        break
                else:
                    raise RuntimeError(f"{name} = {value:g} not confirmed after 5 PARAM_SETs")
        finally:
            conn.close()

    def noteworthy_lines(self, limit: int = 40) -> list[str]:
        return noteworthy_lines(self.console_text(), NOTEWORTHY, limit=limit)

    def dataflash_log(self) -> str | None:
        logs = sorted((self.work_dir / "logs").glob("*.BIN"))
        return str(logs[-1]) if logs else None


def wait_idle(poll_s: float = 20.0, say: Any = print) -> None:
    """Until no process matches `BUSY_PATTERNS` (pgrep -f), polling every ``poll_s``."""
    while True:
        busy = [
            pat
            for pat in BUSY_PATTERNS
            if subprocess.run(["pgrep", "-f", pat], capture_output=True).returncode == 0
        ]
        if not busy:
            return
        say(f"   waiting: running: {', '.join(busy)}")
        time.sleep(poll_s)


def fly_ardupilot(
    ardupilot: Path,
    mission: Path,
    controller: str,
    name: str,
    out_dir: Path,
    vehicle: Path,
    heading_deg: float = HEADING_DEG,
    hmmpc_controller: Path | None = None,
) -> dict[str, Any]:
    """One clean ArduCopter start, one flight, ArduCopter stopped; the flight's record."""
    csv = out_dir / f"{name}.csv"
    rec: dict[str, Any] = {
        "name": name, "mission": mission.stem, "controller": controller, "csv": str(csv),
        "home_heading_deg": heading_deg,
    }  # fmt: skip
    duration = load_mission(mission).duration_s
    ap = ArduCopterSitl(ardupilot, out_dir / f"{name}.ap", out_dir / f"{name}.ap.log", heading_deg)

    def start() -> dict[str, Any]:
        ap.start()
        return {
            "ap_listening_after_s": round(ap.listening_after_s, 2),
            "ap_params_after_s": round(ap.params_after_s, 2),
        }

    def fly() -> dict[str, Any]:
        hmmpc = {"vehicle": vehicle, "timeout_s": duration + 240, "controller": hmmpc_controller}
        out = out_dir / f"{name}.out"
        own = ("ap-own", fly_ap_own)
        return fly_controller(controller, mission, csv, out, hmmpc, CONNECT, own)

    def stop() -> dict[str, Any]:
        ap.stop()
        return {"ap_noteworthy": ap.noteworthy_lines(), "dataflash_log": ap.dataflash_log()}

    return run_flight(rec, csv, start, fly, stop)
