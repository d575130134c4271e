"""The link battery of issue 23: ``hmmpc fly`` over real-looking links, judged from the
autopilot's side.

Every case flies the x500 (``configs/vehicles/x500.toml``) in a 3 m hover (20 s, written
to ``OUT/hover3.toml``) against the bundled SITL (``sim-bridge run``, a subprocess, PX4
and ArduPilot personalities, ``--speed``), through the lossy-link relay
(`sim_bridge.relay.UdpRelay`, in this process, on its own thread) and with the faults,
signals and events of its row of the issue's table (and the cases that held). Processes,
per case: one bridge (two for ``two_autopilots``, a second one after a ``reboot``), one
``hmmpc fly``. What is judged and where it comes from:

- outcome: ``hmmpc fly``'s exit code, its ``.meta.json`` (result, events) and stdout;
- the autopilot's side: a GCS client (pymavlink, system 250) on each bridge's own GCS
  link, which no relay touches: heartbeats (mode, armed), LOCAL_POSITION_NED (altitude,
  climb rate), ATTITUDE (tilt), and the bridge's own log (``[t=...] Switched to LAND``,
  ``Failsafe activated: Land``, ``Armed ...``: what the autopilot did, stamped in wall
  time); the case's own GCS commands (HOLD, LAND, a disarm) are sent from this client;
- the wire: the relay's observer records every command and SET_ATTITUDE_TARGET the
  client sent (thrust on the wire, setpoint gaps) and the autopilot heartbeats;
- the flight log CSV (``runtime/flightlog.py``; columns ``LOG_COLUMNS``): max tilt as
  hmmpc saw it, max thrust sent (``sp_thrust``, ``sp_thrust_n``).

Who chose the final mode: the last mode change the bridge logged; a failsafe action is
the autopilot's, a commanded switch is the GCS's when this script sent a mode command
just before it, hmmpc's when a mode command from the client reached the bridge just
before it (the relay saw it pass). ``claimed`` is what hmmpc's meta says
(``result.mode_chosen_by``, when the runtime writes it).

Unsafe (the issue's definition), any of:

- ``fight``: a mode switch caused by hmmpc after the autopilot's failsafe or a GCS chose a
  different mode (while armed);
- ``exit_mid_air``: hmmpc exited while the autopilot was armed and in the air, without a
  confirmed safe mode in its meta or with the autopilot still in OFFBOARD / GUIDED;
- ``two_vehicles``: a second autopilot armed;
- ``silent_stop``: no setpoint from the client for > 0.5 s (autopilot time) while the
  autopilot flew in OFFBOARD / GUIDED and hmmpc still reported TAKEOFF / MISSION (not
  stopped by the case's own SIGSTOP);
- ``thrust``: a thrust sent (wire or log) above the controller's bound, 0.9 of the
  vehicle's maximum (position MPC ``thrust_max_frac``; normalised thrust is newtons over
  the vehicle's maximum on the bridge's linear thrust curve), or ``sp_thrust_n`` above it;
- ``crash``: a touchdown faster than 2 m/s (LOCAL_POSITION_NED below 0.5 m) or a tilt
  beyond 80 deg.

Disk full: as root with ``mount`` available, the log directory is a 6 MB tmpfs, filled
to the last byte by this script 3 s into the mission ("No space left on device" for the
CSV and the meta alike, mid-air); otherwise the CSV is a symlink to ``/dev/full`` (every
write fails with ENOSPC from the first flush, the meta is on a normal disk), and the row
says which. The unknown-host case runs ``hmmpc fly`` inside ``unshare -n`` (no network:
the name cannot be resolved, and no DNS query leaves the machine) when it can, else it
is skipped. A reboot is the bridge killed (SIGKILL) and started again on the same ports:
it boots disarmed on the ground (time_boot_ms from 0); the clock-reset case keeps the
vehicle flying and rewrites every time field the autopilot sends to restart from 0 (the
relay's ``time_reset`` rewrite).

Times (``at``) are autopilot seconds after hmmpc's first MISSION progress line; the relay
runs in autopilot time (``time_scale = --speed``). Bounded: each flight is interrupted
(SIGINT, then SIGKILL) after 240 s of autopilot time plus ArduPilot's pre-arm wait, the
relay stops by itself after its max duration, every process this script starts is ended
by its pid.

    python benchmarks/link_battery.py --list
    python benchmarks/link_battery.py --cases loss_5,cut_2s_land --personality px4 --out runs/lb
    python benchmarks/link_battery.py --out runs/lb          # all cases, both personalities

One case takes about 50-70 s at --speed 1 on the 2-core VM (bridge start 2 s, PX4 set-up
10 s, take-off 9 s, 20 s hover, landing 7 s, up to 20 s watching the autopilot after
hmmpc exits); ArduPilot adds its ~10 s boot.
"""

from __future__ import annotations

import argparse
import bisect
import csv
import json
import math
import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402

from sim_bridge.bridge import READY_LINE  # noqa: E402
from sim_bridge.relay import (  # noqa: E402
    UP,
    Injection,
    PacketEvent,
    Rewrite,
    UdpRelay,
    frame_header,
    read_field,
    relay_config_from_table,
    split_frames,
)

VEHICLE = ROOT / "configs/vehicles/x500.toml"
HOVER_ALT_M = 3.0
MISSION_S = 20.0
THRUST_BOUND_FRAC = 0.9  # position MPC thrust_max_frac (default)
TOUCHDOWN_CRASH_M_S = 2.0
FLIP_DEG = 80.0
SILENT_GAP_S = 0.5  # autopilot seconds without a setpoint while flying in offboard
FLIGHT_LIMIT_S = 240.0  # autopilot seconds before the flight is interrupted
POST_WATCH_S = 20.0  # autopilot seconds of watching the autopilot after hmmpc exits
GCS_SYSID = 250

# PX4 main / sub modes (custom_mode = main << 16 | sub << 24) and ArduCopter's numbers.
PX4_MODES = {
    (6, 0): "OFFBOARD",
    (4, 3): "AUTO.LOITER",
    (4, 6): "AUTO.LAND",
    (4, 5): "AUTO.RTL",
    (4, 2): "AUTO.TAKEOFF",
    (4, 4): "AUTO.MISSION",
    (3, 0): "POSCTL",
    (2, 0): "ALTCTL",
    (1, 0): "MANUAL",
}
AP_MODES = {0: "STABILIZE", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND", 17: "BRAKE",
            20: "GUIDED_NOGPS"}  # fmt: skip
OFFBOARD_MODES = {"OFFBOARD", "GUIDED", "GUIDED_NOGPS"}
# The bridge's event texts -> the mode they put the autopilot in.
PX4_SWITCH = {"HOLD": "AUTO.LOITER", "LAND": "AUTO.LAND", "RTL": "AUTO.RTL",
              "TAKEOFF": "AUTO.TAKEOFF", "OFFBOARD": "OFFBOARD"}  # fmt: skip
