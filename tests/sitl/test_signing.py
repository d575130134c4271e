"""MAVLink 2 signing: signed client accepted, unsigned SET_ATTITUDE_TARGET rejected,
replayed and forged signed packets rejected, PX4's unsigned allow-list honoured."""

from __future__ import annotations

import socket

import pytest
from pymavlink.dialects.v20 import common as ml
from sitl_helpers import lockstep_px4

KEY = bytes(range(32))


@pytest.fixture
def signed():
    bridge, c = lockstep_px4(signing_key=KEY)
    c.m.setup_signing(KEY, sign_outgoing=True)
    yield bridge, c
    c.close()
    bridge.stop()


def test_signed_client_accepted_unsigned_setpoint_rejected_replay_refused(signed):
    bridge, c = signed
    ep = bridge.endpoint
    ap = bridge.autopilot
    msgs = c.run(0.5)
    assert c.heartbeats(msgs), "signed telemetry must verify in the signed client"

    # Signed command: accepted and ACKed (signed ACK verified by the client).
    c.command(176, 1, 6)
    msgs = c.run(0.1)
    assert [a.result for a in c.acks(msgs, 176)] == [0, 0]

    # Unsigned SET_ATTITUDE_TARGET from another socket: rejected, no proof of life.
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target = ("127.0.0.1", bridge.ports["onboard"])
    mav_plain = ml.MAVLink(None, srcSystem=255, srcComponent=190)
    sp = ml.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.5)
    raw.sendto(sp.pack(mav_plain), target)
    c.run(0.05)
    assert ep.drops["unsigned"] == 1
    assert ap.last_sp_t == float("-inf")

    # Unsigned HEARTBEAT is on PX4's allow-list.
    ok_before = ep.stats["rx_ok"]
    raw.sendto(ml.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav_plain), target)
    c.run(0.05)
    assert ep.stats["rx_ok"] == ok_before + 1

    # A signed setpoint is accepted; the same bytes replayed are refused.
    mav_signed = ml.MAVLink(None, srcSystem=255, srcComponent=190)
    mav_signed.signing.secret_key = KEY
    mav_signed.signing.sign_outgoing = True
    mav_signed.signing.link_id = 7
    mav_signed.signing.timestamp = c.m.mav.signing.timestamp + 10
    frame = sp.pack(mav_signed)
    raw.sendto(frame, target)
    c.run(0.05)
    t_first = ap.last_sp_t
    assert t_first > 0
    raw.sendto(frame, target)
    c.run(0.05)
    assert ep.drops["replay"] == 1
    assert ap.last_sp_t == t_first

    # Wrong key / tampered signature.
    forged = bytearray(sp.pack(mav_signed))
    forged[-1] ^= 0xFF
    raw.sendto(bytes(forged), target)
    c.run(0.05)
    assert ep.drops["bad_signature"] == 1
    assert ap.last_sp_t == t_first
    raw.close()


def test_unsigned_client_cannot_command_a_signed_bridge():
    bridge, c = lockstep_px4(signing_key=KEY)
    try:
        c.run(0.2)
        c.command(400, 1)
        c.command(176, 1, 6)
        msgs = c.run(0.2)
        assert not [m for m in msgs if m.get_type() == "COMMAND_ACK"]
        assert bridge.endpoint.drops["unsigned"] == 2
        assert bridge.autopilot.user_mode.name == "HOLD"
    finally:
        c.close()
        bridge.stop()
