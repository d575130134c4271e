"""`hmmpc fly --backend mavsdk` end to end: MAVSDK-Python 4.x against the bundled bridge.

The bridge runs in-process on its own thread, free (not lockstep) at SPEED x real time, with
PX4 SITL's port layout on loopback (it speaks first to MAVSDK's udpin port). The flights
go through the function the CLI calls (`cli.main`, then `app.fly` ->
`mavsdk_flight.prepare_mavsdk`) or through `MavsdkFlight` with a test controller. A small
UDP relay can drop the downlink (autopilot -> MAVSDK) only, and a second client on the
bridge's GCS link plays the pilot.
Everything binds 127.0.0.1.
"""

from __future__ import annotations

import json
import math
import os
import select
import socket
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

os.environ["MAVLINK20"] = "1"

import numpy as np
import pytest
from fakes.controllers import NanController
from pymavlink import mavutil
from sitl_helpers import free_port

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.cli import main
from hmmpc_offboard.control.factory import build_controller
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import RunnerConfig
from hmmpc_offboard.runtime.flightlog import read_log
from hmmpc_offboard.runtime.mavsdk_flight import MavsdkFlight
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.runner import Phase
from hmmpc_offboard.trajectory import Hover
from sim_bridge.bridge import Bridge, BridgeConfig

# Real-time MAVSDK flights over UDP; the MAVSDK link's logic has unit tests
# (tests/unit/hmmpc_offboard/mavlink/test_mavsdk_link.py). Run by `python -m pytest` and CI.
pytestmark = pytest.mark.slow

pytest.importorskip("mavsdk.asyncio")

ROOT = Path(__file__).resolve().parents[2]
VEHICLE_PATH = ROOT / "configs/vehicles/paper_quad.toml"
VEHICLE = load_vehicle(VEHICLE_PATH)
MODEL = NominalModel.from_params(VEHICLE)
SPEED = 2.0  # in-process bridge + MAVSDK threads share the GIL; 4x starved the loop
CFG = RunnerConfig(controller="px4", settle_s=1.0, takeoff_speed_m_s=1.5)
HOVER = Mission("hover", Hover((0.0, 0.0, -3.0)), 6.0)
PX4_HOLD = (4 << 16) | (3 << 24)
PX4_OFFBOARD = 6 << 16