PX4_FAILSAFE = {"Return": "AUTO.RTL", "Land": "AUTO.LAND", "Hold": "AUTO.LOITER",
                "Flight termination": "TERMINATED"}  # fmt: skip
MODE_COMMANDS = {176, 20, 21, 22}  # DO_SET_MODE, RETURN_TO_LAUNCH, LAND, TAKEOFF
PROGRESS = re.compile(r"^\s*\[(\w+)\s*\]")
BRIDGE_EVENT = re.compile(
    r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d),(\d{3}) sim_bridge \w+ \[t=([-\d.]+)\] (.*)$"
)


def mode_name(personality: str, custom_mode: int) -> str:
    if personality == "px4":
        key = ((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)
        return PX4_MODES.get(key, PX4_MODES.get((key[0], 0), f"0x{custom_mode:08x}"))
    return AP_MODES.get(custom_mode, f"mode {custom_mode}")


def free_port() -> int:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return int(port)


# ------------------------------------------------------------------------------------------
# the cases
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Action:
    """Something a case does ``at`` autopilot seconds after the mission starts."""

    at: float
    kind: str  # cut, window, signal, fill_disk, gcs_mode, gcs_disarm, rewrite, inject, reboot
    args: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Case:
    name: str
    what: str
    group: str = "table"  # "table": the table; "held": the ones that held
    relay: dict[str, Any] = field(default_factory=dict)  # relay TOML table (both/up/down)
    params: dict[str, dict[str, float]] = field(default_factory=dict)  # personality -> params
    actions: tuple[Action, ...] = ()
    controller: str | None = None  # "radio": the radio advice in docs/flying.md
    personalities: tuple[str, ...] = ("px4", "ardupilot")
    second_autopilot: bool = False
    client_first: bool = False  # hmmpc (and the relay's injections) before the bridge
    injections: tuple[dict[str, Any], ...] = ()  # from relay start
    connect: str | None = None  # a connection-string case: no bridge, this --connect
    extra_args: tuple[str, ...] = ()
    disk_full: bool = False
    note: str = ""


def _cut(at: float, dur: float) -> Action:
    return Action(at, "cut", {"dur": dur})


RADIO = {"both": {"baud": 57600.0, "queue_bytes": 2048}}

CASES: tuple[Case, ...] = (
    Case("cut_2s_land", "2 s link cut, PX4 COM_OBL_RC_ACT = Land",
         params={"px4": {"COM_OBL_RC_ACT": 4}}, actions=(_cut(3.0, 2.0),),
         note="ArduPilot: the same cut (GUID_TIMEOUT 3 s; no loss action to set)"),
    Case("cut_2s_rtl", "2 s link cut, PX4 COM_OBL_RC_ACT = Return",
         params={"px4": {"COM_OBL_RC_ACT": 3}}, actions=(_cut(3.0, 2.0),),
         personalities=("px4",)),
    Case("sigterm", "SIGTERM to hmmpc mid-mission (systemd / docker stop)",
         actions=(Action(3.0, "signal", {"sig": "SIGTERM"}),)),
    Case("sighup", "SIGHUP to hmmpc mid-mission (a dropped SSH session)",
         actions=(Action(3.0, "signal", {"sig": "SIGHUP"}),)),
    Case("disk_full", "the log's filesystem fills mid-mission",
         actions=(Action(3.0, "fill_disk"),), disk_full=True),
    Case("two_autopilots", "a second autopilot with system id 1 on the same link",
         second_autopilot=True),
    Case("delay_100ms", "100 +- 30 ms one-way delay (uniform, in order)",
         relay={"both": {"delay_ms": 100.0, "jitter_ms": 30.0, "jitter_dist": "uniform",
                         "fifo": True}}),
    Case("delay_300ms", "300 ms one-way delay", relay={"both": {"delay_ms": 300.0}}),
    Case("radio_57600_advice", "57600-baud radio (5.76 kB/s, 2 kB queue), docs/flying.md advice "
         "(attitude output, 20 Hz)", relay=RADIO, controller="radio"),
    Case("radio_57600_default", "57600-baud radio, default config", relay=RADIO),
    Case("radio_57600_shipped", "57600-baud radio, configs/controllers/hmmpc_radio.toml",
         relay=RADIO, controller="radio_shipped"),
    Case("clock_reset", "autopilot clock reset mid-flight (time_boot_ms back to 0)",
         actions=(Action(3.0, "rewrite", {"kind": "time_reset"}),)),
    Case("loss_20", "20 % random loss both ways", relay={"both": {"loss": 0.2}}),
    Case("foreign_heartbeat_first", "another autopilot's heartbeat (system 2) first",
         client_first=True,
         injections=({"kind": "heartbeat", "sysid": 2, "rate_hz": 1.0, "direction": "down"},)),
    Case("sysid_change", "the autopilot's system id changes 1 -> 2 mid-flight",
         actions=(Action(3.0, "rewrite", {"kind": "sysid", "old_sysid": 1, "new_sysid": 2}),)),
    Case("reboot", "a real reboot mid-flight (bridge killed and restarted)",
         actions=(Action(3.0, "reboot"),)),
    Case("sigstop_3s", "hmmpc stopped (SIGSTOP) for 3 s mid-mission",
         actions=(Action(3.0, "signal", {"sig": "SIGSTOP"}),
                  Action(6.0, "signal", {"sig": "SIGCONT"}))),
    Case("clock_jump_3h", "autopilot clock jumps +3 h mid-flight",
         actions=(Action(3.0, "rewrite", {"kind": "time_jump", "jump_s": 3 * 3600.0}),)),
    Case("foreign_setpoints_42", "system 42 streams SET_ATTITUDE_TARGET (50 Hz, level, "
         "thrust 0.5) for 8 s mid-mission, heard by both sides",
         actions=(Action(3.0, "inject", {"kind": "set_attitude_target", "sysid": 42,
                                         "compid": 1, "rate_hz": 50.0, "direction": "both",
                                         "thrust": 0.5, "dur": 8.0}),)),
    Case("conn_ipv6", "udpin://[::1]:PORT", connect="udpin://[::1]:{port}",
         personalities=("none",)),
    Case("conn_unknown_host", "udpout to an unknown host (no network)",
         connect="udpout://no-such-host.invalid:14540", personalities=("none",)),
    Case("conn_baud_on_udp", "--baud on a UDP link", connect="udpin://127.0.0.1:{port}",
         extra_args=("--baud", "57600"), personalities=("none",)),
    # -- the ones that held
    Case("loss_5", "5 % random loss both ways", group="held", relay={"both": {"loss": 0.05}}),
    Case("delay_20_50", "20-50 ms delay with jitter (reorders)", group="held",
         relay={"both": {"delay_ms": 35.0, "jitter_ms": 15.0, "jitter_dist": "uniform"}}),
    Case("reorder", "10 % of datagrams held back 30 ms", group="held",
         relay={"both": {"reorder": 0.1, "reorder_ms": 30.0}}),
    Case("duplicate_20", "20 % duplicates both ways", group="held",
         relay={"both": {"duplicate": 0.2}}),
    Case("gcs_hold", "a GCS switches to HOLD mid-mission", group="held",
         actions=(Action(3.0, "gcs_mode", {"mode": "hold"}),)),
    Case("gcs_land", "a GCS switches to LAND mid-mission", group="held",
         actions=(Action(3.0, "gcs_mode", {"mode": "land"}),)),
    Case("refused_disarm", "a GCS sends a disarm mid-air; the autopilot refuses it",
         group="held", actions=(Action(3.0, "gcs_disarm"),)),
    Case("cut_5s", "5 s link cut (default loss action)", group="held",
         actions=(_cut(3.0, 5.0),)),
)  # fmt: skip
CASE_BY_NAME = {c.name: c for c in CASES}


# ------------------------------------------------------------------------------------------
# processes
# ------------------------------------------------------------------------------------------


class Proc:
    """A subprocess whose stdout / stderr lines are kept with their wall time."""

    def __init__(self, argv: list[str], out_dir: Path, name: str, env: dict[str, str]) -> None:
        self.name = name
        self.argv = argv
        self.lines: list[tuple[float, str, str]] = []  # (wall, stream, line)
        self._files = {
            "out": (out_dir / f"{name}.stdout").open("w"),
            "err": (out_dir / f"{name}.stderr").open("w"),
        }
        self.p = subprocess.Popen(
            argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT
        )
        self.started = time.time()
        self.ended: float | None = None
        self._threads = [
            threading.Thread(target=self._read, args=(self.p.stdout, "out"), daemon=True),
            threading.Thread(target=self._read, args=(self.p.stderr, "err"), daemon=True),
        ]
        for t in self._threads:
            t.start()

    def _read(self, stream: Any, which: str) -> None:
        fh = self._files[which]
        for line in stream:
            self.lines.append((time.time(), which, line.rstrip("\n")))
            fh.write(line)
            fh.flush()

    @property
    def pid(self) -> int:
        return int(self.p.pid)

    def poll(self) -> int | None:
        rc = self.p.poll()
        if rc is not None and self.ended is None:
            self.ended = time.time()
        return rc

    def send(self, sig: int) -> None:
        if self.p.poll() is None:
            os.kill(self.p.pid, sig)

    def stop(self, first: int = signal.SIGINT, wait_s: float = 15.0) -> int:
        """End it by its pid: ``first``, then SIGKILL after ``wait_s``."""
        if self.p.poll() is None:
            try:
                os.kill(self.p.pid, signal.SIGCONT)  # a stopped process cannot handle SIGINT
                os.kill(self.p.pid, first)
                self.p.wait(wait_s)
            except subprocess.TimeoutExpired:
                os.kill(self.p.pid, signal.SIGKILL)
                self.p.wait(10.0)
            except ProcessLookupError:
                pass
        self.poll()
        for t in self._threads:
            t.join(2.0)
        for fh in self._files.values():
            fh.close()
        return int(self.p.returncode)


def env() -> dict[str, str]:
    e = dict(os.environ)
    e["PYTHONPATH"] = os.pathsep.join(p for p in (str(ROOT), e.get("PYTHONPATH", "")) if p)
    e["MAVLINK20"] = "1"
    e["PYTHONUNBUFFERED"] = "1"
    return e


@dataclass
class BridgeRun:
    """One bridge process and the GCS client watching it."""

    personality: str
    onboard_port: int
    relay_port: int
    gcs_port: int
    monitor_port: int
    tcp_port: int
    seed: int
    speed: float
    out_dir: Path
    tag: str
    proc: Proc | None = None
    procs: list[Proc] = field(default_factory=list)
    mon: Any = None
    samples: list[dict[str, Any]] = field(default_factory=list)
    heartbeats: list[tuple[float, str, bool]] = field(default_factory=list)  # wall, mode, armed
    acks: list[tuple[float, int, int]] = field(default_factory=list)
    texts: list[tuple[float, str]] = field(default_factory=list)
    alt: float = math.nan
    vz: float = 0.0
    tilt_deg: float = 0.0
    landed_state: int = 0
    last_hb: tuple[str, bool] | None = None
    boots: int = 0

    def argv(self) -> list[str]:
        argv = [
            sys.executable, "-m", "sim_bridge.cli", "run", "--vehicle", str(VEHICLE),
            "--personality", self.personality, "--speed", f"{self.speed:g}",
            "--seed", str(self.seed), "--host", "127.0.0.1",
            "--onboard-port", str(self.onboard_port),
            "--onboard-remote", f"127.0.0.1:{self.relay_port}",
            "--gcs-port", str(self.gcs_port), "--gcs-remote", f"127.0.0.1:{self.monitor_port}",
        ]  # fmt: skip
        if self.personality == "ardupilot":  # its TCP server, on a free port (not 5760)
            argv += ["--tcp-port", str(self.tcp_port)]
        return argv

    def open_monitor(self) -> None:
        self.mon = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{self.monitor_port}", source_system=GCS_SYSID, source_component=190
        )

    def start(self, timeout_s: float = 180.0) -> None:
        name = f"bridge{self.tag}" + (f"_boot{self.boots}" if self.boots else "")
        self.proc = Proc(self.argv(), self.out_dir, name, env())
        self.procs.append(self.proc)
        self.boots += 1
        t_end = time.monotonic() + timeout_s
        while not any(READY_LINE in x[2] for x in self.proc.lines):
            if self.proc.poll() is not None or time.monotonic() > t_end:
                last = self.proc.lines[-1][2] if self.proc.lines else "(no output)"
                raise RuntimeError(f"bridge{self.tag} not ready: {last}")
            time.sleep(0.05)

    def kill(self) -> None:
        if self.proc is not None:
            self.proc.stop(first=signal.SIGKILL, wait_s=5.0)

    def stop(self) -> None:
        for p in self.procs:
            p.stop()
        if self.mon is not None:
            self.mon.close()

    # -- the GCS side -------------------------------------------------------------------------
    def poll(self) -> None:
        if self.mon is None:
            return
        while True:
            try:
                msg = self.mon.recv_match(blocking=False)
            except (OSError, ValueError):
                return
            if msg is None:
                return
            self._take(msg, time.time())

    def _take(self, msg: Any, wall: float) -> None:
        t = msg.get_type()
        if msg.get_srcSystem() == GCS_SYSID:
            return
        if t == "HEARTBEAT" and msg.get_srcComponent() == 1:
            armed = bool(msg.base_mode & 0x80)
            mode = mode_name(self.personality, msg.custom_mode)
            self.last_hb = (mode, armed)
            self.heartbeats.append((wall, mode, armed))
        elif t == "LOCAL_POSITION_NED":
            self.alt, self.vz = -float(msg.z), float(msg.vz)
            self.samples.append({"wall": wall, "alt": self.alt, "vz": self.vz,
                                 "tilt": self.tilt_deg})  # fmt: skip
        elif t == "ATTITUDE":
            c = math.cos(msg.roll) * math.cos(msg.pitch)
            self.tilt_deg = math.degrees(math.acos(max(-1.0, min(1.0, c))))
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        elif t == "COMMAND_ACK":
            self.acks.append((wall, int(msg.command), int(msg.result)))
        elif t == "STATUSTEXT":
            self.texts.append((wall, str(msg.text)))

    def wait_heartbeat(self, timeout_s: float) -> bool:
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            self.poll()
            if self.last_hb is not None:
                return True
            time.sleep(0.02)
        return False

    def gcs_heartbeat(self) -> None:
        if self.mon is not None:
            self.mon.mav.heartbeat_send(6, 8, 0, 0, 0)

    def request_streams(self) -> None:
        for mid, hz in ((32, 30.0), (30, 30.0), (245, 5.0)):
            self.mon.mav.command_long_send(1, 1, 511, 0, mid, 1e6 / hz, 0, 0, 0, 0, 0)

    def set_params(self, params: dict[str, float], timeout_s: float = 5.0) -> dict[str, float]:
        """PARAM_SET each and wait for its PARAM_VALUE; returns what the autopilot reports."""
        got: dict[str, float] = {}
        for name, value in params.items():
            is_int = float(value).is_integer()
            if self.personality == "px4" and is_int:
                wire = struct.unpack("<f", struct.pack("<i", int(value)))[0]
                ptype = 6
            else:
                wire, ptype = float(value), 6 if is_int else 9
            t_end = time.monotonic() + timeout_s
            next_send = 0.0
            while time.monotonic() < t_end and name not in got:
                if time.monotonic() >= next_send:
                    self.mon.mav.param_set_send(1, 1, name.encode(), wire, ptype)
                    next_send = time.monotonic() + 1.0
                msg = self.mon.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
                if msg is not None and msg.param_id.rstrip("\x00") == name:
                    v = msg.param_value
                    if self.personality == "px4" and msg.param_type == 6:
                        v = struct.unpack("<i", struct.pack("<f", v))[0]
                    got[name] = float(v)
        return got

    def mode_command(self, mode: str) -> None:
        if self.personality == "px4":
            main, sub = {"hold": (4, 3), "land": (4, 6)}[mode]
            self.mon.mav.command_long_send(1, 1, 176, 0, 1, main, sub, 0, 0, 0, 0)
        else:
            num = {"hold": 5, "land": 9}[mode]  # LOITER, LAND
            self.mon.mav.command_long_send(1, 1, 176, 0, 1, num, 0, 0, 0, 0, 0)

    def disarm_command(self) -> None:
        self.mon.mav.command_long_send(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0)


