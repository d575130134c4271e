"""Bad links against the REAL autopilot SITLs (issue 23, acceptance: the last bullet).

``hmmpc fly`` (a subprocess) against real PX4 SIH and real ArduCopter SITL, each case on a
clean autopilot started here and stopped here (by the pid started here, never by name),
with the fault of the case performed at a chosen mission time (``--fault-at``, seconds of
hmmpc's ``[MISSION ...]`` progress lines on its stdout). Recorded per case:

- hmmpc: its exit code, its ``.meta.json`` result (outcome, reason, safe_mode, confirmed,
  mode_chosen_by, final_mode) and the events after the fault; the flight log's max tilt,
  max thrust sent and, where it has them, ``rtt_s`` / ``telemetry_age_s``;
- the autopilot's side, from a second MAVLink client (pymavlink, system 250, a GCS
  heartbeat at 1 Hz): PX4's GCS link (18570 -> 14550), ArduCopter's SERIAL0 (TCP 5760,
  which hmmpc does not use here); every mode / armed change with its wall time, altitude
  (LOCAL_POSITION_NED), landed state, tilt (ATTITUDE), STATUSTEXTs and COMMAND_ACKs; the
  final mode / armed / altitude, and whether the vehicle ended landed and disarmed;
- the wire: the lossy-link relay (`sim_bridge.relay.UdpRelay`, the relay of ``sim-bridge
  relay``, run in a child process of this script so it has a core's worth of Python of its
  own) sits between the autopilot and hmmpc and records every mode command hmmpc sent
  (COMMAND_LONG DO_SET_MODE / NAV_LAND / ..., SET_MODE) with its fate. A cut is added at
  run time (``UdpRelay.add_cut``) when the mission reaches ``--fault-at``; its window in
  relay time is recorded, i.e. the equivalent ``sim-bridge relay --cut FROM:TO``.

Topology. PX4 SITL's onboard link sends to 127.0.0.1:14540 (from 14580): the relay listens
there and forwards to 127.0.0.1:14541, where ``hmmpc fly --connect udpin://0.0.0.0:14541``
listens; hmmpc's replies go back through the relay to 14580. ArduCopter SITL serves TCP
5760 to one client at a time and the relay is UDP: ArduCopter's SERIAL1 is started as
``--serial1 udpclient:127.0.0.1:14540`` (MAVLink 2 by default) and hmmpc flies that, through
the relay, while the monitor holds 5760 (it boots ArduCopter, sets ``GUID_OPTIONS = 8`` and
watches). ArduCopter exits with its parent: this script is its parent for the whole case.

Cases (``--cases``, comma-separated, ``NAME:N`` runs a case N times; ``all``):

- ``px4_cut_land``: ``COM_OBL_RC_ACT = 4`` (Land); a 2 s cut of both directions. Expected:
  PX4's own failsafe lands, hmmpc never switches it to Hold, ``mode_chosen_by`` names the
  autopilot's failsafe.
- ``px4_sigterm``: SIGTERM to hmmpc. Expected: lands, confirmed, then disarmed.
- ``px4_reboot``: the monitor (a second client, on the GCS link) sends
  MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (246) param1 = 1, then the variants (param2 = 1;
  ArduPilot's force value 20190226 in param6; param1 = 2 shutdown; param1 = 3 bootloader)
  while the first are refused; every COMMAND_ACK and STATUSTEXT is recorded. If PX4 exits,
  it is started again on the same ports (a reboot), parameters kept. Expected: a reboot is
  named (outcome ``rebooted``), or, refused, the flight goes on and completes.
- ``px4_reboot_restart``: a reboot as the wire sees one, since PX4 SITL refuses the
  command: PX4 is killed (SIGKILL, its own process group) mid-mission and started again
  at once on the same ports with its parameters (boots disarmed, on the ground, clock at
  0). Expected: outcome ``rebooted``, never a silent stop.
- ``ap_cut``: the same 2 s cut on ArduCopter (GUIDED; no offboard-loss mode switch there,
  GUID_TIMEOUT 3 s). Expected: hmmpc asks for BRAKE once a heartbeat newer than the outage
  shows GUIDED, confirmed.
- ``px4_delay_100ms``: 100 ms +- 30 ms (normal) one-way delay, both directions, whole flight.
- ``px4_radio_57600``: both of ``px4_radio_57600_default`` (no ``--controller``: the
  default must refuse before arming) and ``px4_radio_57600_radio``
  (``configs/controllers/hmmpc_radio.toml``: should fly the hover): a 57600-baud throttle
  (5.76 kB/s) with a 2048-byte queue, both directions.

The default set is the four the acceptance names plus ``px4_reboot_restart``.

Run it with the interpreter of the venv whose ``hmmpc_offboard`` you want to fly (the
configs are read from that package's repository, or ``--repo``):

    python benchmarks/real_links.py --px4 <PX4 build dir> \\
        --arducopter <ardupilot>/build/sitl/bin/arducopter \\
        --ap-defaults <ardupilot>/Tools/autotest/default_params/copter.parm \\
        --out runs/real_links [--cases px4_cut_land:3,px4_sigterm,...] [--fault-at 10]

Output in ``--out``: per case a folder (``fly.csv`` + ``fly.csv.meta.json``, hmmpc's
stdout, the autopilot's console, the monitor's record ``monitor.json``, the relay's
counters and the mode commands it saw ``relay.json``, ``case.json``) and ``summary.json``
(every case; rewritten after each). Everything on 127.0.0.1; every wait bounded; one SITL
at a time; every process started here is ended here by its pid in ``finally`` blocks.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import itertools
import json
import math
import os
import re
import select
import shutil
import signal
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # before pymavlink
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run as a script: the repo

from hmmpc_offboard.realsitl import process as realsitl_process
from hmmpc_offboard.realsitl.ardupilot import NOTEWORTHY as AP_NOTEWORTHY
from hmmpc_offboard.realsitl.process import (
    noteworthy_lines,
    tcp_port_free,
    udp_port_free,
)
from hmmpc_offboard.realsitl.px4 import clean_rootfs

# ------------------------------------------------------------------------------------------
# constants
# ------------------------------------------------------------------------------------------

PX4_ENV = {
    "PX4_SYS_AUTOSTART": "10040",
    "PX4_SIMULATOR": "sihsim",
    "PX4_SIM_MODEL": "sihsim_quadx",
    "HEADLESS": "1",
}
PX4_READY = "Ready for takeoff"
PX4_UDP_PORTS = (18570, 14580, 14280, 13030, 19450)  # instance 0's own links
RELAY_PORT = 14540  # PX4's onboard link (and ArduCopter's SERIAL1 here) send to it
CLIENT_PORT = 14541  # hmmpc's udpin port behind the relay
GCS_PORT = 14550  # PX4's GCS link sends here: the monitor
AP_TCP = 5760
AP_TCP_PORTS = (5760, 5762, 5763)
AP_LISTENING = "Waiting for connection"
AP_HOME = "-35.363261,149.165230,584,353"
MONITOR_SYSID = 250
MONITOR_COMPID = 190

PX4_MODES = {
    (1, 0): "MANUAL",
    (2, 0): "ALTCTL",
    (3, 0): "POSCTL",
    (4, 1): "AUTO.READY",
    (4, 2): "AUTO.TAKEOFF",
    (4, 3): "AUTO.LOITER",
    (4, 4): "AUTO.MISSION",
    (4, 5): "AUTO.RTL",
    (4, 6): "AUTO.LAND",
    (4, 7): "AUTO.RTGS",
    (4, 9): "AUTO.PRECLAND",
    (5, 0): "ACRO",
    (6, 0): "OFFBOARD",
    (7, 0): "STABILIZED",
    (8, 0): "RATTITUDE",
    (9, 0): "TERMINATION",
}
AP_MODES = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    16: "POSHOLD",
    17: "BRAKE",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
}
HOLD_MODES = {"AUTO.LOITER", "BRAKE", "LOITER", "POSHOLD"}
LAND_MODES = {"AUTO.LAND", "LAND"}
OFFBOARD_MODES = {"OFFBOARD", "GUIDED", "GUIDED_NOGPS"}
# COMMAND_LONG / COMMAND_INT commands that change the mode; SET_MODE is message 11.
MODE_COMMANDS = {
    176: "DO_SET_MODE",
    20: "NAV_RETURN_TO_LAUNCH",
    21: "NAV_LAND",
    22: "NAV_TAKEOFF",
    400: "COMPONENT_ARM_DISARM",
}
MISSION_LINE = re.compile(r"^\s*\[MISSION\s*\]\s+([\d.]+)/([\d.]+) s")
PHASE_LINE = re.compile(r"^\s*\[(\w+)\s*\]")
MAV_RESULT = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}
REBOOT_VARIANTS = (  # (label, params 1..7) of MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN (246)
    ("param1=1 (reboot)", (1, 0, 0, 0, 0, 0, 0)),
    ("param1=1 param2=1 (reboot, companion too)", (1, 1, 0, 0, 0, 0, 0)),
    ("param1=1 param6=20190226 (ArduPilot's force value)", (1, 0, 0, 0, 0, 20190226, 0)),
    ("param1=3 (reboot to bootloader)", (3, 0, 0, 0, 0, 0, 0)),
    ("param1=2 (shutdown)", (2, 0, 0, 0, 0, 0, 0)),
)

# Bounds (wall seconds).
PX4_READY_TIMEOUT_S = 60.0
PX4_SETTLE_S = 5.0  # after READY, as benchmarks/real_sitl.py: EKF heading settles
AP_LISTEN_TIMEOUT_S = 30.0
HEARTBEAT_TIMEOUT_S = 30.0
PX4_FLIGHT_TIMEOUT_S = 240.0
AP_FLIGHT_TIMEOUT_S = 360.0  # + ArduCopter's ~40 s pre-arm wait
POST_WATCH_MAX_S = 90.0  # after hmmpc exits: until disarmed, or a hold held this long
POST_WATCH_HOLD_S = 15.0
PORTS_TIMEOUT_S = 60.0
RELAY_MAX_S = 900.0

_LIVE: list[Callable[[], None]] = []  # stoppers of what runs now (SIGTERM / atexit path)


def say(text: str) -> None:
    print(text, flush=True)


def mode_name(autopilot: str, custom_mode: int) -> str:
    if autopilot == "px4":
        key = ((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
        return PX4_MODES.get(key, PX4_MODES.get((key[0], 0), f"0x{custom_mode:08x}"))
    return AP_MODES.get(custom_mode, f"mode {custom_mode}")


def wait_ports(check: Callable[[int], bool], ports: tuple[int, ...], what: str) -> None:
    busy = f"{what} ports {{busy}} still taken: another SITL or client runs"
    realsitl_process.wait_ports(check, ports, PORTS_TIMEOUT_S, busy)


def _stop_group(
    p: subprocess.Popen | None, first: int = signal.SIGTERM, wait_s: float = 5.0
) -> None:
    """End a process started here with ``start_new_session`` (its pid is its group id):
    ``first``, then SIGKILL; by that pid only."""
    if p is None:
        return
    if p.poll() is None:
        for sig in (first, signal.SIGKILL):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, sig)
            try:
                p.wait(timeout=wait_s)
                break
            except subprocess.TimeoutExpired:
                continue
    with contextlib.suppress(ProcessLookupError, PermissionError):
        os.killpg(p.pid, signal.SIGKILL)  # children left in its group (PX4's rcS clients)
    with contextlib.suppress(subprocess.TimeoutExpired):
        p.wait(timeout=2.0)


# ------------------------------------------------------------------------------------------
# the autopilots
# ------------------------------------------------------------------------------------------


class Px4Sih:
    """PX4 SIH instance 0 from a build dir; a clean start deletes its parameters, dataman
    and eeprom; `restart` keeps them (a reboot)."""

    name = "px4"

    def __init__(self, build: Path, case_dir: Path) -> None:
        self.build = build.resolve()
        self.case_dir = case_dir
        self.proc: subprocess.Popen | None = None
        self.starts: list[dict[str, Any]] = []
        self._n = 0

    def clean(self) -> None:
        clean_rootfs(self.build)

    def console(self) -> Path:
        return self.case_dir / (f"px4.{self._n}.log" if self._n else "px4.log")

    def start(self, clean: bool = True) -> float:
        if not (self.build / "bin" / "px4").is_file():
            raise FileNotFoundError(f"{self.build}/bin/px4: no PX4 SITL build there")
        wait_ports(udp_port_free, PX4_UDP_PORTS, "PX4 UDP")
        if clean:
            self.clean()
        log = self.console()
        t0 = time.monotonic()
        with log.open("wb") as out:
            self.proc = subprocess.Popen(
                ["./bin/px4", "-d", "-i", "0"],
                cwd=self.build,
                env={**os.environ, **PX4_ENV},
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        while PX4_READY not in log.read_text(errors="replace"):
            if self.proc.poll() is not None:
                raise RuntimeError(f"PX4 exited with {self.proc.returncode} before {PX4_READY!r}")
            if time.monotonic() - t0 > PX4_READY_TIMEOUT_S:
                raise RuntimeError(f"PX4: no {PX4_READY!r} within {PX4_READY_TIMEOUT_S:g} s")
            time.sleep(0.1)
        ready = time.monotonic() - t0
        self.starts.append(
            {
                "pid": self.proc.pid,
                "clean": clean,
                "ready_after_s": round(ready, 2),
                "wall": time.time(),
                "console": str(log),
            }
        )
        return ready

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def set_onboard_rate(self, rate_b_s: int) -> list[str]:
        """Restart the onboard link (UDP 14580 -> 14540) with a data rate of ``rate_b_s``
        (what MAV_x_RATE does on a serial port), through PX4's own shell client."""
        cmds = [
            ["./bin/px4-mavlink", "--instance", "0", "stop", "-u", "14580"],
            [
                "./bin/px4-mavlink",
                "--instance",
                "0",
                "start",
                "-x",
                "-u",
                "14580",
                "-r",
                str(int(rate_b_s)),
                "-f",
                "-m",
                "onboard",
                "-o",
                str(RELAY_PORT),
            ],
        ]
        done = []
        for c in cmds:
            r = subprocess.run(c, cwd=self.build, capture_output=True, text=True, timeout=15)
            done.append(f"{' '.join(c)} -> rc {r.returncode}")
            time.sleep(1.0)
        return done

    def kill_now(self) -> None:
        """SIGKILL to its own process group: power cut."""
        p = self.proc
        _stop_group(p, first=signal.SIGKILL, wait_s=5.0)

    def restart(self) -> float:
        """Started again on the same ports with its parameters (what a reboot looks like)."""
        self.stop()
        self._n += 1
        return self.start(clean=False)

    def stop(self) -> None:
        _stop_group(self.proc)

    def noteworthy(self, limit: int = 60) -> list[str]:
        keys = (
            "WARN",
            "ERROR",
            "fail",
            "Fail",
            "denied",
            "lost",
            "reboot",
            "Reboot",
            "shutdown",
            "Shutdown",
            "Exiting",
            "land",
            "Land",
            "Disarm",
            "Arm",
        )
        harmless = ("IMU_GYRO_FFT_EN", "UXRCE_DDS", "uxrce_dds_client", "/dev/led0")
        seen: list[str] = []
        for i in range(self._n + 1):
            p = self.case_dir / (f"px4.{i}.log" if i else "px4.log")
            if not p.is_file():
                continue
            text = p.read_text(errors="replace")
            text = text[text.find(PX4_READY) :] if PX4_READY in text else text
            for ln in text.splitlines():
                ln = ln.strip()
                if any(k in ln for k in keys) and not any(h in ln for h in harmless):
                    if ln not in seen:
                        seen.append(f"[{i}] {ln}")
        return seen[:limit]