class DownlinkRelay:
    """UDP relay bridge <-> MAVSDK that can drop the bridge -> MAVSDK direction only."""

    def __init__(self, client_port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.client = ("127.0.0.1", client_port)
        self.bridge_addr: tuple[str, int] | None = None
        self.cut_down = False
        self._stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop:
            r, _, _ = select.select([self.sock], [], [], 0.05)
            if not r:
                continue
            data, addr = self.sock.recvfrom(65536)
            if addr == self.client:
                if self.bridge_addr is not None:
                    self.sock.sendto(data, self.bridge_addr)
            else:
                self.bridge_addr = addr
                if not self.cut_down:
                    self.sock.sendto(data, self.client)

    def close(self) -> None:
        self._stop = True
        self.thread.join(1.0)
        self.sock.close()


class Rig:
    def __init__(self, *, gcs: bool = False, relay: bool = False) -> None:
        self.client_port = free_port()
        self.relay = DownlinkRelay(self.client_port) if relay else None
        remote = self.relay.port if self.relay else self.client_port
        gcs_port, gcs_client = (free_port(), free_port()) if gcs else (None, None)
        cfg = BridgeConfig(
            seed=3,
            onboard_port=0,
            onboard_remote=("127.0.0.1", remote),
            gcs_port=gcs_port,
            gcs_remote=("127.0.0.1", gcs_client) if gcs else None,
        )
        self.bridge = Bridge(VEHICLE, config=cfg, speed=SPEED)
        self.gcs = None
        if gcs:
            self.gcs = mavutil.mavlink_connection(
                f"udpin:127.0.0.1:{gcs_client}", source_system=255, source_component=190
            )
        self.url = f"udpin://127.0.0.1:{self.client_port}"

    def mode(self) -> int:
        return self.bridge.autopilot.heartbeat(self.bridge.t_s)[3]

    def close(self) -> None:
        self.bridge.stop()
        if self.relay:
            self.relay.close()
        if self.gcs:
            self.gcs.close()


def _fly(rig: Rig, flight: MavsdkFlight, each=None, wall_max_s: float = 60.0):
    # Bridge thread, MAVSDK's threads and our loop share one GIL: hand it over often.
    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    stop = threading.Event()

    def poke() -> None:
        while not stop.is_set():
            if each is not None:
                each(flight, rig)
            time.sleep(0.005)

    th = threading.Thread(target=poke, daemon=True)
    rig.bridge.start()
    th.start()
    try:
        t0 = time.monotonic()
        res = flight.run(rig.url)
        assert time.monotonic() - t0 < wall_max_s
        rig.bridge.check()
        return res
    finally:
        stop.set()
        th.join(1.0)
        sys.setswitchinterval(old)


def test_cli_fly_backend_mavsdk_hover_completes_lands_disarms_and_logs(tmp_path, capsys):
    rig = Rig()
    mission = tmp_path / "hover.toml"
    mission.write_text('kind = "hover"\nduration_s = 4.0\npos_ned = [0.0, 0.0, -3.0]\n')
    ctrl = tmp_path / "ctrl.toml"
    ctrl.write_text('[runner]\ncontroller = "hmmpc"\nsettle_s = 1.0\ntakeoff_speed_m_s = 1.5\n')
    log = tmp_path / "fly.csv"
    old = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)
    rig.bridge.start()
    try:
        rc = main([
            "fly", "--backend", "mavsdk", "--connect", rig.url, "--vehicle", str(VEHICLE_PATH),
            "--controller", str(ctrl), "--mission", str(mission), "--log", str(log),
            "--time-scale", f"{SPEED:g}",
        ])  # fmt: skip
        armed_after = rig.bridge.autopilot.armed
        alt_after = -float(rig.bridge.core.estimate().pos_ned[2])
        rig.bridge.check()
    finally:
        sys.setswitchinterval(old)
        rig.close()
    out = capsys.readouterr().out
    print(out)
    assert rc == 0, out
    assert "outcome: completed" in out and "AUTO.LAND" in out
    assert not armed_after and abs(alt_after) < 0.3
    meta = json.loads((tmp_path / "fly.csv.meta.json").read_text())
    r = meta["result"]
    assert meta["backend"] == "mavsdk" and r["outcome"] == "completed" and r["confirmed"]
    rmse = r["mission_rmse_m"]
    assert max(rmse) < 0.1, rmse
    cols = read_log(log)
    assert len(cols["t_s"]) > 1000
    mission_rows = cols["phase"] == Phase.MISSION
    assert mission_rows.sum() > 300  # 4 s at 100 Hz
    # Setpoints in the log are the controller's rad/s (degrees exist only at MAVSDK's API).
    assert np.nanmax(np.abs(cols["sp_rate_x_rad_s"][mission_rows])) < 2.0
    assert np.all(cols["custom_mode"][mission_rows] == PX4_OFFBOARD)
    stats = r["stats"]
    assert stats["missed_ticks"] < 0.2 * stats["ticks"]
    assert any("MPC_THR_HOVER" in e for _, e in meta["events"])


def test_pilot_mode_change_stops_our_stream_and_hands_over():
    rig = Rig(gcs=True)
    switched: dict[str, float] = {}

    def each(f, rig):
        rig.gcs.recv_match(blocking=False)
        if f.phase == Phase.MISSION and not switched:
            switched["t"] = rig.bridge.t_s
            rig.gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
            rig.gcs.mav.command_long_send(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0)  # AUTO.LOITER

    flight = MavsdkFlight(MODEL, HOVER, CFG, time_scale=SPEED)
    try:
        res = _fly(rig, flight, each)
        mode_after = rig.mode()
        last_sp = rig.bridge.autopilot.last_sp_t
    finally:
        rig.close()
    assert res.outcome == "pilot" and res.safe_mode == "AUTO.LOITER" and res.confirmed, res
    assert mode_after == PX4_HOLD  # never fought: no mode request of ours followed
    # Our stream stopped at the first heartbeat showing the new mode (PX4: 1 Hz).
    assert last_sp - switched["t"] < 1.5