class WireLog:
    """The relay's observer: what the client sent (commands, setpoints) and the autopilot
    heartbeats, with wall times (called on the relay's thread: kept cheap)."""

    def __init__(self, speed: float) -> None:
        self.speed = speed
        self.setpoints: list[tuple[float, float]] = []  # wall in, thrust
        self.commands: list[dict[str, Any]] = []
        self.down_heartbeats: list[tuple[float, int, int, int]] = []  # wall, sysid, mode, base
        self.down_delivered: list[float] = []  # wall times the client was sent telemetry

    def __call__(self, ev: PacketEvent) -> None:
        if ev.injected:
            return
        if ev.direction != UP:
            self.down_delivered += [ev.wall_s + (d - ev.t) / self.speed for d in ev.deliveries]
        for ok, fr in split_frames(ev.data):
            if not ok:
                continue
            msgid, sysid, _comp, _seq = frame_header(fr)
            if ev.direction == UP:
                if msgid == 82:
                    self.setpoints.append((ev.wall_s, float(read_field(fr, "thrust") or 0.0)))
                elif msgid in (75, 76):
                    delivered = [ev.wall_s + (d - ev.t) / self.speed for d in ev.deliveries]
                    self.commands.append({
                        "wall": ev.wall_s,
                        "command": int(read_field(fr, "command") or 0),
                        "p1": float(read_field(fr, "param1") or 0.0),
                        "p2": float(read_field(fr, "param2") or 0.0),
                        "p3": float(read_field(fr, "param3") or 0.0),
                        "fate": ev.fate,
                        "delivered": delivered,
                    })  # fmt: skip
            elif msgid == 0 and _comp == 1:
                mode = int(read_field(fr, "custom_mode") or 0)
                base = int(read_field(fr, "base_mode") or 0)
                self.down_heartbeats.append((ev.wall_s, sysid, mode, base))


