"""ClientLink over the in-memory transport: heartbeat, discovery, ACK matching, retries, params,
signing, undecodable messages. No sockets."""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

import pytest
from pymavlink.dialects.v20 import common as mavlink

from hmmpc_offboard.errors import LinkError
from hmmpc_offboard.mavlink.link import ClientLink, load_signing_key, memory_pair


class Peer:
    """A minimal hand-driven autopilot end."""

    def __init__(self, transport, sysid=1, compid=1, key=None):
        self.t = transport
        self.mav = mavlink.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        if key is not None:
            self.mav.signing.secret_key = key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = 1
            self.mav.signing.allow_unsigned_callback = lambda m, i: i == 0

    def write(self, data):
        self.t.write(data)

    def recv(self):
        return [m for m in (self.mav.parse_buffer(self.t.read()) or [])]

    def heartbeat(self, autopilot=12, type_=2, custom_mode=0):
        self.mav.send(self.mav.heartbeat_encode(type_, autopilot, 1, custom_mode, 3))


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


@pytest.fixture
def pair():
    a, b = memory_pair()
    clock = Clock()
    link = ClientLink(a, wall=clock)
    return link, Peer(b), clock, b


def test_discovery_takes_the_first_autopilot_component_1_not_gcs_or_others(pair):
    link, peer, _, b = pair
    Peer(b, sysid=255, compid=190).heartbeat(autopilot=8, type_=6)  # a GCS
    Peer(b, sysid=1, compid=154).heartbeat()  # a gimbal of the vehicle
    peer.heartbeat(autopilot=3)
    link.poll()
    assert (link.target_system, link.target_component) == (1, 1)
    assert link.profile is not None and link.profile.name == "ardupilot"


def test_target_system_option_picks_that_vehicle():
    a, b = memory_pair()
    link = ClientLink(a, target_system=2, wall=Clock())
    Peer(b, sysid=1).heartbeat()
    Peer(b, sysid=2).heartbeat()
    link.poll()
    assert link.target_system == 2


def test_own_heartbeat_at_1_hz_scaled_by_time_scale(pair):
    link, peer, clock, _ = pair
    sent = []
    for i in range(30):
        clock.t = i * 0.1
        link.service()
        sent += [m for m in peer.recv() if m.get_type() == "HEARTBEAT"]
    assert len(sent) == 3
    assert sent[0].type == 6 and sent[0].autopilot == 8  # GCS, MAV_AUTOPILOT_INVALID
    a, b = memory_pair()
    fast = ClientLink(a, wall=clock, time_scale=10.0)
    p2 = Peer(b)
    n = 0
    for i in range(10):
        clock.t = 10 + i * 0.1
        fast.service()
        n += sum(m.get_type() == "HEARTBEAT" for m in p2.recv())
    assert n == 10  # 1 Hz of autopilot time at 10x


def test_ack_matching_tolerates_px4_duplicate_ack_and_foreign_targets(pair):
    link, peer, _, _ = pair
    peer.heartbeat()
    link.poll()
    p = link.set_mode("OFFBOARD")
    (cmd,) = [m for m in peer.recv() if m.get_type() == "COMMAND_LONG"]
    assert (cmd.command, cmd.param1, cmd.param2, cmd.param3) == (176, 1.0, 6.0, 0.0)
    peer.mav.send(peer.mav.command_ack_encode(176, 0, 0, 0, 99, 1))  # for another GCS
    link.poll()
    assert not p.done
    peer.mav.send(peer.mav.command_ack_encode(176, 0, 0, 0, 245, 190))
    peer.mav.send(peer.mav.command_ack_encode(176, 0, 0, 0, 245, 190))  # PX4's second ACK
    link.poll()
    assert p.accepted
    assert link.stats.duplicate_acks == 1


def test_command_retries_with_confirmation_then_times_out(pair):
    link, peer, clock, _ = pair
    peer.heartbeat()
    link.poll()
    p = link.arm(True)
    confirmations = []
    for i in range(1, 40):
        clock.t = i * 0.1
        link.service()
        confirmations += [m.confirmation for m in peer.recv() if m.get_type() == "COMMAND_LONG"]
    assert confirmations == [0, 1, 2]  # first send + 2 retries, each 0.5 s apart
    assert p.state == "timeout" and p.describe() == "no ACK"


def test_in_progress_ack_extends_the_wait_without_resending(pair):
    link, peer, clock, _ = pair
    peer.heartbeat()
    link.poll()
    p = link.command_long(22)
    peer.recv()
    clock.t = 0.4
    peer.mav.send(peer.mav.command_ack_encode(22, 5, 50, 0, 245, 190))
    link.poll()
    clock.t = 0.8
    link.service()
    assert not [m for m in peer.recv() if m.get_type() == "COMMAND_LONG"]
    peer.mav.send(peer.mav.command_ack_encode(22, 4, 0, 0, 245, 190))
    link.poll()
    assert p.state == "acked" and p.describe() == "FAILED"