def test_non_finite_controller_falls_back_then_ends_in_hold():
    rig = Rig()
    made: list[str] = []

    def factory(name):
        made.append(name)
        # The controller goes non-finite 5 s after take-off starts, its fallback 1 s after
        # it takes over: both inside the mission.
        after = 5.0 if name == "px4" else 1.0
        return NanController(build_controller("px4", MODEL, output="rate"), after)

    cfg = replace(CFG, fallback="hinf")
    flight = MavsdkFlight(MODEL, HOVER, cfg, time_scale=SPEED, controller_factory=factory)
    try:
        res = _fly(rig, flight)
        mode_after = rig.mode()
    finally:
        rig.close()
    assert made == ["px4", "hinf"]
    assert res.outcome == "failsafe" and "controller failing" in res.reason, res
    assert res.safe_mode == "AUTO.LOITER" and res.confirmed, res
    assert res.stats["fallback_used"]
    assert any("switching to hinf" in e for _, e in flight.events)
    assert mode_after == PX4_HOLD


def test_downlink_loss_stale_telemetry_stops_offboard_and_mavsdks_resend():
    rig = Rig(relay=True)
    cut: dict[str, float] = {}

    def each(f, rig):
        if f.phase == Phase.MISSION and not cut and f.track.t_mission0 is not None:
            if f.est.t_newest_s - f.track.t_mission0 > 1.0:
                cut["t"] = rig.bridge.t_s
                rig.relay.cut_down = True

    cfg = replace(CFG, failsafe=replace(CFG.failsafe, mode_attempts=1))
    flight = MavsdkFlight(MODEL, HOVER, cfg, time_scale=SPEED)
    try:
        res = _fly(rig, flight, each)
        t_end = rig.bridge.t_s
        mode_after = rig.mode()
        last_sp = rig.bridge.autopilot.last_sp_t
    finally:
        rig.close()
    assert "telemetry stale" in res.reason, res
    assert res.outcome in ("failsafe", "link_lost") and not res.confirmed, res
    # Offboard.stop() reached PX4 (Hold) although no ACK came back ...
    assert mode_after == PX4_HOLD
    # ... and MAVSDK stopped resending: nothing arrived while its stop() timed out.
    assert t_end - last_sp > 2.0, (t_end, last_sp, cut)
    assert last_sp - cut["t"] < 1.0


def test_vehicle_that_never_becomes_armable_is_refused_within_the_timeout():
    from hmmpc_offboard.mavlink.mavsdk_link import MavsdkLink

    rig = Rig()
    assert rig.bridge.autopilot.params.set("NAV_DLL_ACT", 2)  # needs a GCS heartbeat
    cfg = replace(CFG, failsafe=replace(CFG.failsafe, prearm_timeout_s=8.0))
    link = MavsdkLink(heartbeat="onboard")  # a companion computer is not a GCS
    flight = MavsdkFlight(MODEL, HOVER, cfg, time_scale=SPEED, link=link)
    try:
        res = _fly(rig, flight, wall_max_s=20.0)
        armed = rig.bridge.autopilot.armed
    finally:
        rig.close()
    assert res.outcome == "refused" and "armable" in res.reason, res
    assert not armed and link.setpoints_sent == 0


class StallingController(NanController):
    """Blocks inside ``update`` once (wall seconds), 2 s after its first update."""

    def __init__(self, inner, stall_after_s: float, stall_wall_s: float) -> None:
        super().__init__(inner, math.inf)
        self.stall_after_s, self.stall_wall_s = stall_after_s, stall_wall_s
        self.stalled = False

    def update(self, state, ref, t):
        out = super().update(state, ref, t)
        if not self.stalled and t - self.t0 > self.stall_after_s:
            self.stalled = True
            time.sleep(self.stall_wall_s)  # the event loop (and its watchdog) stop with it
        return out


def test_stalled_control_loop_is_caught_by_the_stall_guard_despite_mavsdks_resend():
    rig = Rig()
    ctrls = []

    def factory(name):
        c = StallingController(build_controller("px4", MODEL, output="rate"), 6.0, 1.5)
        ctrls.append(c)
        return c

    flight = MavsdkFlight(MODEL, HOVER, CFG, time_scale=SPEED, controller_factory=factory)
    try:
        res = _fly(rig, flight)
        mode_after = rig.mode()
    finally:
        rig.close()
    assert ctrls[0].stalled
    assert res.outcome == "failsafe" and "control loop stalled" in res.reason, res
    assert "stall guard stopped offboard" in res.reason
    assert res.safe_mode == "AUTO.LOITER" and res.confirmed, res
    assert mode_after == PX4_HOLD