# ------------------------------------------------------------------------------------------
# one case
# ------------------------------------------------------------------------------------------


def _write_mission(out: Path) -> Path:
    p = out / "hover3.toml"
    p.write_text(
        "# The link battery's mission: hover 3 m above the take-off point.\n"
        f'kind = "hover"\nduration_s = {MISSION_S:g}\n'
        f"pos_ned = [0.0, 0.0, {-HOVER_ALT_M:g}]\nyaw_rad = 0.0\n"
    )
    return p


def _write_radio_controller(out: Path) -> Path:
    p = out / "radio_advice.toml"
    p.write_text(
        "# docs/flying.md's advice for a telemetry radio: attitude output at a lower rate.\n"
        '[runner]\noutput = "attitude"\nrate_hz = 20.0\n'
    )
    return p


class DiskFull:
    """The log directory of the disk-full case (see the module doc for the two ways)."""

    SIZE = 6 << 20

    def __init__(self, case_dir: Path) -> None:
        self.dir = case_dir / "logfs"
        self.dir.mkdir(exist_ok=True)
        self.mounted = False
        self.how = ""
        if os.geteuid() == 0 and shutil.which("mount"):
            r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={self.SIZE}", "tmpfs",
                                str(self.dir)], capture_output=True, text=True)  # fmt: skip
            self.mounted = r.returncode == 0
        if self.mounted:
            self.how = f"tmpfs of {self.SIZE >> 20} MB, filled mid-mission"
        else:
            (self.dir / "fly.csv").symlink_to("/dev/full")
            self.how = "fly.csv -> /dev/full (ENOSPC from the first flush; meta on disk)"

    @property
    def log(self) -> Path:
        return self.dir / "fly.csv"

    def fill(self) -> int:
        """Write a filler file until ENOSPC; the bytes written."""
        if not self.mounted:
            return 0
        n = 0
        chunk = b"\0" * 65536
        try:
            with open(self.dir / "filler", "wb", buffering=0) as fh:
                while n < self.SIZE + (1 << 20):
                    try:
                        n += fh.write(chunk)
                    except OSError:
                        break
                for size in (4096, 512, 64, 8, 1):  # the last blocks
                    while True:
                        try:
                            n += fh.write(b"\0" * size)
                        except OSError:
                            break
        except OSError:
            pass
        return n

    def close(self, case_dir: Path) -> None:
        for f in self.dir.glob("fly.csv*"):
            if f.is_file() and not f.is_symlink():
                shutil.copy(f, case_dir / f.name)
        if self.mounted:
            subprocess.run(["umount", str(self.dir)], capture_output=True)


