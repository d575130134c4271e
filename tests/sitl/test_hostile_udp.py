"""The hostile autopilot of tests/fakes/hostile_autopilot.py over real UDP sockets.

The fake sends from its own loopback port to our udpin port (PX4 SITL's layout) and reads
our datagrams from its socket; the runner's transport advances it in lockstep, so the
outcome does not depend on machine load. The core cases of the in-memory harness hold here
too: no blind flight, no arming on garbage, a disarm after an aborted arm, another
component's attitude ignored -- and every setpoint that crossed the socket finite with
thrust <= 0.9.
"""

from __future__ import annotations

import math
import socket

import pytest
from fakes.fake_autopilot import PX4_HOLD, Script
from fakes.hostile_autopilot import (
    CFG,
    HOVER,
    MODEL,
    NAN,
    Garbage,
    HostileAutopilot,
    QuietAfterArm,
)
from sitl_helpers import free_port

from hmmpc_offboard.mavlink.connection import parse_client_connection
from hmmpc_offboard.mavlink.link import ClientLink, MavutilTransport
from hmmpc_offboard.runtime.runner import Runner

# Flights over UDP: the same hostile autopilots fly over the in-memory link in
# tests/unit/hmmpc_offboard/runtime/test_hostile_autopilot.py. Run by `python -m pytest` and CI.
pytestmark = pytest.mark.slow


class _UdpEnd:
    """The fake autopilot's side of the wire: a UDP socket instead of the in-memory pipe."""

    def __init__(self, dest_port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.dest = ("127.0.0.1", dest_port)

    def write(self, data: bytes) -> None:
        self.sock.sendto(data, self.dest)

    def read(self) -> bytes:
        out = []
        while True:
            try:
                out.append(self.sock.recv(65536))
            except BlockingIOError:
                return b"".join(out)


class _Lockstep(MavutilTransport):
    def __init__(self, spec, ap: HostileAutopilot) -> None:
        super().__init__(spec)
        self.ap = ap

    def wait(self, timeout_s: float) -> None:
        if timeout_s > 0:
            self.ap.advance(timeout_s)


def fly_udp(ap: HostileAutopilot, t_max: float = 120.0):
    port = free_port()
    spec = parse_client_connection(f"udpin://127.0.0.1:{port}")
    transport = _Lockstep(spec, ap)  # bound before the fake speaks
    ap.ap_end = _UdpEnd(port)
    link = ClientLink(transport, wall=ap.wall)
    try:
        runner = Runner(link, MODEL, HOVER, CFG, wall=ap.wall)
        runner.setup()
        while runner.step(0.002):
            assert ap.t < t_max, runner.events[-5:]
        runner.close()
    finally:
        link.close()
        ap.ap_end.sock.close()
    ap.assert_every_setpoint_was_sane()
    return runner.result, runner


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")
def test_nan_attitude_in_flight_over_udp_is_a_confirmed_stale_failsafe():
    ap = HostileAutopilot(Garbage(from_s=8.0, q=(NAN, 0.0, 0.0, 0.0)))
    res, _ = fly_udp(ap)
    assert res.outcome == "failsafe" and res.confirmed and "rejected" in res.reason, res
    assert ap.custom_mode == PX4_HOLD
    assert len(ap.setpoints) > 100  # it really flew over the socket first


def test_nan_position_before_take_off_over_udp_never_arms():
    ap = HostileAutopilot(Garbage(from_s=0.0, pos=(NAN, 0.0, 0.0)))
    res, _ = fly_udp(ap)
    assert res.outcome == "aborted" and "no healthy estimate" in res.reason, res
    assert not ap.ever_armed and ap.setpoints == []


def test_telemetry_lost_while_arming_over_udp_disarms():
    ap = QuietAfterArm(Garbage(), Script())
    res, _ = fly_udp(ap, t_max=60.0)
    assert ap.ever_armed and not ap.armed
    assert res.outcome == "aborted" and res.safe_mode == "disarm" and res.confirmed, res


def test_another_component_over_udp_is_ignored():
    ap = HostileAutopilot(Garbage(from_s=5.0, foreign_tilt_rad=math.radians(80.0)))
    res, runner = fly_udp(ap)
    assert res.outcome == "completed", res
    assert runner.link.stats.foreign > 100
