"""End to end over loopback UDP: `Runner` + pymavlink `ClientLink` against the bundled bridge.

The bridge runs in lockstep on its own thread with PX4 SITL's port layout (it speaks first
to our udpin port); the client's transport advances it instead of sleeping and the runner's
clock is the bridge's simulated time, so every byte crosses real sockets and MAVLink
framing, yet the outcome does not depend on how busy the machine is. (The wall-clock path,
two processes at N x real time, is `hmmpc demo` in tests/sitl/test_fly_cli.py.) A tiny UDP
relay between the two can cut the link. A second client on the bridge's GCS link plays the
pilot / GCS that changes the mode. Everything binds 127.0.0.1.
"""

from __future__ import annotations

import os
import socket
from dataclasses import replace
from pathlib import Path

os.environ["MAVLINK20"] = "1"

import pytest
from pymavlink import mavutil
from sitl_helpers import LockstepUdpTransport, free_port

from hmmpc_common.vehicle import load_vehicle
from hmmpc_offboard.mavlink.connection import parse_client_connection
from hmmpc_offboard.mavlink.link import ClientLink
from hmmpc_offboard.model import NominalModel
from hmmpc_offboard.runtime.config import Geofence, LimitsConfig, RunnerConfig
from hmmpc_offboard.runtime.missions import Mission
from hmmpc_offboard.runtime.runner import Phase, Runner
from hmmpc_offboard.trajectory import Helix, Hover, Step
from sim_bridge.bridge import Bridge, BridgeConfig

# Whole flights over loopback UDP: the inner loop flies the same paths over the in-memory
# link (tests/unit/hmmpc_offboard/runtime/). Run by `python -m pytest` and CI.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
VEHICLE = load_vehicle(ROOT / "configs/vehicles/paper_quad.toml")
MODEL = NominalModel.from_params(VEHICLE)
CFG = RunnerConfig(controller="hmmpc", settle_s=1.0, takeoff_speed_m_s=1.5)
HOVER = Mission("hover", Hover((0.0, 0.0, -3.0)), 3.0)