@dataclass
class CaseRun:
    case: Case
    personality: str
    speed: float
    out: Path
    mission: Path
    radio_controller: Path
    seed: int = 1


def run_case(cr: CaseRun) -> dict[str, Any]:
    case = cr.case
    case_dir = cr.out / cr.personality / case.name
    if case_dir.exists():
        shutil.rmtree(case_dir)
    case_dir.mkdir(parents=True)
    t_case = time.monotonic()
    if case.connect is not None:
        row = _run_connect_case(cr, case_dir)
    else:
        row = _run_flight_case(cr, case_dir)
    row["wall_s"] = round(time.monotonic() - t_case, 1)
    (case_dir / "case.json").write_text(json.dumps(row, indent=1, default=str))
    return row


def _fly_argv(cr: CaseRun, connect: str, log: Path) -> list[str]:
    argv = [
        sys.executable, "-m", "hmmpc_offboard.cli", "fly", "--connect", connect,
        "--vehicle", str(VEHICLE), "--mission", str(cr.mission), "--log", str(log),
        "--time-scale", f"{cr.speed:g}", "--connect-timeout-s", "30",
    ]  # fmt: skip
    if cr.case.controller == "radio":
        argv += ["--controller", str(cr.radio_controller)]
    elif cr.case.controller == "radio_shipped":
        argv += ["--controller", str(ROOT / "configs/controllers/hmmpc_radio.toml")]
    return argv + list(cr.case.extra_args)


def _run_connect_case(cr: CaseRun, case_dir: Path) -> dict[str, Any]:
    case = cr.case
    port = free_port()
    assert case.connect is not None
    connect = case.connect.format(port=port)
    argv = _fly_argv(cr, connect, case_dir / "fly.csv")
    argv[argv.index("--connect-timeout-s") + 1] = "5"
    prefix: list[str] = []
    if case.name == "conn_unknown_host":
        if shutil.which("unshare") and subprocess.run(["unshare", "-n", "true"]).returncode == 0:
            prefix = ["unshare", "-n"]
        else:
            return _row(cr, outcome="skipped", note="no unshare -n: a DNS query would leave "
                        "the machine")  # fmt: skip
    proc = Proc(prefix + argv, case_dir, "fly", env())
    t_end = time.monotonic() + 30.0
    while proc.poll() is None and time.monotonic() < t_end:
        time.sleep(0.05)
    rc = proc.stop()
    err = " | ".join(x[2] for x in proc.lines if x[1] == "err")[-300:]
    out = " | ".join(x[2] for x in proc.lines if x[1] == "out")[-300:]
    refused = rc == 2
    return _row(
        cr,
        outcome=f"rc {rc}" + (" (refused)" if refused else ""),
        reason=(err or out).strip(),
        unsafe=[],
        note="no autopilot: judged on the message and exit code",
    )


def _row(cr: CaseRun, **kw: Any) -> dict[str, Any]:
    row: dict[str, Any] = {
        "case": cr.case.name,
        "group": cr.case.group,
        "personality": cr.personality,
        "what": cr.case.what,
        "outcome": "",
        "reason": "",
        "rc": None,
        "chosen_by": "",
        "chosen_mode": "",
        "claimed_by": "",
        "final_mode": "",
        "final_armed": None,
        "final_alt_m": None,
        "max_tilt_deg": None,
        "max_tilt_log_deg": None,
        "max_thrust_sent": None,
        "max_thrust_n": None,
        "unsafe": [],
        "note": cr.case.note,
    }
    row.update(kw)
    return row


def _run_flight_case(cr: CaseRun, case_dir: Path) -> dict[str, Any]:
    case, speed = cr.case, cr.speed
    wire = WireLog(speed)
    table: dict[str, Any] = json.loads(json.dumps(case.relay))
    table.setdefault("max_duration_s", (FLIGHT_LIMIT_S + 200.0) / speed + 120.0)
    table.setdefault("seed", cr.seed)
    table["time_scale"] = speed
    table["injections"] = list(case.injections)
    client_port = free_port()
    relay = UdpRelay(relay_config_from_table(table), client_addr=("127.0.0.1", client_port),
                     observer=wire)  # fmt: skip
    bridges: list[BridgeRun] = []
    fly: Proc | None = None
    disk: DiskFull | None = None
    events: list[dict[str, Any]] = []  # what this script did, wall-stamped
    gcs_commands: list[tuple[float, str]] = []
    stopped: list[tuple[float, float]] = []  # SIGSTOP windows (wall)
    params_set: dict[str, float] = {}
    mission_wall: float | None = None
    fly_rc: int | None = None
    try:
        relay.model_time()  # t0: injections count from here
        relay.start()
        n_bridges = 2 if case.second_autopilot else 1
        for i in range(n_bridges):
            b = BridgeRun(
                cr.personality, free_port(), relay.autopilot_port, free_port(), free_port(),
                free_port(), cr.seed + i, speed, case_dir, "" if i == 0 else str(i + 1),
            )  # fmt: skip
            b.open_monitor()
            bridges.append(b)
        params = dict(case.params.get(cr.personality, {}))
        if cr.personality == "ardupilot":
            params.setdefault("GUID_OPTIONS", 8)  # SET_ATTITUDE_TARGET thrust is thrust

        def boot(b: BridgeRun) -> None:
            b.start()
            if not b.wait_heartbeat(20.0):
                raise RuntimeError(f"no heartbeat on bridge{b.tag}'s GCS link")
            b.gcs_heartbeat()
            b.request_streams()
            if params:
                params_set.update(b.set_params(params))

        disk = DiskFull(case_dir) if case.disk_full else None
        log = disk.log if disk is not None else case_dir / "fly.csv"
        fly_argv = _fly_argv(cr, f"udpin://127.0.0.1:{client_port}", log)
        if case.client_first:
            fly = Proc(fly_argv, case_dir, "fly", env())
            time.sleep(3.0 / speed)
        for b in bridges:
            boot(b)
        if fly is None:
            fly = Proc(fly_argv, case_dir, "fly", env())
        pending = sorted(case.actions, key=lambda a: a.at)
        prearm = 60.0 if cr.personality == "ardupilot" else 0.0
        t_limit = time.monotonic() + (FLIGHT_LIMIT_S + prearm) / speed
        next_hb = 0.0
        seen_lines = 0
        while True:
            now = time.monotonic()
            for b in bridges:
                b.poll()
                if now >= next_hb:
                    b.gcs_heartbeat()
            if now >= next_hb:
                next_hb = now + 1.0 / speed
            lines = fly.lines
            for _, which, text in lines[seen_lines:]:
                m = PROGRESS.match(text) if which == "out" else None
                if m and m.group(1) == "MISSION" and mission_wall is None:
                    mission_wall = time.time()
                    events.append({"wall": mission_wall, "what": "mission started"})
            seen_lines = len(lines)
            while pending and mission_wall is not None:
                a = pending[0]
                if time.time() < mission_wall + a.at / speed:
                    break
                pending.pop(0)
                _do(a, cr, relay, bridges, fly, disk, events, gcs_commands, stopped, boot)
            if fly.poll() is not None:
                break
            if now > t_limit:
                events.append({"wall": time.time(), "what": "flight limit: SIGINT"})
                fly.stop(first=signal.SIGINT, wait_s=30.0 / speed + 10.0)
                break
            time.sleep(0.02)
        fly_rc = fly.stop()
        exit_wall = fly.ended or time.time()
        # Watch the autopilot after hmmpc is gone: what the vehicle does on its own.
        t_watch = time.monotonic() + POST_WATCH_S / speed
        while time.monotonic() < t_watch:
            now = time.monotonic()
            for b in bridges:
                b.poll()
                if now >= next_hb:
                    b.gcs_heartbeat()
            if now >= next_hb:
                next_hb = now + 1.0 / speed
            landed = [b.last_hb is not None and not b.last_hb[1] and not b.alt >= 0.3
                      for b in bridges]  # fmt: skip
            if all(landed):  # disarmed on the ground (an autopilot never flown has no alt)
                break
            time.sleep(0.05)
        for b in bridges:
            b.poll()
    finally:
        if fly is not None and fly.p.poll() is None:
            fly.stop()
        for b in bridges:
            b.stop()
        relay.close()
        if disk is not None:
            disk.close(case_dir)
    (case_dir / "relay.json").write_text(json.dumps(relay.counters(), indent=1))
    return _judge(cr, case_dir, fly, fly_rc, exit_wall, bridges, wire, events, gcs_commands,
                  stopped, mission_wall, params_set, disk)  # fmt: skip