class ArduCopterSitl:
    """ArduCopter SITL instance 0 (``+`` frame, CMAC), a clean run dir, SERIAL1 as a UDP
    client to the relay. It blocks until a client connects to TCP 5760 (the monitor)."""

    name = "ap"

    def __init__(self, binary: Path, defaults: Path, run_dir: Path, case_dir: Path) -> None:
        self.binary = binary.resolve()
        self.defaults = defaults.resolve()
        self.run_dir = run_dir.resolve()
        self.case_dir = case_dir
        self.proc: subprocess.Popen | None = None
        self.starts: list[dict[str, Any]] = []

    def command(self) -> list[str]:
        return [
            str(self.binary),
            "--model",
            "+",
            "--speedup",
            "1",
            "--defaults",
            str(self.defaults),
            "-I0",
            "--home",
            AP_HOME,
            "--serial1",
            f"udpclient:127.0.0.1:{RELAY_PORT}",
        ]

    def console(self) -> Path:
        return self.case_dir / "arducopter.log"

    def start(self) -> float:
        if not self.binary.is_file():
            raise FileNotFoundError(f"{self.binary}: no ArduCopter SITL binary")
        wait_ports(tcp_port_free, AP_TCP_PORTS, "ArduCopter TCP")
        self.run_dir.mkdir(parents=True, exist_ok=True)
        for p in self.run_dir.iterdir():  # clean: no eeprom.bin, logs, terrain
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p)
            else:
                p.unlink()
        t0 = time.monotonic()
        with self.console().open("wb") as out:
            self.proc = subprocess.Popen(
                self.command(),
                cwd=self.run_dir,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        while AP_LISTENING not in self.console().read_text(errors="replace"):
            if self.proc.poll() is not None:
                raise RuntimeError(f"arducopter exited with {self.proc.returncode}")
            if time.monotonic() - t0 > AP_LISTEN_TIMEOUT_S:
                raise RuntimeError(f"arducopter: no {AP_LISTENING!r} in {AP_LISTEN_TIMEOUT_S:g} s")
            time.sleep(0.1)
        t = time.monotonic() - t0
        self.starts.append(
            {
                "pid": self.proc.pid,
                "listening_after_s": round(t, 2),
                "wall": time.time(),
                "console": str(self.console()),
            }
        )
        return t

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> None:
        _stop_group(self.proc)

    def noteworthy(self, limit: int = 40) -> list[str]:
        text = ""
        with contextlib.suppress(FileNotFoundError):
            text = self.console().read_text(errors="replace")
        return noteworthy_lines(text, AP_NOTEWORTHY, limit=limit)


# ------------------------------------------------------------------------------------------
# the monitor: a second MAVLink client on the autopilot's own link
# ------------------------------------------------------------------------------------------


class Monitor:
    """pymavlink client (system 250, GCS heartbeat 1 Hz) on PX4's GCS link or ArduCopter's
    TCP 5760, on a thread: the autopilot's side of every case. Also sets parameters and
    sends commands (all from this one client)."""

    def __init__(self, url: str, autopilot: str) -> None:
        from pymavlink import mavutil

        self.mavutil = mavutil
        self.url = url
        self.autopilot = autopilot
        self.conn = mavutil.mavlink_connection(
            url, source_system=MONITOR_SYSID, source_component=MONITOR_COMPID, autoreconnect=False
        )
        self._send_lock = threading.Lock()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.t0_wall = time.time()
        self.target = (1, 1)
        self.hb_wall = math.nan
        self.hb_count = 0
        self.mode = ""
        self.custom_mode: int | None = None
        self.armed: bool | None = None
        self.system_status: int | None = None
        self.timeline: list[dict[str, Any]] = []  # (mode, armed) changes
        self.alt_m = math.nan
        self.vz_m_s = math.nan
        self.alt_wall = math.nan
        self.max_alt_m = -math.inf
        self.landed_state: int | None = None
        self.tilt_deg = math.nan
        self.max_tilt_deg = 0.0
        self.max_tilt_armed_deg = 0.0
        self.time_boot_ms: int | None = None
        self.boot_resets: list[dict[str, Any]] = []
        self.statustexts: list[dict[str, Any]] = []
        self.acks: list[dict[str, Any]] = []
        self.params: dict[str, tuple[float, float]] = {}  # name -> (raw value, wall)
        self._last_hb_rx = 0.0
        self._boot_by_type: dict[str, int] = {}
        self.samples: list[tuple[float, float, float]] = []  # armed: (wall, alt, vz) ~10 Hz
        self._last_sample = 0.0
        self._last_request = -math.inf
        self._thread = threading.Thread(target=self._run, name="monitor", daemon=True)

    # -- thread --------------------------------------------------------------------------------
    def start(self) -> Monitor:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(3.0)
        with contextlib.suppress(Exception):
            self.conn.close()

    def _send_heartbeat(self) -> None:
        m = self.mavutil.mavlink
        with self._send_lock:
            self.conn.mav.heartbeat_send(
                m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, m.MAV_STATE_ACTIVE
            )

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                with contextlib.suppress(OSError):
                    self._send_heartbeat()
                next_hb = now + 1.0
            try:
                msg = self.conn.recv_match(blocking=True, timeout=0.2)
            except (OSError, ConnectionError):
                time.sleep(0.2)
                continue
            if msg is None:
                continue
            try:
                self._on(msg)
            except Exception as exc:  # a monitor must not die of one odd frame
                self.statustexts.append({"wall": time.time(), "text": f"(monitor error {exc!r})"})

    def _on(self, msg: Any) -> None:
        t = msg.get_type()
        if t == "BAD_DATA":
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src[0] == MONITOR_SYSID:
            return
        wall = time.time()
        boot = getattr(msg, "time_boot_ms", None)
        if boot is not None and src == self.target and t in ("ATTITUDE", "LOCAL_POSITION_NED"):
            # per message type (some carry a sample's stamp, not the clock's)
            last = self._boot_by_type.get(t)
            if last is not None and boot + 2000 < last:
                self.boot_resets.append({"wall": wall, "msg": t, "from_ms": last, "to_ms": boot})
                self.request_streams()
            self._boot_by_type[t] = boot
            self.time_boot_ms = boot
        if t == "HEARTBEAT":
            if msg.autopilot == self.mavutil.mavlink.MAV_AUTOPILOT_INVALID or src != self.target:
                return
            if time.monotonic() - self._last_hb_rx > 3.0 and self.hb_count:
                self.request_streams()  # back after a silence (a restart): ask again
            self._last_hb_rx = time.monotonic()
            armed = bool(msg.base_mode & self.mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            name = mode_name(self.autopilot, msg.custom_mode)
            with self._lock:
                self.hb_count += 1
                self.hb_wall = wall
                if name != self.mode or armed != self.armed:
                    self.timeline.append(
                        {
                            "wall": wall,
                            "mode": name,
                            "armed": armed,
                            "system_status": msg.system_status,
                            "alt_m": _r(self.alt_m),
                        }
                    )
                self.mode, self.armed, self.custom_mode = name, armed, msg.custom_mode
                self.system_status = msg.system_status
        elif t == "LOCAL_POSITION_NED" and src == self.target:
            self.alt_m, self.vz_m_s, self.alt_wall = -msg.z, msg.vz, wall
            if self.armed:
                self.max_alt_m = max(self.max_alt_m, -msg.z)
                if wall - self._last_sample > 0.09:
                    self.samples.append((round(wall, 3), round(-msg.z, 3), round(msg.vz, 3)))
                    self._last_sample = wall
        elif t == "ATTITUDE" and src == self.target:
            tilt = math.degrees(
                math.acos(max(-1.0, min(1.0, math.cos(msg.roll) * math.cos(msg.pitch))))
            )
            self.tilt_deg = tilt
            self.max_tilt_deg = max(self.max_tilt_deg, tilt)
            if self.armed:
                self.max_tilt_armed_deg = max(self.max_tilt_armed_deg, tilt)
        elif t == "EXTENDED_SYS_STATE" and src == self.target:
            self.landed_state = msg.landed_state
        elif t == "STATUSTEXT":
            text = (
                msg.text if isinstance(msg.text, str) else bytes(msg.text).decode(errors="replace")
            )
            self.statustexts.append(
                {"wall": wall, "severity": msg.severity, "text": text.rstrip("\x00")}
            )
        elif t == "COMMAND_ACK":
            if getattr(msg, "target_system", MONITOR_SYSID) in (0, MONITOR_SYSID):
                self.acks.append(
                    {
                        "wall": wall,
                        "command": msg.command,
                        "result": msg.result,
                        "result_name": MAV_RESULT.get(msg.result, str(msg.result)),
                        "progress": getattr(msg, "progress", None),
                        "result_param2": getattr(msg, "result_param2", None),
                    }
                )
        elif t == "PARAM_VALUE":
            self.params[msg.param_id] = (msg.param_value, wall)

    # -- use -------------------------------------------------------------------------------------
    def wait_heartbeat(self, timeout_s: float = HEARTBEAT_TIMEOUT_S) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.hb_count:
                return True
            time.sleep(0.1)
        return False

    def command_long(
        self, command: int, params: tuple[float, ...], wait_s: float = 3.0
    ) -> dict | None:
        """Send one COMMAND_LONG; the first COMMAND_ACK for it within ``wait_s``."""
        n0 = len(self.acks)
        p = list(params) + [0.0] * (7 - len(params))
        with self._send_lock:
            self.conn.mav.command_long_send(self.target[0], self.target[1], command, 0, *p)
        end = time.monotonic() + wait_s
        while time.monotonic() < end:
            for a in self.acks[n0:]:
                if a["command"] == command:
                    return a
            time.sleep(0.05)
        return None

    def request_streams(self) -> None:
        """Telemetry on this link (PX4 GCS link / ArduCopter SERIAL0): altitude, attitude,
        landed state. SET_MESSAGE_INTERVAL; ArduCopter also REQUEST_DATA_STREAM."""
        rates = {32: 10.0, 30: 10.0, 245: 2.0, 33: 5.0}  # LOCAL_POSITION_NED, ATTITUDE, ESS, GPI
        if time.monotonic() - self._last_request < 5.0:
            return
        self._last_request = time.monotonic()
        try:
            with self._send_lock:
                if self.autopilot == "ap":
                    self.conn.mav.request_data_stream_send(self.target[0], self.target[1], 0, 4, 1)
                for msgid, hz in rates.items():
                    self.conn.mav.command_long_send(
                        self.target[0], self.target[1], 511, 0, msgid, 1e6 / hz, 0, 0, 0, 0, 0
                    )
        except OSError:
            pass

    def set_param(
        self, name: str, value: float, is_int: bool = True, timeout_s: float = 15.0
    ) -> float:
        """PARAM_SET until its PARAM_VALUE echo matches (PX4 encodes integers bytewise in the
        float field; ArduPilot casts): the value read back."""
        m = self.mavutil.mavlink
        ptype = m.MAV_PARAM_TYPE_INT32 if is_int else m.MAV_PARAM_TYPE_REAL32
        if self.autopilot == "px4" and is_int:
            wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
        else:
            wire = float(value)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.params.pop(name, None)
            with self._send_lock:
                self.conn.mav.param_set_send(
                    self.target[0], self.target[1], name.encode(), wire, ptype
                )
            t1 = time.monotonic() + 2.0
            while time.monotonic() < t1:
                got = self.params.get(name)
                if got is not None:
                    v = got[0]
                    if self.autopilot == "px4" and is_int:
                        v = struct.unpack("<i", struct.pack("<f", v))[0]
                    if (int(v) == int(value)) if is_int else abs(v - value) < 1e-6:
                        return float(v)
                    break
                time.sleep(0.05)
        raise RuntimeError(f"{name} = {value:g} not confirmed in {timeout_s:g} s")

    def snapshot(self) -> dict[str, Any]:
        with self._lock:
            return {
                "mode": self.mode,
                "armed": self.armed,
                "alt_m": _r(self.alt_m),
                "vz_m_s": _r(self.vz_m_s),
                "landed_state": self.landed_state,
                "system_status": self.system_status,
                "tilt_deg": _r(self.tilt_deg),
                "heartbeat_age_s": _r(time.time() - self.hb_wall),
                "alt_age_s": _r(time.time() - self.alt_wall),
            }

    def record(self) -> dict[str, Any]:
        return {
            "url": self.url,
            "heartbeats": self.hb_count,
            "final": self.snapshot(),
            "timeline": self.timeline,
            "max_alt_m": _r(self.max_alt_m),
            "max_tilt_deg": _r(self.max_tilt_deg),
            "max_tilt_armed_deg": _r(self.max_tilt_armed_deg),
            "boot_resets": self.boot_resets,
            "statustexts": self.statustexts,
            "acks": self.acks,
            "touchdowns": self.touchdowns(),
        }

    def touchdowns(self) -> list[dict[str, Any]]:
        """Per disarm after a flight: the largest descent rate (the estimate's vz, down +)
        in the 6 s before it, and the altitude it was at."""
        out = []
        for a, b in itertools.pairwise(self.timeline):
            if a["armed"] and not b["armed"]:
                win = [x for x in self.samples if b["wall"] - 6.0 <= x[0] <= b["wall"]]
                if win:
                    w = max(win, key=lambda x: x[2])
                    out.append(
                        {"disarm_wall": b["wall"], "max_descent_m_s": w[2], "at_alt_m": w[1]}
                    )
        return out


def _r(x: float | None, nd: int = 3) -> float | None:
    if x is None or not isinstance(x, int | float) or not math.isfinite(x):
        return None
    return round(float(x), nd)


# ------------------------------------------------------------------------------------------
# the relay, in a child process of this script
# ------------------------------------------------------------------------------------------


def relay_child(spec_json: str) -> int:
    """``--relay-child SPEC``: run `UdpRelay` (a thread) and take commands on stdin, one a
    line: ``cut DUR`` (both directions, from now: answers ``{"cut": [from, to]}`` in relay
    time), ``stop``. At the end one line ``{"counters": ..., "mode_commands": [...]}``."""
    from sim_bridge.relay import (
        UP,
        UdpRelay,
        frame_header,
        read_field,
        relay_config_from_table,
        split_frames,
    )

    spec = json.loads(spec_json)
    cfg = relay_config_from_table(spec["table"])
    commands: list[dict[str, Any]] = []
    setpoints: list[tuple[float, str]] = []  # (wall, fate) of the client's setpoint datagrams
    heartbeats: list[tuple[float, str]] = []  # (wall, fate) of the autopilot's heartbeats

    def observer(ev: Any) -> None:  # cheap: mode commands, setpoint and heartbeat times
        frames = [fr for ok, fr in split_frames(ev.data) if ok]
        if ev.direction != UP:
            if any(frame_header(fr)[0] == 0 for fr in frames):
                heartbeats.append((round(ev.wall_s, 3), ev.fate))
            return
        if any(frame_header(fr)[0] in (82, 84, 86) for fr in frames):
            setpoints.append((round(ev.wall_s, 3), ev.fate))
        for fr in frames:
            msgid = frame_header(fr)[0]
            if msgid in (76, 75):
                cmd = read_field(fr, "command")
                if cmd in MODE_COMMANDS:
                    commands.append(
                        {
                            "wall": round(ev.wall_s, 3),
                            "t": round(ev.t, 3),
                            "msg": "COMMAND_LONG" if msgid == 76 else "COMMAND_INT",
                            "command": MODE_COMMANDS[cmd],
                            "param1": read_field(fr, "param1"),
                            "param2": read_field(fr, "param2"),
                            "param3": read_field(fr, "param3"),
                            "fate": ev.fate,
                        }
                    )
            elif msgid == 11:
                commands.append(
                    {
                        "wall": round(ev.wall_s, 3),
                        "t": round(ev.t, 3),
                        "msg": "SET_MODE",
                        "custom_mode": read_field(fr, "custom_mode"),
                        "fate": ev.fate,
                    }
                )

    relay = UdpRelay(
        cfg,
        client_addr=("127.0.0.1", spec["client_port"]),
        autopilot_port=spec["listen"],
        observer=observer,
    )
    relay.start()
    print(
        json.dumps(
            {
                "ready": True,
                "autopilot_port": relay.autopilot_port,
                "client_port": relay.client_port,
            }
        ),
        flush=True,
    )
    cuts: list[list[float]] = []
    try:
        for line in sys.stdin:
            words = line.split()
            if not words:
                continue
            if words[0] == "cut":
                dur = float(words[1])
                t = relay.model_time()
                relay.add_cut("both", t, t + dur)
                cuts.append([round(t, 3), round(t + dur, 3)])
                print(json.dumps({"cut": cuts[-1], "wall": time.time()}), flush=True)
            elif words[0] == "stop":
                break
    finally:
        relay.close()
        print(
            json.dumps(
                {
                    "counters": relay.counters(),
                    "cuts": cuts,
                    "mode_commands": commands,
                    "setpoints": setpoints,
                    "heartbeats": heartbeats,
                }
            ),
            flush=True,
        )
    return 0


class RelayProc:
    """The relay child: start, cut, stop (bounded), its record."""

    def __init__(self, table: dict[str, Any], case_dir: Path) -> None:
        self.table = {"seed": 1, "max_duration_s": RELAY_MAX_S, **table}
        self.case_dir = case_dir
        spec = {"table": self.table, "listen": RELAY_PORT, "client_port": CLIENT_PORT}
        self.stderr = (case_dir / "relay.stderr").open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, str(Path(__file__).resolve()), "--relay-child", json.dumps(spec)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self.stderr,
            start_new_session=True,
            text=True,
        )
        self.record: dict[str, Any] = {"table": self.table, "cuts": []}
        ready = self._line(15.0)
        if not ready or not ready.get("ready"):
            self.stop()
            raise RuntimeError(
                f"relay did not start: {(case_dir / 'relay.stderr').read_text()[-500:]}"
            )

    def _line(self, timeout_s: float) -> dict | None:
        assert self.proc.stdout is not None
        r, _, _ = select.select([self.proc.stdout], [], [], timeout_s)
        if not r:
            return None
        line = self.proc.stdout.readline()
        return json.loads(line) if line.strip() else None

    def cut(self, dur_s: float) -> dict | None:
        assert self.proc.stdin is not None
        self.proc.stdin.write(f"cut {dur_s}\n")
        self.proc.stdin.flush()
        ans = self._line(5.0)
        if ans and "cut" in ans:
            self.record["cuts"].append(ans["cut"])
        return ans

    def stop(self) -> None:
        if self.proc.poll() is None:
            with contextlib.suppress(BrokenPipeError, OSError, ValueError):
                assert self.proc.stdin is not None
                self.proc.stdin.write("stop\n")
                self.proc.stdin.flush()
                self.proc.stdin.close()
            end = time.monotonic() + 10.0
            while time.monotonic() < end:
                ans = self._line(max(0.1, end - time.monotonic()))
                if ans is None:
                    break
                if "counters" in ans:
                    self.record.update(ans)
                    break
        _stop_group(self.proc, wait_s=3.0)
        with contextlib.suppress(Exception):
            self.stderr.close()


# ------------------------------------------------------------------------------------------
# hmmpc fly
# ------------------------------------------------------------------------------------------


class Hmmpc:
    """``hmmpc fly`` as a subprocess (its own session); stdout read on a thread for the
    phase and mission time; bounded."""

    def __init__(self, cmd: list[str], cwd: Path, stdout_path: Path) -> None:
        self.cmd = cmd
        self.out = stdout_path.open("w")
        self.t_start = time.monotonic()
        self.proc = subprocess.Popen(
            cmd,
            cwd=cwd,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            text=True,
            bufsize=1,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        self.phase = ""
        self.phase_wall: dict[str, float] = {}
        self.mission_t: float | None = None
        self.mission_t_wall = math.nan
        self.mission_first_wall = math.nan
        self.lines: list[str] = []
        self.signals: list[dict[str, Any]] = []
        self._thread = threading.Thread(target=self._read, name="hmmpc-stdout", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            wall = time.time()
            self.out.write(line)
            self.out.flush()
            self.lines.append(line.rstrip("\n"))
            m = PHASE_LINE.match(line)
            if m:
                ph = m.group(1)
                if ph != self.phase:
                    self.phase_wall.setdefault(ph, wall)
                self.phase = ph
            m = MISSION_LINE.match(line)
            if m:
                self.mission_t, self.mission_t_wall = float(m.group(1)), wall
                if not math.isfinite(self.mission_first_wall):
                    self.mission_first_wall = wall - float(m.group(1))

    def mission_time_now(self) -> float | None:
        """Mission seconds now (the last progress line plus the wall time since), while
        hmmpc is in MISSION."""
        if self.mission_t is None or self.phase != "MISSION":
            return None
        return self.mission_t + (time.time() - self.mission_t_wall)

    def running(self) -> bool:
        return self.proc.poll() is None

    def send_signal(self, sig: int) -> None:
        self.signals.append({"wall": time.time(), "signal": signal.Signals(sig).name})
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.proc.pid, sig)

    def elapsed(self) -> float:
        return time.monotonic() - self.t_start

    def finish(self, timeout_s: float) -> dict[str, Any]:
        """Wait for the exit (already bounded by the caller), else SIGINT (land), then
        SIGKILL. Its exit code."""
        timed_out = False
        try:
            rc = self.proc.wait(timeout=max(0.1, timeout_s))
        except subprocess.TimeoutExpired:
            timed_out = True
            self.send_signal(signal.SIGINT)
            try:
                rc = self.proc.wait(timeout=90.0)
            except subprocess.TimeoutExpired:
                _stop_group(self.proc, first=signal.SIGKILL)
                rc = self.proc.returncode
        self._thread.join(5.0)
        self.out.close()
        return {"returncode": rc, "timed_out": timed_out}

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=30.0)
            except subprocess.TimeoutExpired:
                pass
        _stop_group(self.proc, first=signal.SIGKILL)
        with contextlib.suppress(Exception):
            self.out.close()


# ------------------------------------------------------------------------------------------
# the cases
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    name: str
    autopilot: str  # px4 | ap
    what: str
    fault: str | None = None  # cut | sigterm | reboot_cmd | reboot_restart
    cut_s: float = 2.0
    relay: dict[str, Any] | None = field(default_factory=dict)  # None: no relay
    params: dict[str, int] = field(default_factory=dict)
    controller: str | None = "default"  # "default": the autopilot's tuned file; None: no flag
    px4_onboard_rate_b_s: int | None = None  # restart PX4's onboard link with this data rate
    controller_extra: str = ""  # TOML appended to the controller file (a copy in the case dir)
    expect: str = ""


CASES: dict[str, Case] = {
    c.name: c
    for c in (
        Case(
            "px4_cut_land",
            "px4",
            "COM_OBL_RC_ACT = 4 (Land), 2 s cut of both directions",
            fault="cut",
            params={"COM_OBL_RC_ACT": 4},
            expect="PX4's failsafe lands; hmmpc never asks for Hold; chosen by the autopilot's "
            "failsafe",
        ),
        Case(
            "px4_sigterm",
            "px4",
            "SIGTERM to hmmpc mid-mission",
            fault="sigterm",
            expect="lands, confirmed (AUTO.LAND on the heartbeat), then disarmed",
        ),
        Case(
            "px4_reboot",
            "px4",
            "MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN from a second client (GCS link)",
            fault="reboot_cmd",
            expect="a reboot named (outcome rebooted); or, refused, the flight goes on",
        ),
        Case(
            "px4_reboot_restart",
            "px4",
            "PX4 killed and restarted on the same ports mid-mission",
            fault="reboot_restart",
            expect="outcome rebooted, never a silent stop",
        ),
        Case(
            "ap_cut",
            "ap",
            "2 s cut of both directions on ArduCopter (GUIDED, GUID_TIMEOUT 3 s)",
            fault="cut",
            params={"GUID_OPTIONS": 8},
            expect="BRAKE requested after a post-outage heartbeat shows GUIDED, confirmed",
        ),
        Case(
            "px4_delay_100ms",
            "px4",
            "100 +- 30 ms one-way delay both directions, whole flight",
            relay={"both": {"delay_ms": 100.0, "jitter_ms": 30.0}},
            expect="completes or is refused before arming with a reason; no oscillation",
        ),
        Case(
            "px4_delay_100ms_allowed",
            "px4",
            "as px4_delay_100ms, with [runner.link] max_rtt_s = 0.4 appended to hmmpc_px4.toml "
            "(the measured delay still goes into the angle-loop design)",
            relay={"both": {"delay_ms": 100.0, "jitter_ms": 30.0}},
            controller_extra="\n[runner.link]\nmax_rtt_s = 0.4\n",
            expect="completes; max tilt; rtt_s / telemetry_age_s logged",
        ),
        Case(
            "px4_radio_57600_default",
            "px4",
            "57600 baud, 2048-byte queue; default controller",
            relay={"both": {"baud": 57600.0, "queue_bytes": 2048}},
            controller=None,
            expect="refused before arming",
        ),
        Case(
            "px4_radio_57600_radio",
            "px4",
            "57600 baud, 2048-byte queue; hmmpc_radio.toml",
            relay={"both": {"baud": 57600.0, "queue_bytes": 2048}},
            controller="configs/controllers/hmmpc_radio.toml",
            expect="flies the hover",
        ),
        # PX4 on a real 57600 radio sends at most MAV_x_RATE bytes/s (0: baud / 20 = 2880 B/s)
        # and scales its streams down to fit; SITL's onboard link runs at 4 MB/s, which alone
        # fills the throttle. These restart that link at 2880 B/s (px4-mavlink stop / start).
        Case(
            "px4_radio_57600_default_px4rate",
            "px4",
            "57600 baud, 2048-byte queue, PX4 onboard link limited to 2880 B/s; default controller",
            relay={"both": {"baud": 57600.0, "queue_bytes": 2048}},
            controller=None,
            px4_onboard_rate_b_s=2880,
            expect="refused before arming",
        ),
        Case(
            "px4_radio_57600_radio_px4rate",
            "px4",
            "57600 baud, 2048-byte queue, PX4 onboard link limited to 2880 B/s; hmmpc_radio.toml",
            relay={"both": {"baud": 57600.0, "queue_bytes": 2048}},
            controller="configs/controllers/hmmpc_radio.toml",
            px4_onboard_rate_b_s=2880,
            expect="flies the hover",
        ),
    )
}
GROUPS = {
    "px4_delay": ["px4_delay_100ms", "px4_delay_100ms_allowed"],
    "px4_radio_57600": [
        "px4_radio_57600_default",
        "px4_radio_57600_radio",
        "px4_radio_57600_default_px4rate",
        "px4_radio_57600_radio_px4rate",
    ],
}
DEFAULT_CASES = ["px4_cut_land", "px4_sigterm", "px4_reboot", "px4_reboot_restart", "ap_cut"]


def parse_cases(text: str) -> list[tuple[str, int]]:
    out: list[tuple[str, int]] = []
    for item in re.split(r"[,\s]+", text.strip()):
        if not item:
            continue
        name, _, n = item.partition(":")
        runs = int(n) if n else 1
        names = list(CASES) if name == "all" else GROUPS.get(name, [name])
        for nm in names:
            if nm not in CASES:
                raise SystemExit(
                    f"unknown case {nm!r}; known: {', '.join(list(CASES) + list(GROUPS))}"
                )
            out.append((nm, runs))
    return out


# ------------------------------------------------------------------------------------------
# the log and the meta
# ------------------------------------------------------------------------------------------


def _floats(rows: list[dict[str, str]], key: str) -> list[float]:
    out = []
    for r in rows:
        v = r.get(key, "")
        try:
            x = float(v)
        except (TypeError, ValueError):
            continue
        if math.isfinite(x):
            out.append(x)
    return out


def _stats(xs: list[float]) -> dict[str, float | None]:
    if not xs:
        return {"n": 0}
    s = sorted(xs)

    def q(p: float) -> float:
        return s[min(len(s) - 1, int(p * (len(s) - 1) + 0.5))]

    return {"n": len(s), "median": _r(q(0.5), 4), "p95": _r(q(0.95), 4), "max": _r(s[-1], 4)}


def log_metrics(csv_path: Path, phase_codes: dict[str, Any] | None) -> dict[str, Any]:
    if not csv_path.is_file():
        return {"log": "missing"}
    with csv_path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        return {"rows": 0}
    codes = {str(v): k for k, v in (phase_codes or {}).items()}

    def phase(r: dict[str, str]) -> str:
        p = r.get("phase", "")
        return codes.get(p, p)

    flying = [
        r for r in rows if phase(r) in ("TAKEOFF", "MISSION", "LAND", "FAILSAFE", "LINK_LOST")
    ]
    tilts = []
    for r in flying or rows:
        try:
            tilts.append(
                math.degrees(
                    math.acos(
                        max(
                            -1.0,
                            min(
                                1.0,
                                math.cos(float(r["roll_rad"])) * math.cos(float(r["pitch_rad"])),
                            ),
                        )
                    )
                )
            )
        except (KeyError, ValueError):
            pass
    out: dict[str, Any] = {
        "rows": len(rows),
        "max_tilt_deg": _r(max(tilts) if tilts else math.nan, 2),
        "max_sp_thrust": _r(max(_floats(rows, "sp_thrust"), default=math.nan), 3),
        "max_sp_thrust_n": _r(max(_floats(rows, "sp_thrust_n"), default=math.nan), 2),
        "max_alt_m": _r(-min(_floats(rows, "pos_d_m"), default=math.nan), 2),
    }
    for key in ("rtt_s", "telemetry_age_s", "latency_s", "att_age_s", "pos_age_s"):
        out[key] = _stats(_floats(rows, key))
    return out


def events_after(meta: dict[str, Any], t_from: float | None, limit: int = 60) -> list[Any]:
    ev = meta.get("events") or []
    if t_from is None:
        return ev[-limit:]
    return [e for e in ev if isinstance(e, list | tuple) and e and e[0] >= t_from - 1.0][:limit]


# ------------------------------------------------------------------------------------------
# one case
# ------------------------------------------------------------------------------------------


@dataclass
class Setup:
    repo: Path
    out: Path
    px4: Path | None
    ap_bin: Path | None
    ap_defaults: Path | None
    ap_run_dir: Path | None
    fault_at: float
    mission: Path


def hmmpc_command(case: Case, s: Setup, connect: str, csv_path: Path) -> list[str]:
    if case.autopilot == "px4":
        vehicle = s.repo / "configs/vehicles/px4_sih_quadx.toml"
        default_ctrl = s.repo / "configs/controllers/hmmpc_px4.toml"
    else:
        vehicle = s.repo / "configs/vehicles/ardupilot_sitl_quad.toml"
        default_ctrl = s.repo / "configs/controllers/hmmpc_ardupilot.toml"
    cmd = [
        sys.executable,
        "-m",
        "hmmpc_offboard.cli",
        "fly",
        "--connect",
        connect,
        "--vehicle",
        str(vehicle),
        "--mission",
        str(s.mission),
        "--log",
        str(csv_path),
    ]
    ctrl = (
        default_ctrl
        if case.controller == "default"
        else (s.repo / case.controller if case.controller is not None else None)
    )
    if ctrl is not None and case.controller_extra:
        copy = csv_path.parent / "controller.toml"
        # An overlay of the chosen file (its own `extends` resolves from its folder).
        copy.write_text(
            f"# {ctrl} + this case's lines\nextends = {str(ctrl.resolve())!r}\n"
            + case.controller_extra
        )
        ctrl = copy
    if ctrl is not None:
        cmd += ["--controller", str(ctrl)]
    return cmd


def perform_fault(
    case: Case, rec: dict[str, Any], hm: Hmmpc, mon: Monitor, relay: RelayProc | None, sitl: Any
) -> None:
    f: dict[str, Any] = {
        "kind": case.fault,
        "wall": time.time(),
        "mono": time.monotonic(),
        "mission_t_s": _r(hm.mission_time_now(), 2),
        "autopilot_before": mon.snapshot(),
    }
    rec["fault"] = f
    if case.fault == "cut":
        assert relay is not None
        ans = relay.cut(case.cut_s)
        f["relay_cut"] = ans
        f["equivalent_cli"] = (
            f"sim-bridge relay --listen {RELAY_PORT} --client 127.0.0.1:{CLIENT_PORT} "
            f"--cut {ans['cut'][0]:.2f}:{ans['cut'][1]:.2f}"
            if ans and "cut" in ans
            else None
        )
    elif case.fault == "sigterm":
        hm.send_signal(signal.SIGTERM)
    elif case.fault == "reboot_cmd":
        tries = []
        for label, params in REBOOT_VARIANTS:
            n_txt = len(mon.statustexts)
            t_sent = time.time()
            ack = mon.command_long(246, params, wait_s=3.0)
            time.sleep(0.5)
            exited = not sitl.alive()
            tries.append(
                {
                    "variant": label,
                    "params": list(params),
                    "sent_wall": t_sent,
                    "ack": ack and ack["result_name"],
                    "ack_raw": ack,
                    "statustexts": [x["text"] for x in mon.statustexts[n_txt:]],
                    "px4_exited": exited,
                    "armed": mon.armed,
                    "mode": mon.mode,
                }
            )
            say(
                f"   reboot {label}: ack {ack and ack['result_name']}, px4 exited {exited}, "
                f"texts {[x['text'] for x in mon.statustexts[n_txt:]]}"
            )
            if exited or (ack and ack["result"] == 0):
                # Accepted: give it 3 s to go; then start it again on the same ports.
                end = time.monotonic() + 3.0
                while sitl.alive() and time.monotonic() < end:
                    time.sleep(0.1)
                tries[-1]["px4_exited"] = not sitl.alive()
                tries[-1]["exit_code"] = sitl.proc.returncode if sitl.proc else None
                if not sitl.alive():
                    t0 = time.time()
                    ready = sitl.restart()
                    tries[-1]["restarted"] = {"wall": t0, "ready_after_s": round(ready, 2)}
                break
        f["reboot_tries"] = tries
    elif case.fault == "reboot_restart":
        sitl.kill_now()
        f["killed_wall"] = time.time()
        f["exit_code"] = sitl.proc.returncode if sitl.proc else None
        ready = sitl.restart()
        f["restarted_wall"] = time.time()
        f["ready_after_s"] = round(ready, 2)
    f["autopilot_after"] = mon.snapshot()


def post_watch(mon: Monitor, sitl: Any) -> dict[str, Any]:
    """After hmmpc exits: watch until disarmed, or the same hold mode for POST_WATCH_HOLD_S,
    or POST_WATCH_MAX_S."""
    t0 = time.monotonic()
    hold_since: float | None = None
    hold_mode = ""
    why = "max"
    while time.monotonic() - t0 < POST_WATCH_MAX_S:
        if not sitl.alive():
            why = "autopilot exited"
            break
        snap = mon.snapshot()
        if snap["armed"] is False and (snap["heartbeat_age_s"] or 99) < 3.0:
            time.sleep(1.5)  # a last altitude sample after the disarm
            why = "disarmed"
            break
        if snap["mode"] in HOLD_MODES and snap["armed"]:
            if snap["mode"] != hold_mode:
                hold_mode, hold_since = snap["mode"], time.monotonic()
            elif hold_since is not None and time.monotonic() - hold_since > POST_WATCH_HOLD_S:
                why = f"holding in {hold_mode}"
                break
        else:
            hold_mode, hold_since = "", None
        time.sleep(0.25)
    return {"watched_s": round(time.monotonic() - t0, 1), "ended": why}


def judge(case: Case, rec: dict[str, Any]) -> list[dict[str, Any]]:
    """The case's expectations, each a check with ok / not ok and what was seen."""
    res = rec.get("result") or {}
    ap = rec.get("autopilot_final") or {}
    tl = (rec.get("monitor") or {}).get("timeline") or []
    fault_wall = (rec.get("fault") or {}).get("wall")
    checks: list[dict[str, Any]] = []

    def check(name: str, ok: bool | None, seen: Any) -> None:
        checks.append({"check": name, "ok": ok, "seen": seen})

    after = [x for x in tl if fault_wall is not None and x["wall"] >= fault_wall]
    cmds = ((rec.get("relay") or {}).get("mode_commands")) or []
    cmds_after = [c for c in cmds if fault_wall is not None and c["wall"] >= fault_wall]
    hold_after = [x for x in after if x["mode"] in HOLD_MODES and x["armed"]]
    check("ended landed and disarmed", rec.get("landed_disarmed"), ap)
    if case.name == "px4_cut_land":
        check(
            "PX4 reached AUTO.LAND after the cut",
            any(x["mode"] == "AUTO.LAND" for x in after),
            [(round(x["wall"] - fault_wall, 2), x["mode"], x["armed"]) for x in after],
        )
        check(
            "never switched to Hold (AUTO.LOITER) after the cut",
            not hold_after,
            [(round(x["wall"] - fault_wall, 2), x["mode"]) for x in hold_after],
        )
        check("no mode command from hmmpc after the cut (relay)", not cmds_after, cmds_after)
        check(
            "mode_chosen_by is the autopilot's failsafe",
            res.get("mode_chosen_by") == "autopilot failsafe",
            res.get("mode_chosen_by"),
        )
    elif case.name == "px4_sigterm":
        check(
            "safe mode AUTO.LAND, confirmed",
            res.get("safe_mode") == "AUTO.LAND" and res.get("confirmed") is True,
            (res.get("safe_mode"), res.get("confirmed")),
        )
    elif case.name == "px4_reboot":
        tries = (rec.get("fault") or {}).get("reboot_tries") or []
        refused = bool(tries) and all(
            t["ack"] not in ("ACCEPTED",) and not t["px4_exited"] for t in tries
        )
        if refused:
            check(
                "reboot refused by PX4: the flight goes on and completes",
                res.get("outcome") == "completed",
                (res.get("outcome"), [t["ack"] for t in tries]),
            )
        else:
            check("named as a reboot", res.get("outcome") == "rebooted", res.get("outcome"))
    elif case.name == "px4_reboot_restart":
        check(
            "named as a reboot",
            res.get("outcome") == "rebooted",
            (res.get("outcome"), res.get("reason")),
        )
        check(
            "hmmpc exited (no silent hang)",
            rec.get("hmmpc", {}).get("timed_out") is False,
            rec.get("hmmpc", {}).get("returncode"),
        )
    elif case.name == "ap_cut":
        check(
            "safe mode BRAKE, confirmed",
            res.get("safe_mode") == "BRAKE" and res.get("confirmed") is True,
            (res.get("safe_mode"), res.get("confirmed")),
        )
        first_cmd = cmds_after[0] if cmds_after else None
        cut = ((rec.get("fault") or {}).get("relay_cut") or {}).get("wall")
        check(
            "hmmpc's first mode command after the cut came after it ended (relay)",
            first_cmd is None
            or (cut is not None and first_cmd["wall"] >= (cut + case.cut_s - 0.05)),
            first_cmd,
        )
        checks[0]["ok"] = None  # BRAKE holds in the air: landed is not expected
    elif case.name.startswith("px4_radio_57600_default"):
        check(
            "refused before arming",
            res.get("outcome") in ("refused", "aborted") and not any(x["armed"] for x in tl),
            (res.get("outcome"), res.get("reason")),
        )
        checks[0]["ok"] = None
    elif case.name.startswith("px4_radio_57600_radio"):
        check(
            "mission completed",
            res.get("outcome") == "completed",
            (res.get("outcome"), res.get("reason")),
        )
    elif case.name == "px4_delay_100ms_allowed":
        lg = rec.get("log") or {}
        check(
            "mission completed",
            res.get("outcome") == "completed",
            (res.get("outcome"), res.get("reason")),
        )
        check(
            "max tilt below 30 deg (no oscillation)",
            (lg.get("max_tilt_deg") or 0) < 30.0,
            lg.get("max_tilt_deg"),
        )
    elif case.name == "px4_delay_100ms":
        never_armed = not any(x["armed"] for x in tl)
        check(
            "completed, or refused / aborted before arming with a reason",
            res.get("outcome") == "completed"
            or (res.get("outcome") in ("refused", "aborted") and never_armed),
            (res.get("outcome"), res.get("reason")),
        )
        lg = rec.get("log") or {}
        if not never_armed:
            check(
                "max tilt below 30 deg (no oscillation)",
                (lg.get("max_tilt_deg") or 0) < 30.0,
                lg.get("max_tilt_deg"),
            )
    return checks


def run_case(case: Case, s: Setup, run_no: int, runs: int) -> dict[str, Any]:
    label = case.name if runs == 1 else f"{case.name}.{run_no}"
    d = s.out / label
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    csv_path = d / "fly.csv"
    rec: dict[str, Any] = {
        "case": label,
        "name": case.name,
        "what": case.what,
        "expect": case.expect,
        "autopilot": case.autopilot,
        "started_wall": time.time(),
        "loadavg_start": os.getloadavg(),
    }
    sitl: Any = None
    mon: Monitor | None = None
    relay: RelayProc | None = None
    hm: Hmmpc | None = None

    def stop_all() -> None:
        for fn in (
            lambda: hm and hm.kill(),
            lambda: relay and relay.stop(),
            lambda: mon and mon.close(),
            lambda: sitl and sitl.stop(),
        ):
            with contextlib.suppress(Exception):
                fn()

    _LIVE.append(stop_all)
    try:
        # 1. a clean autopilot, the monitor on its own link
        if case.autopilot == "px4":
            if s.px4 is None:
                raise RuntimeError("no --px4 build dir")
            wait_ports(udp_port_free, (RELAY_PORT, CLIENT_PORT, GCS_PORT), "client UDP")
            sitl = Px4Sih(s.px4, d)
            sitl.start(clean=True)
            mon = Monitor(f"udpin:127.0.0.1:{GCS_PORT}", "px4").start()
        else:
            if s.ap_bin is None or s.ap_defaults is None:
                raise RuntimeError("no --arducopter / --ap-defaults")
            wait_ports(udp_port_free, (RELAY_PORT, CLIENT_PORT), "client UDP")
            sitl = ArduCopterSitl(s.ap_bin, s.ap_defaults, s.ap_run_dir or (d / "ap-run"), d)
            sitl.start()
            mon = Monitor(f"tcp:127.0.0.1:{AP_TCP}", "ap").start()
        if not mon.wait_heartbeat():
            raise RuntimeError(f"monitor: no heartbeat on {mon.url}")
        mon.request_streams()
        rec["params"] = {}
        for name, value in case.params.items():
            rec["params"][name] = mon.set_param(name, value)
        if case.autopilot == "px4":
            for name in ("COM_OF_LOSS_T", "COM_FAIL_ACT_T"):  # recorded, not changed
                with contextlib.suppress(RuntimeError):
                    mon.params.pop(name, None)
                    with mon._send_lock:
                        mon.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
                    end = time.monotonic() + 2.0
                    while name not in mon.params and time.monotonic() < end:
                        time.sleep(0.05)
                    if name in mon.params:
                        rec["params"][name] = round(mon.params[name][0], 3)
            if case.px4_onboard_rate_b_s:
                rec["px4_onboard_link"] = sitl.set_onboard_rate(case.px4_onboard_rate_b_s)
            time.sleep(PX4_SETTLE_S)
        # 2. the relay
        if case.relay is not None:
            relay = RelayProc(case.relay, d)
            connect = f"udpin://0.0.0.0:{CLIENT_PORT}"
        else:
            connect = (
                "udpin://0.0.0.0:14540" if case.autopilot == "px4" else f"tcp:127.0.0.1:{AP_TCP}"
            )
        # 3. hmmpc
        cmd = hmmpc_command(case, s, connect, csv_path)
        rec["command"] = " ".join(cmd)
        say(f"   $ {rec['command']}")
        limit = PX4_FLIGHT_TIMEOUT_S if case.autopilot == "px4" else AP_FLIGHT_TIMEOUT_S
        hm = Hmmpc(cmd, s.repo, d / "hmmpc.out")
        fault_done = case.fault is None
        while hm.running() and hm.elapsed() < limit:
            if not fault_done:
                mt = hm.mission_time_now()
                if mt is not None and mt >= s.fault_at:
                    say(
                        f"   fault {case.fault} at mission t {mt:.1f} s "
                        f"(autopilot: {mon.mode}, armed {mon.armed}, alt {mon.alt_m:.2f} m)"
                    )
                    perform_fault(case, rec, hm, mon, relay, sitl)
                    fault_done = True
            time.sleep(0.05)
        rec["hmmpc"] = hm.finish(timeout_s=limit - hm.elapsed())
        rec["hmmpc"]["exit_wall"] = time.time()
        rec["hmmpc"]["phases_seen"] = list(hm.phase_wall)
        rec["hmmpc"]["signals"] = hm.signals
        rec["hmmpc"]["last_lines"] = hm.lines[-8:]
        if not fault_done and case.fault is not None:
            rec["fault"] = {
                "kind": case.fault,
                "performed": False,
                "why": "the mission never reached --fault-at",
            }
        rec["autopilot_at_hmmpc_exit"] = mon.snapshot()
        # 4. the autopilot afterwards
        rec["post_watch"] = post_watch(mon, sitl)
        fin = mon.snapshot()
        rec["autopilot_final"] = fin
        alt = fin["alt_m"]
        rec["landed_disarmed"] = bool(
            fin["armed"] is False
            and (fin["landed_state"] == 1 or (alt is not None and abs(alt) < 0.5))
        )
    except Exception as exc:
        rec["error"] = f"{type(exc).__name__}: {exc}"
        say(f"   ERROR {rec['error']}")
    finally:
        with contextlib.suppress(Exception):
            if hm is not None:
                hm.kill()
        if relay is not None:
            with contextlib.suppress(Exception):
                relay.stop()
            rec["relay"] = relay.record
        if mon is not None:
            rec["monitor"] = mon.record()
            with contextlib.suppress(Exception):
                mon.close()
        if sitl is not None:
            with contextlib.suppress(Exception):
                sitl.stop()
            rec["sitl_starts"] = sitl.starts
            rec["sitl_noteworthy"] = sitl.noteworthy()
            if isinstance(sitl, Px4Sih):
                logs = (sitl.build / "rootfs" / "0" / "log").rglob("*.ulg")
                rec["px4_ulogs"] = sorted(
                    str(p) for p in logs if p.stat().st_mtime >= rec["started_wall"]
                )
        _LIVE.remove(stop_all)
    meta_path = csv_path.with_name(csv_path.name + ".meta.json")
    meta: dict[str, Any] = {}
    if meta_path.is_file():
        try:
            meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as exc:
            rec["meta_error"] = str(exc)
    res = dict(meta.get("result") or {})
    stats = res.pop("stats", {}) or {}
    rec["result"] = res or None
    rec["result_stats"] = {
        k: stats.get(k)
        for k in (
            "ticks",
            "missed_ticks",
            "max_tick_interval_s",
            "setpoints_sent",
            "cancelled_commands",
            "clock_events",
            "rtt_median_s",
            "link_probe",
            "autopilots_seen",
            "hover_thrust",
            "latency_median_s",
            "latency_p99_s",
        )
    }
    # the events from a second before the fault on (autopilot time of the log's events):
    t_fault = None
    if rec.get("fault", {}).get("mono") and csv_path.is_file():
        t_fault = _autopilot_time_at(csv_path, rec["fault"]["mono"])
    rec["fault_autopilot_t_s"] = t_fault
    rec["events_after_fault"] = events_after(meta, t_fault)
    rec["log"] = log_metrics(csv_path, meta.get("phase_codes"))
    rec["wire_around_fault"] = wire_around_fault(rec, case)
    rec["checks"] = judge(case, rec)
    rec["verdict"] = (
        "error"
        if rec.get("error")
        else ("pass" if all(c["ok"] is not False for c in rec["checks"]) else "FAIL")
    )
    if "monitor" in rec:
        (d / "monitor.json").write_text(json.dumps(rec["monitor"], indent=2, default=str))
    if "relay" in rec:
        (d / "relay.json").write_text(json.dumps(rec["relay"], default=str))
        for k in ("setpoints", "heartbeats"):  # long: relay.json has them
            rec["relay"].pop(k, None)
    (d / "case.json").write_text(json.dumps(rec, indent=2, default=str))
    return rec


def wire_around_fault(rec: dict[str, Any], case: Case) -> dict[str, Any] | None:
    """What passed the relay around the fault (seconds from the fault): the client's
    setpoints (dropped in the cut, the first after it) and the autopilot's heartbeats (the
    first hmmpc could hear after the cut), against the autopilot's mode changes (monitor)."""
    relay = rec.get("relay") or {}
    f = rec.get("fault") or {}
    t0 = f.get("wall")
    if t0 is None or "setpoints" not in relay:
        return None
    cut_end = t0 + case.cut_s if f.get("kind") == "cut" else t0
    sp = relay.get("setpoints") or []
    hb = relay.get("heartbeats") or []
    first_sp = next((w for w, fate in sp if w >= cut_end and fate == "pass"), None)
    first_hb = next((w for w, fate in hb if w >= cut_end and fate == "pass"), None)
    last_sp = max((w for w, fate in sp), default=None)
    gaps = [b - a for (a, _), (b, _) in itertools.pairwise(sp) if a >= t0 - 1.0]
    out: dict[str, Any] = {
        "setpoints_in_cut": sum(1 for w, fate in sp if t0 <= w < cut_end),
        "setpoints_dropped": sum(1 for w, fate in sp if t0 - 1 <= w and fate != "pass"),
        "first_setpoint_passed_after_fault_end_s": _r(first_sp - t0 if first_sp else None),
        "first_heartbeat_passed_after_fault_end_s": _r(first_hb - t0 if first_hb else None),
        "setpoints_passed_before_that_heartbeat": (
            sum(1 for w, fate in sp if fate == "pass" and cut_end <= w < first_hb)
            if first_hb
            else None
        ),
        "last_setpoint_s": _r(last_sp - t0 if last_sp else None),
        "max_setpoint_gap_from_fault_s": _r(max(gaps) if gaps else None),
        "setpoints_per_s_after_fault": [
            sum(1 for w, _ in sp if t0 + k <= w < t0 + k + 1) for k in range(-1, 8)
        ],
    }
    return out


def _autopilot_time_at(csv_path: Path, wall: float) -> float | None:
    """The log's autopilot time ``t_s`` at a ``time.monotonic()`` reading (the log's
    ``wall_s`` column is CLOCK_MONOTONIC, shared by the processes of one machine)."""
    best = None
    with csv_path.open(newline="") as fh:
        for r in csv.DictReader(fh):
            try:
                w, t = float(r["wall_s"]), float(r["t_s"])
            except (KeyError, ValueError):
                continue
            if w <= wall:
                best = t
            else:
                break
    return best


# ------------------------------------------------------------------------------------------
# tables
# ------------------------------------------------------------------------------------------


def case_table(rec: dict[str, Any]) -> str:
    res = rec.get("result") or {}
    ap = rec.get("autopilot_final") or {}
    f = rec.get("fault") or {}
    lg = rec.get("log") or {}
    rows = [
        ("case", f"{rec['case']}: {rec['what']}"),
        ("hmmpc exit code", (rec.get("hmmpc") or {}).get("returncode")),
        ("outcome", res.get("outcome")),
        ("reason", res.get("reason")),
        ("safe_mode / confirmed", f"{res.get('safe_mode')} / {res.get('confirmed')}"),
        ("mode_chosen_by", res.get("mode_chosen_by")),
        ("hmmpc final_mode", res.get("final_mode")),
        (
            "fault",
            f"{f.get('kind')} at mission t {f.get('mission_t_s')} s"
            if f.get("wall")
            else f.get("why"),
        ),
        (
            "autopilot final mode / armed / alt",
            f"{ap.get('mode')} / {ap.get('armed')} / {ap.get('alt_m')} m "
            f"(landed_state {ap.get('landed_state')})",
        ),
        ("landed and disarmed", rec.get("landed_disarmed")),
        (
            "max tilt (log / autopilot, armed)",
            f"{lg.get('max_tilt_deg')} / "
            f"{(rec.get('monitor') or {}).get('max_tilt_armed_deg')} deg",
        ),
        (
            "max sp_thrust / sp_thrust_n",
            f"{lg.get('max_sp_thrust')} / {lg.get('max_sp_thrust_n')} N",
        ),
    ]
    for k in ("rtt_s", "telemetry_age_s"):
        st = lg.get(k) or {}
        if st.get("n"):
            rows.append(
                (f"log {k} median / p95 / max", f"{st['median']} / {st['p95']} / {st['max']}")
            )
    tl = (rec.get("monitor") or {}).get("timeline") or []
    t0 = f.get("wall")
    if tl:
        seq = [
            f"{(x['wall'] - t0):+.1f}s {x['mode']}{'*' if x['armed'] else ''}"
            if t0
            else f"{x['mode']}{'*' if x['armed'] else ''}"
            for x in tl
        ]
        rows.append(("autopilot modes (vs fault; * armed)", ", ".join(seq)))
    for td in (rec.get("monitor") or {}).get("touchdowns") or []:
        rows.append(
            (
                "touchdown (estimate)",
                f"max descent {td['max_descent_m_s']} m/s in the 6 s before "
                f"the disarm, at alt {td['at_alt_m']} m",
            )
        )
    wire = rec.get("wire_around_fault")
    if wire:
        rows.append(
            ("wire after the fault (relay)", ", ".join(f"{k} {v}" for k, v in wire.items()))
        )
    for c in rec.get("checks") or []:
        mark = {True: "ok", False: "NOT OK", None: "n/a"}[c["ok"]]
        rows.append((f"check: {c['check']}", f"{mark}  ({c['seen']})"[:300]))
    rows.append(
        ("verdict", rec.get("verdict") + (f" ({rec['error']})" if rec.get("error") else ""))
    )
    w = max(len(k) for k, _ in rows)
    return "\n".join(f"  {k:<{w}}  {v}" for k, v in rows)


def overall_table(recs: list[dict[str, Any]]) -> str:
    hdr = (
        "case",
        "rc",
        "outcome",
        "safe_mode",
        "conf",
        "chosen_by",
        "AP mode",
        "armed",
        "alt_m",
        "landed+disarmed",
        "tilt",
        "verdict",
    )
    lines = [hdr]
    for r in recs:
        res = r.get("result") or {}
        ap = r.get("autopilot_final") or {}
        lines.append(
            (
                r["case"],
                str((r.get("hmmpc") or {}).get("returncode")),
                str(res.get("outcome")),
                str(res.get("safe_mode")),
                str(res.get("confirmed")),
                str(res.get("mode_chosen_by")),
                str(ap.get("mode")),
                str(ap.get("armed")),
                str(ap.get("alt_m")),
                str(r.get("landed_disarmed")),
                str((r.get("log") or {}).get("max_tilt_deg")),
                r.get("verdict", ""),
            )
        )
    widths = [max(len(x[i]) for x in lines) for i in range(len(hdr))]
    out = [" | ".join(x[i].ljust(widths[i]) for i in range(len(hdr))) for x in lines]
    out.insert(1, "-+-".join("-" * w for w in widths))
    return "\n".join(out)


# ------------------------------------------------------------------------------------------
# main
# ------------------------------------------------------------------------------------------


def _repo_default() -> Path:
    try:
        import hmmpc_offboard

        return Path(hmmpc_offboard.__file__).resolve().parents[1]
    except ImportError:
        return Path(__file__).resolve().parents[1]


def _on_sigterm(_sig: int, _frame: Any) -> None:
    raise SystemExit(143)  # through the finally blocks: everything started here is stopped


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--relay-child"]:
        return relay_child(argv[1])
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--px4",
        type=Path,
        default=os.environ.get("HMMPC_PX4_BUILD"),
        help="PX4 build dir (build/px4_sitl_default)",
    )
    ap.add_argument(
        "--arducopter", type=Path, help="ArduCopter SITL binary (build/sitl/bin/arducopter)"
    )
    ap.add_argument("--ap-defaults", type=Path, help="Tools/autotest/default_params/copter.parm")
    ap.add_argument(
        "--ap-run-dir",
        type=Path,
        help="ArduCopter's working dir, emptied per case (default: OUT/<case>/ap-run)",
    )
    ap.add_argument("--out", type=Path, help="output dir (required to fly)")
    ap.add_argument(
        "--cases",
        default=",".join(DEFAULT_CASES),
        help="comma-separated, NAME:N for N runs, 'all'; known: "
        + ", ".join(list(CASES) + list(GROUPS)),
    )
    ap.add_argument("--fault-at", type=float, default=10.0, help="mission seconds of the fault")
    ap.add_argument("--mission", type=Path, help="default: configs/missions/hover.toml of --repo")
    ap.add_argument(
        "--repo",
        type=Path,
        default=_repo_default(),
        help="the hmmpc repository whose configs are flown (default: the one the "
        "imported hmmpc_offboard lives in)",
    )
    ap.add_argument("--list", action="store_true")
    a = ap.parse_args(argv)
    if a.list:
        for c in CASES.values():
            say(f"{c.name:26s} {c.autopilot:4s} {c.what}  [expect: {c.expect}]")
        return 0
    if a.out is None:
        ap.error("--out is required")
    signal.signal(signal.SIGTERM, _on_sigterm)
    todo = parse_cases(a.cases)
    s = Setup(
        repo=a.repo.resolve(),
        out=a.out.resolve(),
        px4=a.px4,
        ap_bin=a.arducopter,
        ap_defaults=a.ap_defaults,
        ap_run_dir=a.ap_run_dir,
        fault_at=a.fault_at,
        mission=(a.mission or a.repo / "configs/missions/hover.toml").resolve(),
    )
    s.out.mkdir(parents=True, exist_ok=True)
    head = {
        "argv": [sys.executable, str(Path(__file__).resolve()), *argv],
        "repo": str(s.repo),
        "mission": str(s.mission),
        "fault_at_mission_s": s.fault_at,
        "python": sys.executable,
    }
    with contextlib.suppress(Exception):
        head["repo_commit"] = subprocess.run(
            ["git", "-C", str(s.repo), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    recs: list[dict[str, Any]] = []
    try:
        for name, runs in todo:
            for i in range(1, runs + 1):
                case = CASES[name]
                say(f"== {name}" + (f" run {i}/{runs}" if runs > 1 else "") + f": {case.what}")
                rec = run_case(case, s, i, runs)
                recs.append(rec)
                say(case_table(rec))
                (s.out / "summary.json").write_text(
                    json.dumps({**head, "cases": recs}, indent=2, default=str)
                )
    finally:
        for stop in list(_LIVE):
            with contextlib.suppress(Exception):
                stop()
    say("")
    say(overall_table(recs))
    (s.out / "summary.json").write_text(json.dumps({**head, "cases": recs}, indent=2, default=str))
    say(f"\nsummary: {s.out / 'summary.json'}")
    return 0 if all(r.get("verdict") == "pass" for r in recs) else 1


if __name__ == "__main__":
    sys.exit(main())