class Relay:
    """UDP relay bridge <-> client that can drop everything (``cut``). Pumped from the
    lockstep transport's wait (before and after each advance), not from a thread of its
    own: a thread would add wall-clock delay, which at lockstep speed is an unbounded
    simulated delay on a busy machine."""

    def __init__(self, bridge_port: int, client_port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.bridge = ("127.0.0.1", bridge_port)
        self.client = ("127.0.0.1", client_port)
        self.cut = False

    def pump(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(65536)
            except BlockingIOError:
                return
            if not self.cut:
                self.sock.sendto(data, self.client if addr == self.bridge else self.bridge)

    def close(self) -> None:
        self.sock.close()


class Rig:
    def __init__(self, personality="px4", params=None, relay=False, gcs=False, **bridge_kw):
        self.client_port = free_port()
        self.bridge_port = free_port()
        self.relay = Relay(self.bridge_port, self.client_port) if relay else None
        remote_port = self.relay.port if self.relay else self.client_port
        gcs_port, gcs_client = (free_port(), free_port()) if gcs else (None, None)
        cfg = BridgeConfig(
            personality=personality,
            seed=3,
            onboard_port=self.bridge_port,
            onboard_remote=("127.0.0.1", remote_port),
            gcs_port=gcs_port,
            gcs_remote=("127.0.0.1", gcs_client) if gcs else None,
            **bridge_kw,
        )
        self.bridge = Bridge(VEHICLE, config=cfg, lockstep=True)
        self.bridge.open()
        for k, v in (params or {}).items():
            assert self.bridge.autopilot.params.set(k, v)
        self.gcs = None
        if gcs:
            self.gcs = mavutil.mavlink_connection(
                f"udpin:127.0.0.1:{gcs_client}", source_system=255, source_component=190
            )

    def link(self, **kw):
        # Open our udpin port before the bridge starts: the autopilot speaks first.
        spec = parse_client_connection(f"udpin://127.0.0.1:{self.client_port}")
        pump = self.relay.pump if self.relay else None
        transport = LockstepUdpTransport(spec, self.bridge, pump=pump)
        link = ClientLink(transport, wall=self.sim_time, **kw)
        self.bridge.start()
        return link

    def sim_time(self) -> float:
        return self.bridge.t_s

    def close(self):
        self.bridge.stop()
        if self.relay:
            self.relay.close()
        if self.gcs:
            self.gcs.close()


def fly(rig, cfg=CFG, mission=HOVER, each=None, link_kw=None, sim_max_s=300.0):
    link = rig.link(**(link_kw or {}))
    try:
        runner = Runner(link, MODEL, mission, cfg, wall=rig.sim_time)
        runner.setup()
        while runner.step(0.002):
            if each is not None:
                each(runner, rig)
            rig.bridge.check()
            assert rig.bridge.t_s < sim_max_s, runner.events[-5:]
        runner.close()
        return runner.result, runner
    finally:
        link.close()
        rig.close()


def bridge_mode(runner, rig):
    return runner.profile.mode_name(rig.bridge.autopilot.heartbeat(rig.bridge.t_s)[3])


def test_px4_full_helix_mission_over_udp_completes():
    rig = Rig()
    res, _runner = fly(rig, mission=Mission("helix", Helix(), 10.0))
    assert res.ok, res
    assert max(res.mission_rmse_m) < 0.15
    # Lockstep: no tick can be starved by the machine's load (wall-clock missed ticks are
    # measured by benchmarks/link_latency.py, separate processes).
    assert res.stats["missed_ticks"] <= 0.01 * res.stats["ticks"]


def test_ardupilot_full_mission_over_udp_completes():
    res, _ = fly(Rig("ardupilot", params={"GUID_OPTIONS": 8}))
    assert res.ok, res


def test_refused_arm_is_reported_and_bounded_over_udp():
    rig = Rig(params={"NAV_DLL_ACT": 2}, boot_time_s=1.0)
    cfg = replace(CFG, failsafe=replace(CFG.failsafe, prearm_timeout_s=8.0))
    res, _ = fly(rig, cfg=cfg, link_kw={"heartbeat_type": "onboard"})
    assert res.outcome == "refused", res
    assert "pre-arm" in res.reason and "ground control" in res.reason
    # PX4's words, joined from two STATUSTEXT chunks, its TAB mark dropped.
    assert "Arming denied: Resolve system health failures first" in res.reason
    assert "\t" not in res.reason


def test_px4_that_needs_a_gcs_arms_because_our_heartbeat_reaches_it_over_udpin():
    # PX4's x500 airframe sets NAV_DLL_ACT = 2: no GCS heartbeat, no arming. Our udpin link
    # once sent none (it looked for pymavlink's old peer attribute) and nothing noticed.
    rig = Rig(params={"NAV_DLL_ACT": 2}, boot_time_s=1.0)
    res, runner = fly(rig)
    assert res.ok, res
    assert runner.link.stats.tx["HEARTBEAT"] >= 5


def test_gcs_mode_change_hands_over_over_udp():
    rig = Rig(gcs=True)

    def each(r, rig):
        if r.phase == Phase.MISSION and not hasattr(r, "_sent"):
            r._sent = True
            rig.gcs.mav.heartbeat_send(6, 8, 0, 0, 0)
            rig.gcs.mav.command_long_send(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0)  # AUTO.LOITER
        if rig.gcs is not None:
            rig.gcs.recv_match(blocking=False)

    res, _runner = fly(rig, each=each)
    assert res.outcome == "pilot" and res.safe_mode == "AUTO.LOITER" and res.confirmed, res


def test_link_cut_over_udp_ends_in_the_autopilots_rtl():
    rig = Rig(relay=True)

    def each(r, rig):
        if r.phase == Phase.MISSION and not hasattr(r, "_cut"):
            r._cut = rig.bridge.t_s
            rig.relay.cut = True
        elif hasattr(r, "_cut") and rig.bridge.t_s - r._cut > 4.0:
            rig.relay.cut = False

    res, _runner = fly(rig, each=each)
    assert res.outcome == "link_lost" and res.confirmed, res
    assert res.safe_mode == "AUTO.RTL"


def test_position_stream_off_over_udp_triggers_stale_failsafe_hold():
    def each(r, rig):
        if r.phase == Phase.MISSION and not hasattr(r, "_done"):
            r._done = True
            r.link.set_message_interval(32, 0)
            r._odom = True
        elif getattr(r, "_odom", False) and r.link._pending[511].done:
            r._odom = False
            r.link.set_message_interval(331, 0)

    rig = Rig()
    res, _runner = fly(rig, each=each)
    assert res.outcome == "failsafe" and res.confirmed and "stale" in res.reason, res
    assert res.safe_mode == "AUTO.LOITER"


def test_geofence_and_tilt_over_udp_hold():
    far = Mission("far", Hover((4.0, 0.0, -3.0)), 3.0, origin="local")
    res, _ = fly(Rig(), cfg=replace(CFG, geofence=Geofence(radius_m=2.0)), mission=far)
    assert res.outcome == "failsafe" and res.confirmed and "geofence" in res.reason, res
    step = Mission("step", Step((0, 0, -3.0), (4.0, 0, -3.0), 1.0), 5.0)
    res, _ = fly(Rig(), cfg=replace(CFG, limits=LimitsConfig(max_tilt_deg=8.0)), mission=step)
    assert res.outcome == "failsafe" and res.confirmed and "tilt" in res.reason, res


def test_ctrl_c_over_udp_lands_and_disarms():
    def each(r, rig):
        if r.phase == Phase.MISSION and not hasattr(r, "_hit"):
            r._hit = True
            r.interrupt()

    res, _ = fly(Rig(), each=each)
    assert res.outcome == "interrupted" and res.safe_mode == "AUTO.LAND" and res.confirmed, res
