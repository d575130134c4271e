"""hmmpc against ArduCopter's own GUIDED position controller, on a real ArduCopter SITL.

The ArduCopter counterpart of `benchmarks/real_sitl.py` (PX4 SIH), with its flight runner,
metrics and summary format (imported from there and from `real_sitl_metrics`, not copied).
For each mission x controller x run: a clean start of ArduCopter SITL (``arducopter --model +
--speedup 1 --defaults <ardupilot>/Tools/autotest/default_params/copter.parm -I0 --home
<CMAC>,<heading>`` in a fresh working directory: no eeprom.bin, logs or terrain from an
earlier flight), ``GUID_OPTIONS = 8`` set over a short connection of its own (SET_ATTITUDE_
TARGET's thrust is thrust, which hmmpc requires; position setpoints do not read it), fly,
stop ArduCopter (by the pid started here, never by name), the flight's metrics
(`real_sitl_metrics.flight_metrics`, MISSION rows only). Controllers:

- ``hmmpc``: ``python -m hmmpc_offboard.cli fly --connect tcp:127.0.0.1:5760`` as a
  subprocess (`real_sitl.run_hmmpc`), default controller config, ``--vehicle`` x500;
- ``ap-own``: `px4_own.fly_ap_own`, position + velocity + acceleration + yaw setpoints from
  the same mission reference, ArduCopter's GUIDED position controller closing the loops
  (after its own climb to the start height: GUIDED does not take off from position
  setpoints).

Neither controller needs a settle time after boot: both wait for ArduCopter's EKF origin and
pre-arm checks (GPS + EKF, ~40 s after boot) before arming.

ArduCopter SITL blocks until a client connects to TCP 5760 and exits when its parent process
does: this process stays its parent for the flight. Only one can run at a time (fixed TCP
ports 5760, 5762, 5763): a start waits for them to be free.

Output in ``--out``: per flight its CSV (+ ``.meta.json``), ArduCopter's console
(``*.ap.log``) and working directory (``*.ap/``, its dataflash log in ``logs/``),
``results.json`` (every flight; rewritten after each) and ``summary.md`` (real_sitl's
format, ap-own in the baseline's column).

    python benchmarks/real_ardupilot.py --ardupilot /path/to/ardupilot [--runs 1] \\
        [--missions hover,helix_paper] [--controllers hmmpc,ap-own] \\
        [--home-heading-deg 353] [--wait-idle] --out DIR

``--ardupilot`` (the source tree holding ``build/sitl/bin/arducopter``) defaults to
``$HMMPC_ARDUPILOT_BUILD``. Units SI; positions NED; headings degrees from north; times s.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path[:0] = [str(HERE), str(ROOT)]  # run as a script: the sibling modules and the repo

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink

import real_sitl  # noqa: E402
from px4_own import fly_ap_own  # noqa: E402
from pymavlink import mavutil  # noqa: E402

from hmmpc_offboard.runtime.missions import load_mission  # noqa: E402

__all__ = ["CONTROLLERS", "ArduCopterSitl", "fly_one", "main", "summary_markdown"]

CONTROLLERS = ("hmmpc", "ap-own")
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


def _tcp_port_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    # SO_REUSEADDR: a connection of the last flight in TIME_WAIT is not a running SITL.
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


class ArduCopterSitl(real_sitl.SitlProcess):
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
        end = time.monotonic() + ports_timeout_s
        while not all(_tcp_port_free(p) for p in AP_PORTS):
            if time.monotonic() > end:
                busy = [p for p in AP_PORTS if not _tcp_port_free(p)]
                raise RuntimeError(f"TCP ports {busy} still taken: another ArduCopter SITL runs")
            time.sleep(1.0)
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
        seen: list[str] = []
        for ln in self.console_text().splitlines():
            ln = ln.strip()
            if any(k in ln for k in NOTEWORTHY) and ln not in seen:
                seen.append(ln)
        return seen[:limit]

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


def fly_one(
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
        return real_sitl.fly_controller(controller, mission, csv, out, hmmpc, CONNECT, own)

    def stop() -> dict[str, Any]:
        ap.stop()
        return {"ap_noteworthy": ap.noteworthy_lines(), "dataflash_log": ap.dataflash_log()}

    return real_sitl.run_flight(rec, csv, start, fly, stop)


def summary_markdown(records: list[dict[str, Any]], header: str = "") -> str:
    """`real_sitl.summary_markdown` with ArduCopter's own controller as the baseline."""
    return real_sitl.summary_markdown(
        records,
        header,
        baseline="ap-own",
        title="hmmpc vs ArduCopter's own controller on ArduCopter SITL",
    )


def _args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ardupilot", default=os.environ.get("HMMPC_ARDUPILOT_BUILD"),
                    help="ArduPilot tree with build/sitl/bin/arducopter; "
                    "default $HMMPC_ARDUPILOT_BUILD")  # fmt: skip
    ap.add_argument("--runs", type=int, default=1)
    ap.add_argument("--missions", default="hover,helix_paper",
                    help="names in configs/missions/ or paths to mission files")  # fmt: skip
    ap.add_argument("--controllers", default=",".join(CONTROLLERS))
    ap.add_argument("--vehicle", default=str(ROOT / "configs/vehicles/x500.toml"))
    ap.add_argument("--hmmpc-controller", default=None,
                    help="controller TOML for hmmpc (default: hmmpc fly's own)")  # fmt: skip
    ap.add_argument("--home-heading-deg", type=float, default=HEADING_DEG,
                    help="the vehicle's heading at home (take-off), deg from north")  # fmt: skip
    ap.add_argument("--wait-idle", action="store_true",
                    help="before each flight: wait while another benchmark runs")  # fmt: skip
    ap.add_argument("--out", required=True)
    a = ap.parse_args(argv)
    if not a.ardupilot:
        ap.error("--ardupilot or $HMMPC_ARDUPILOT_BUILD is required")
    for c in a.controllers.split(","):
        if c not in CONTROLLERS:
            ap.error(f"--controllers: {c!r}: allowed {', '.join(CONTROLLERS)}")
    return a


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    signal.signal(signal.SIGTERM, real_sitl._on_sigterm)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    missions = [real_sitl._mission_path(m) for m in a.missions.split(",")]
    controllers = a.controllers.split(",")
    suffix = "" if a.home_heading_deg == HEADING_DEG else f"-hdg{a.home_heading_deg:g}"
    header = (
        f"ArduPilot `{a.ardupilot}`; vehicle `{a.vehicle}`; hmmpc controller "
        f"`{a.hmmpc_controller or 'default'}`; runs {a.runs}; home heading "
        f"{a.home_heading_deg:g} deg; started {time.strftime('%Y-%m-%d %H:%M:%S')} on "
        f"checkout {real_sitl._tree_state()}."
    )

    def one(mission: Path, ctrl: str, name: str) -> dict[str, Any]:
        return fly_one(
            Path(a.ardupilot),
            mission,
            ctrl,
            name,
            out,
            Path(a.vehicle),
            a.home_heading_deg,
            Path(a.hmmpc_controller) if a.hmmpc_controller else None,
        )

    def idle() -> None:
        wait_idle(say=lambda s: print(s, flush=True))

    return real_sitl.run_campaign(
        out,
        missions,
        controllers,
        a.runs,
        header,
        one,
        ArduCopterSitl.stop_live,
        suffix=suffix,
        summary=summary_markdown,
        before_each=idle if a.wait_idle else None,
    )


if __name__ == "__main__":
    raise SystemExit(main())
