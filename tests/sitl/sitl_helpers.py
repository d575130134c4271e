"""Helpers for the SITL tests: free loopback ports, a lockstep pymavlink client.

Everything binds 127.0.0.1 only.
"""

from __future__ import annotations

import os
import socket
import time
from collections.abc import Callable
from typing import Any

os.environ["MAVLINK20"] = "1"  # before pymavlink

from pymavlink import mavutil

from hmmpc_offboard.mavlink.connection import ConnectionSpec
from hmmpc_offboard.mavlink.link import MavutilTransport
from sim_bridge.bridge import Bridge, BridgeConfig
from sim_bridge.sensors import SensorConfig

X500 = "configs/vehicles/x500.toml"
OFFBOARD = 6 << 16
RTL = (4 << 16) | (5 << 24)
HOLD = (4 << 16) | (3 << 24)


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class LockstepUdpTransport(MavutilTransport):
    """hmmpc's pymavlink transport (real UDP sockets) whose `wait` advances a lockstep
    `Bridge` by the waited time instead of sleeping: a `Runner` on it, with the bridge's
    simulated time as its wall clock, flies over the real network stack and MAVLink framing
    but cannot be starved by a busy machine. The bridge sends each step's datagrams before
    `advance` returns, so loopback has them queued when the runner reads; a datagram the
    kernel delivers late is read at the next wait, one step later."""

    def __init__(
        self, spec: ConnectionSpec, bridge: Bridge, pump: Callable[[], None] | None = None
    ) -> None:
        super().__init__(spec)
        self.bridge = bridge
        self.pump = pump  # e.g. a relay between us and the bridge, run in step with both

    def wait(self, timeout_s: float) -> None:
        if timeout_s > 0:
            if self.pump is not None:
                self.pump()
            self.bridge.advance(timeout_s)
            if self.pump is not None:
                self.pump()


class LockstepClient:
    """A pymavlink client of a lockstep `Bridge`: advance time in small steps, keep all
    received messages (with the simulated time at which they were drained)."""

    def __init__(self, conn: str, sysid: int = 255, compid: int = 190) -> None:
        # Open the client before the bridge starts: the autopilot speaks first on UDP.
        self.bridge: Bridge = None  # type: ignore[assignment]
        self.m = mavutil.mavlink_connection(conn, source_system=sysid, source_component=compid)
        self.log: list[tuple[float, Any]] = []
        # Once `gcs_heartbeat` is called the client keeps heartbeating at 1 Hz of simulated
        # time, as a GCS does (PX4 drops a GCS that falls silent).
        self._next_gcs_hb: float | None = None

    def _advance(self, step: float) -> None:
        t = self.bridge.t_s
        if self._next_gcs_hb is not None and t >= self._next_gcs_hb:
            self.m.mav.heartbeat_send(6, 8, 0, 0, 0)
            self._next_gcs_hb = t + 1.0
        self.bridge.advance(step)

    def drain(self) -> list[Any]:
        out = []
        while True:
            msg = self.m.recv_match(blocking=False)
            if msg is None:
                break
            if msg.get_type() == "BAD_DATA":
                continue
            out.append(msg)
            self.log.append((self.bridge.t_s, msg))
        return out

    def run(
        self,
        seconds: float,
        step: float = 0.02,
        each: Callable[[float], None] | None = None,
    ) -> list[Any]:
        """Advance ``seconds`` of simulated time in ``step`` chunks; ``each(t)`` before each
        chunk (e.g. send a setpoint). Returns the messages received meanwhile."""
        got: list[Any] = []
        t_end = self.bridge.t_s + seconds - 1e-9
        while self.bridge.t_s < t_end:
            if each is not None:
                each(self.bridge.t_s)
            self._advance(step)
            # Loopback delivery is synchronous, but give the kernel a breath.
            got.extend(self.drain())
        return got

    def wait_for(
        self, pred: Callable[[Any], bool], seconds: float, step: float = 0.02, each=None
    ) -> Any:
        t_end = self.bridge.t_s + seconds
        while self.bridge.t_s < t_end:
            if each is not None:
                each(self.bridge.t_s)
            self._advance(step)
            for msg in self.drain():
                if pred(msg):
                    return msg
        return None

    def heartbeats(self, msgs: list[Any]) -> list[Any]:
        return [m for m in msgs if m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1]

    def gcs_heartbeat(self) -> None:
        self.m.mav.heartbeat_send(6, 8, 0, 0, 0)
        self._next_gcs_hb = self.bridge.t_s + 1.0

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.m.mav.command_long_send(1, 1, cmd, 0, *p)

    def acks(self, msgs: list[Any], cmd: int) -> list[Any]:
        return [m for m in msgs if m.get_type() == "COMMAND_ACK" and m.command == cmd]

    def close(self) -> None:
        self.m.close()


def lockstep_px4(**kw: Any) -> tuple[Bridge, LockstepClient]:
    """A PX4-personality bridge in lockstep whose onboard link talks to a udpin client."""
    cp = free_port()
    cfg = BridgeConfig(
        onboard_port=0,
        onboard_remote=("127.0.0.1", cp),
        gcs_port=None,
        sensors=kw.pop("sensors", SensorConfig()),
        **kw,
    )
    client = LockstepClient(f"udpin:127.0.0.1:{cp}")
    bridge = Bridge(X500, config=cfg, lockstep=True).start()
    client.bridge = bridge
    return bridge, client


def wait_wall(pred: Callable[[], bool], timeout_s: float, poll_s: float = 0.01) -> bool:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(poll_s)
    return pred()