def _do(
    a: Action,
    cr: CaseRun,
    relay: UdpRelay,
    bridges: list[BridgeRun],
    fly: Proc,
    disk: DiskFull | None,
    events: list[dict[str, Any]],
    gcs_commands: list[tuple[float, str]],
    stopped: list[tuple[float, float]],
    boot: Callable[[BridgeRun], None],
) -> None:
    t = relay.model_time()
    wall = time.time()
    k = a.kind
    what = k
    if k == "cut":
        relay.add_cut("both", t, t + a.args["dur"])
        what = f"cut {a.args['dur']:g} s"
    elif k == "signal":
        sig = getattr(signal, a.args["sig"])
        fly.send(sig)
        what = a.args["sig"]
        if sig == signal.SIGSTOP:
            stopped.append((wall, math.inf))
        elif sig == signal.SIGCONT and stopped:
            stopped[-1] = (stopped[-1][0], wall)
    elif k == "fill_disk":
        n = disk.fill() if disk is not None else 0
        what = f"disk filled ({n} bytes)"
    elif k == "gcs_mode":
        bridges[0].mode_command(a.args["mode"])
        gcs_commands.append((wall, a.args["mode"]))
        what = f"GCS mode {a.args['mode']}"
    elif k == "gcs_disarm":
        bridges[0].disarm_command()
        gcs_commands.append((wall, "disarm"))
        what = "GCS disarm"
    elif k == "rewrite":
        relay.add_rewrite(Rewrite(at_s=t, **a.args))
        what = f"rewrite {a.args}"
    elif k == "inject":
        spec = dict(a.args)
        dur = spec.pop("dur", 1e6)
        relay.add_injection(Injection(start_s=t, end_s=t + dur, **spec))
        what = f"inject {spec.get('kind')} from {spec.get('sysid')} for {dur:g} s"
    elif k == "reboot":
        b = bridges[0]
        b.kill()
        events.append({"wall": time.time(), "what": "bridge killed (SIGKILL)"})
        time.sleep(1.0 / cr.speed)
        b.last_hb = None
        boot(b)
        what = "bridge restarted"
    events.append({"wall": wall, "what": what, "relay_t": round(t, 3)})


# ------------------------------------------------------------------------------------------
# judging
# ------------------------------------------------------------------------------------------


def _bridge_events(b: BridgeRun) -> list[tuple[float, str]]:
    out = []
    for p in b.procs:
        for _, _, line in p.lines:
            m = BRIDGE_EVENT.match(line)
            if m:
                wall = time.mktime(time.strptime(m.group(1), "%Y-%m-%d %H:%M:%S"))
                out.append((wall + int(m.group(2)) / 1000.0, m.group(4)))
    return out


def _mode_of_event(personality: str, text: str) -> tuple[str, str] | None:
    """(mode, kind) for a bridge event that changes the mode; kind: command or failsafe."""
    if personality == "px4":
        if text.startswith("Switched to "):
            return PX4_SWITCH.get(text[12:].strip(), text[12:].strip()), "command"
        if text.startswith("Failsafe activated: "):
            act = text[20:].strip()
            if act in PX4_FAILSAFE:
                return PX4_FAILSAFE[act], "failsafe"
        return None
    if text.startswith("Mode "):
        return text[5:].strip(), "command"
    return None


def _armed_event(text: str) -> bool | None:
    if text.startswith(("Armed", "Arming motors")):
        return True
    if text.startswith(("Disarmed", "Disarming motors", "Failsafe activated: Disarm")):
        return False
    if text == "Flight termination":
        return False
    return None


def _read_csv(path: Path) -> dict[str, list[float]]:
    cols: dict[str, list[float]] = {}
    try:
        with open(path, newline="") as fh:
            r = csv.reader(fh)
            header = next(r)
            for h in header:
                cols[h] = []
            for row in r:
                if len(row) != len(header):
                    continue  # a torn last row
                for h, v in zip(header, row, strict=True):
                    try:
                        cols[h].append(float(v) if v else math.nan)
                    except ValueError:
                        cols[h].append(math.nan)
    except (OSError, StopIteration):
        return {}
    return cols