def test_read_param_matches_param_id_among_unsolicited_values():
    a, b = memory_pair()
    clock = Clock()
    peer = Peer(b)

    def on_wait(dt):
        clock.t += dt
        for m in peer.recv():
            if m.get_type() == "PARAM_REQUEST_READ":
                peer.mav.send(peer.mav.param_value_encode(b"SYS_AUTOSTART", 4001, 6, 9, 1))
                peer.mav.send(peer.mav.param_value_encode(m.param_id.encode(), 0.37, 9, 9, 2))

    a.on_wait = on_wait
    link = ClientLink(a, wall=clock)
    peer.heartbeat()
    link.poll()
    assert link.read_param("MPC_THR_HOVER") == pytest.approx(0.37)


def test_wait_heartbeat_times_out_with_an_actionable_message():
    a, _ = memory_pair()
    clock = Clock()
    a.on_wait = lambda dt: setattr(clock, "t", clock.t + dt)
    link = ClientLink(a, wall=clock)
    with pytest.raises(LinkError, match=r"no HEARTBEAT .*check the connection string"):
        link.wait_heartbeat(1.0)


def test_undecodable_messages_are_counted_not_raised(pair):
    link, peer, _, b = pair
    peer.heartbeat()
    # A PX4 EVENT (id 410) is not in pymavlink's common dialect: hand-build a v2 frame.
    payload = bytes(20)
    hdr = bytes([0xFD, len(payload), 0, 0, 7, 1, 1]) + (410).to_bytes(3, "little")
    b.write(hdr + payload + b"\x00\x00")
    b.write(b"\x01\x02garbage")
    out = link.poll()
    assert any(getattr(d, "custom_mode", None) is not None for d in out)
    assert link.stats.undecodable.get(410, 0) + link.stats.bad_data >= 1


def test_signing_outgoing_signed_and_unsigned_telemetry_rejected():
    key = load_signing_key("correct horse battery staple")
    assert len(key) == 32
    assert load_signing_key("ab" * 32) == bytes([0xAB]) * 32
    a, b = memory_pair()
    link = ClientLink(a, wall=Clock(), signing_key=key)
    peer = Peer(b, key=key)
    peer.heartbeat()
    link.poll()
    link.service()
    (hb,) = peer.recv()
    assert hb.get_signed()  # our heartbeat carries a signature the peer verified
    peer.mav.send(peer.mav.attitude_quaternion_encode(10, 1, 0, 0, 0, 0, 0, 0))
    rogue = Peer(b)  # same sysid, no key: unsigned telemetry must be dropped
    rogue.mav.send(rogue.mav.attitude_quaternion_encode(20, 1, 0, 0, 0, 0, 0, 0))
    rogue.heartbeat()  # unsigned HEARTBEAT is allowed (PX4's allow-list)
    out = link.poll()
    times = [d.t_s for d in out if getattr(d, "kind", "") == "attitude"]
    assert times == [pytest.approx(0.01)]
    assert link.stats.bad_data >= 1


def test_px4_events_and_chunked_texts_arrive_whole_and_garbage_is_only_counted(pair):
    import random

    from hmmpc_offboard.mavlink.decode import Px4Event, StatusText
    from sim_bridge.px4events import EventMessage, px4_event_id, statustext_chunks

    link, peer, _, b = pair
    peer.heartbeat()
    link.poll()
    ev = EventMessage(0, 0, px4_event_id("check_rc_dl_no_dllink"), 5_000, 65_526, 3 << 4 | 3)
    frame = ev.pack(peer.mav)
    b.write(frame)
    bad = bytearray(ev.pack(peer.mav))
    bad[-3] ^= 0xFF  # payload byte: the CRC no longer matches
    b.write(bytes(bad))
    for cid, seq, raw in statustext_chunks(
        "Preflight Fail: No connection to the ground control station\t", 4
    ):
        peer.mav.send(peer.mav.statustext_encode(4, raw, cid, seq))
    rng = random.Random(5)
    b.write(bytes(rng.randrange(256) for _ in range(3000)))  # line noise
    out = link.poll()
    events = [d for d in out if isinstance(d, Px4Event)]
    texts = [d for d in out if isinstance(d, StatusText)]
    assert [e.text for e in events] == ["No connection to the ground control station"]
    assert [t.text for t in texts] == [
        "Preflight Fail: No connection to the ground control station"
    ]
    assert link.stats.undecodable[410] == 1 and link.stats.rx["EVENT"] == 1
    assert list(link.px4_events) == events and list(link.status_texts) == texts