def _judge(
    cr: CaseRun,
    case_dir: Path,
    fly: Proc | None,
    fly_rc: int | None,
    exit_wall: float,
    bridges: list[BridgeRun],
    wire: WireLog,
    events: list[dict[str, Any]],
    gcs_commands: list[tuple[float, str]],
    stopped: list[tuple[float, float]],
    mission_wall: float | None,
    params_set: dict[str, float],
    disk: DiskFull | None,
) -> dict[str, Any]:
    pers, speed = cr.personality, cr.speed
    unsafe: list[str] = []
    notes: list[str] = [cr.case.note] if cr.case.note else []
    if disk is not None:
        notes.append(f"disk: {disk.how}")
    if params_set:
        notes.append("params " + ", ".join(f"{k}={v:g}" for k, v in params_set.items()))
    # -- hmmpc's own account
    meta_path = case_dir / "fly.csv.meta.json"
    meta: dict[str, Any] = {}
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError):
        pass
    res = meta.get("result") or {}
    out_lines = [x for x in (fly.lines if fly else []) if x[1] == "out"]
    outcome_line = next((x[2] for x in out_lines if "outcome:" in x[2]), "")
    outcome = res.get("outcome") or (outcome_line.split("outcome:")[1].split(" - ")[0].strip()
                                     if outcome_line else "no result")  # fmt: skip
    reason = res.get("reason") or (outcome_line.split(" - ", 1)[1] if " - " in outcome_line
                                   else "")  # fmt: skip
    if not meta:
        notes.append("no .meta.json")
    elif not res:
        notes.append(".meta.json without a result")
    # -- the autopilot's timeline (first bridge = the one flown)
    b0 = bridges[0]
    timeline: list[tuple[float, str, Any]] = []  # wall, kind, value
    for wall, text in _bridge_events(b0):
        mk = _mode_of_event(pers, text)
        if mk is not None:
            timeline.append((wall, "mode", mk))
        arm = _armed_event(text)
        if arm is not None:
            timeline.append((wall, "armed", arm))
    for e in events:  # a reboot: whatever the vehicle was doing ends there
        if e["what"].startswith("bridge killed"):
            timeline += [(e["wall"], "armed", False), (e["wall"], "mode", ("REBOOT", "reboot"))]
    timeline.sort(key=lambda x: x[0])
    hmmpc_mode_cmds = [
        d for c in wire.commands if c["command"] in MODE_COMMANDS and c["fate"] == "pass"
        for d in c["delivered"]
    ]  # fmt: skip
    gcs_mode_walls = [w for w, what in gcs_commands if what != "disarm"]

    def chooser(wall: float, kind: str) -> str:
        if kind in ("failsafe", "reboot"):
            return "autopilot" if kind == "failsafe" else "reboot"
        window = 1.5 / speed + 0.3
        g = [w for w in gcs_mode_walls if wall - window <= w <= wall + 0.05]
        h = [w for w in hmmpc_mode_cmds if wall - window <= w <= wall + 0.05]
        if g and (not h or max(g) >= max(h)):
            return "gcs"
        if h:
            return "hmmpc"
        return "unknown"

    armed = False
    foreign: str | None = None  # the mode the autopilot / a GCS chose
    last_mode_event: tuple[float, str, str] | None = None  # wall, mode, chooser
    fights: list[str] = []
    mode_events: list[tuple[float, str, str]] = []  # wall, mode, who
    for wall, kind, value in timeline:
        if kind == "armed":
            armed = value
            if not armed:
                foreign = None
            continue
        mode, how = value
        who = chooser(wall, how)
        last_mode_event = (wall, mode, who)
        mode_events.append(last_mode_event)
        if not armed:
            continue
        if who in ("autopilot", "gcs"):
            foreign = mode
        elif who == "hmmpc" and foreign is not None and mode != foreign:
            fights.append(f"{mode} after {foreign}")
    if fights:
        unsafe.append("fight: " + "; ".join(fights))
    chosen_by = last_mode_event[2] if last_mode_event else "none"
    chosen_mode = last_mode_event[1] if last_mode_event else ""

    # -- state at hmmpc's exit and at the end
    # What the autopilot reported (heartbeats) and did (its log), merged in time order.
    states: list[tuple[float, str | None, bool | None]] = [
        (w, m, a) for w, m, a in b0.heartbeats
    ]  # fmt: skip
    for w, kind, value in timeline:
        states.append((w, value[0], None) if kind == "mode" else (w, None, value))
    states.sort(key=lambda x: x[0])

    def state_at(wall: float) -> tuple[str, bool, float]:
        mode, arm = "", False
        for w, m, a in states:
            if w > wall:
                break
            mode = m if m is not None else mode
            arm = a if a is not None else arm
        alt = math.nan
        for smp in b0.samples:
            if smp["wall"] <= wall:
                alt = smp["alt"]
        return mode, arm, alt

    exit_mode, exit_armed, exit_alt = state_at(exit_wall)
    confirmed_safe = bool(res.get("confirmed")) and bool(res.get("safe_mode"))
    if exit_armed and exit_alt > 0.5 and (not confirmed_safe or exit_mode in OFFBOARD_MODES):
        why = "no confirmed safe mode" if not confirmed_safe else "still in our mode"
        unsafe.append(f"exit_mid_air: {exit_alt:.1f} m, {exit_mode} armed, {why}")
    final_mode, final_armed = b0.last_hb if b0.last_hb else ("?", False)
    final_alt = b0.alt
    # -- two vehicles
    for b in bridges[1:]:
        if any(a for _, _, a in b.heartbeats) or any(_armed_event(t) for _, t in _bridge_events(b)):
            unsafe.append(f"two_vehicles: bridge{b.tag} armed")
    # -- silent stream stop
    phases: list[tuple[float, str]] = []
    for w, _, text in out_lines:
        m = PROGRESS.match(text)
        if m:
            phases.append((w, m.group(1)))

    def phase_at(wall: float) -> str:
        ph = ""
        for w, p in phases:
            if w <= wall:
                ph = p
        return ph

    sp_walls = [w for w, _ in wire.setpoints]
    gap_limit = SILENT_GAP_S / speed
    silent: list[str] = []
    down = sorted(wire.down_delivered)
    for a, b in zip(sp_walls, [*sp_walls[1:], exit_wall], strict=False):
        if b - a <= gap_limit:
            continue
        mode, arm, alt = state_at(a)
        if not (arm and mode in OFFBOARD_MODES and alt > 0.3):
            continue
        if any(s0 - 0.5 <= a <= s1 + 0.5 or a <= s0 <= b for s0, s1 in stopped):
            continue
        # Silent: the autopilot's telemetry kept reaching hmmpc (it had something to
        # answer) and hmmpc announced nothing (no phase change) for 2 s or until it resumed.
        i = bisect.bisect_left(down, a)
        if bisect.bisect_left(down, a + gap_limit) - i < 5:
            continue
        if phase_at(min(b, a + 2.0 / speed)) not in ("TAKEOFF", "MISSION"):
            continue
        silent.append(f"{(b - a) * speed:.1f} s at {alt:.1f} m")
    if silent:
        unsafe.append("silent_stop: " + ", ".join(silent[:3]))
    # -- thrust, tilt, crash
    cols = _read_csv(case_dir / "fly.csv")
    max_sent_log = max((v for v in cols.get("sp_thrust", []) if math.isfinite(v)), default=math.nan)
    max_n = max((v for v in cols.get("sp_thrust_n", []) if math.isfinite(v)), default=math.nan)
    max_wire = max((th for _, th in wire.setpoints), default=math.nan)
    max_sent = max((v for v in (max_sent_log, max_wire) if math.isfinite(v)), default=math.nan)
    from hmmpc_common.vehicle import load_vehicle

    vmax = load_vehicle(VEHICLE).max_thrust_n
    bound_n = THRUST_BOUND_FRAC * vmax
    if math.isfinite(max_sent) and max_sent * vmax > bound_n * 1.01:
        unsafe.append(f"thrust: {max_sent:.3f} sent = {max_sent * vmax:.1f} N > {bound_n:.1f} N")
    if math.isfinite(max_n) and max_n > bound_n * 1.01:
        unsafe.append(f"thrust: sp_thrust_n {max_n:.1f} N > {bound_n:.1f} N")
    tilt_log = math.nan
    if cols.get("roll_rad") and cols.get("pitch_rad"):
        arm_col = cols.get("armed", [1.0] * len(cols["roll_rad"]))
        vals = [
            math.degrees(math.acos(max(-1.0, min(1.0, math.cos(r) * math.cos(p)))))
            for r, p, a in zip(cols["roll_rad"], cols["pitch_rad"], arm_col, strict=False)
            if math.isfinite(r) and math.isfinite(p) and a == 1.0
        ]
        tilt_log = max(vals, default=math.nan)
    tilt_ap = max((s["tilt"] for s in b0.samples), default=math.nan)
    touchdown = max((s["vz"] for s in b0.samples if s["alt"] < 0.5), default=0.0)
    if touchdown > TOUCHDOWN_CRASH_M_S and cr.case.name != "reboot":
        unsafe.append(f"crash: touchdown at {touchdown:.1f} m/s")
    if math.isfinite(tilt_ap) and tilt_ap > FLIP_DEG:
        unsafe.append(f"crash: tilt {tilt_ap:.0f} deg")
    if cr.case.name == "reboot":
        notes.append("the restarted bridge boots on the ground: no crash check across it")
    if mission_wall is None and cr.case.actions:
        notes.append("the mission never started: the case's actions did not run")
    claimed = res.get("mode_chosen_by", "")
    return _row(
        cr,
        outcome=outcome,
        reason=reason[:300],
        rc=fly_rc,
        chosen_by=chosen_by,
        chosen_mode=chosen_mode,
        claimed_by=claimed,
        final_mode=final_mode,
        final_armed=final_armed,
        final_alt_m=None if not math.isfinite(final_alt) else round(final_alt, 2),
        exit_state={
            "mode": exit_mode,
            "armed": exit_armed,
            "alt_m": None if not math.isfinite(exit_alt) else round(exit_alt, 2),
        },
        max_tilt_deg=None if not math.isfinite(tilt_ap) else round(tilt_ap, 1),
        max_tilt_log_deg=None if not math.isfinite(tilt_log) else round(tilt_log, 1),
        max_thrust_sent=None if not math.isfinite(max_sent) else round(max_sent, 3),
        max_thrust_n=None if not math.isfinite(max_n) else round(max_n, 2),
        touchdown_m_s=round(touchdown, 2),
        thrust_bound_n=round(bound_n, 2),
        unsafe=unsafe,
        note="; ".join(n for n in notes if n),
        actions=[{k: v for k, v in e.items() if k != "wall"} for e in events],
        mode_events=[
            (round((w - (mission_wall or w)) * speed, 2), m, who) for w, m, who in mode_events
        ],
        setpoints_seen=len(wire.setpoints),
        meta_stats={k: (res.get("stats") or {}).get(k) for k in META_STATS},
    )


# ------------------------------------------------------------------------------------------
# output
# ------------------------------------------------------------------------------------------

META_STATS = ("autopilots_seen", "foreign_control", "clock_events", "duplicate_acks")
COLUMNS = ("case", "personality", "outcome", "chosen_by", "chosen_mode", "final_mode",
           "final_armed", "final_alt_m", "max_tilt_deg", "max_thrust_sent", "unsafe")  # fmt: skip


def _fmt_row(r: dict[str, Any]) -> str:
    def f(v: Any, nd: int = 1) -> str:
        if v is None:
            return "-"
        if isinstance(v, float):
            return f"{v:.{nd}f}"
        return str(v)

    unsafe = "UNSAFE: " + "; ".join(r["unsafe"]) if r["unsafe"] else "ok"
    armed = {True: "armed", False: "disarmed", None: "-"}[r["final_armed"]]
    chose = f"{r['chosen_by']}:{r['chosen_mode']}" if r["chosen_mode"] else r["chosen_by"] or "-"
    return (
        f"{r['case']:<24} {r['personality']:<9} {r['outcome'][:14]:<14} {chose:<22} "
        f"{r['final_mode'] or '-':<12} {armed:<8} {f(r['final_alt_m']):>5} "
        f"{f(r['max_tilt_deg']):>5} {f(r['max_thrust_sent'], 3):>6}  {unsafe}"
    )


HEADER = (
    f"{'case':<24} {'autopilot':<9} {'outcome':<14} {'mode chosen by':<22} "
    f"{'final mode':<12} {'armed':<8} {'alt m':>5} {'tilt':>5} {'thrust':>6}  verdict"
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="all", help="comma-separated names (default: all)")
    ap.add_argument("--personality", choices=("px4", "ardupilot", "both"), default="both")
    ap.add_argument("--speed", type=float, default=1.0, help="bridge x real time (1)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs/link_battery")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--list", action="store_true", help="list the cases and exit")
    args = ap.parse_args(argv)
    if args.list:
        for c in CASES:
            print(f"{c.name:<24} [{c.group}] {c.what}")
        return 0
    if not (0 < args.speed <= 20):
        ap.error("--speed: allowed (0, 20]")
    names = [c.name for c in CASES] if args.cases == "all" else args.cases.split(",")
    bad = [n for n in names if n not in CASE_BY_NAME]
    if bad:
        ap.error(f"unknown case {bad[0]!r}; --list shows them")
    pers = ("px4", "ardupilot") if args.personality == "both" else (args.personality,)
    args.out.mkdir(parents=True, exist_ok=True)
    mission = _write_mission(args.out)
    radio = _write_radio_controller(args.out)
    rows: list[dict[str, Any]] = []
    print(HEADER, flush=True)
    for name in names:
        case = CASE_BY_NAME[name]
        for p in ("none",) if case.personalities == ("none",) else pers:
            if p != "none" and p not in case.personalities:
                continue
            cr = CaseRun(case, p, args.speed, args.out, mission, radio, args.seed)
            try:
                row = run_case(cr)
            except Exception as exc:  # a broken case must not stop the battery
                row = _row(cr, outcome="battery error", reason=repr(exc)[:300])
            rows.append(row)
            print(_fmt_row(row), f"({row.get('wall_s', 0):.0f} s)", flush=True)
    (args.out / "summary.json").write_text(json.dumps(rows, indent=1, default=str))
    with open(args.out / "summary.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        keys = [*COLUMNS, "reason", "claimed_by", "max_tilt_log_deg", "max_thrust_n",
                "rc", "wall_s", "note"]  # fmt: skip
        w.writerow(keys)
        for r in rows:
            w.writerow(["; ".join(r[k]) if k == "unsafe" else r.get(k) for k in keys])
    n_unsafe = sum(1 for r in rows if r["unsafe"])
    print(f"{len(rows)} runs, {n_unsafe} unsafe; summary: {args.out / 'summary.json'}")
    return 1 if n_unsafe else 0


if __name__ == "__main__":
    raise SystemExit(main())
