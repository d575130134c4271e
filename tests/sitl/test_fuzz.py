"""Robustness: >= 100,000 random and mutated packets at the endpoint, then it still flies.

The vehicle hovers in HOLD at 2.5 m while a second socket floods the onboard port with
random bytes, bit-flipped / truncated / re-framed valid messages, frames with random
payloads and recomputed CRCs (so they reach the decoder), wrong-target commands that would
change state (ARM, LAND, DO_SET_MODE) and in-range-looking setpoints with NaN / inf /
out-of-range fields. Afterwards: no crash, no handler error, mode / arming / parameters
unchanged, still holding position, and it still answers PING and flies a LAND.
"""

from __future__ import annotations

import math
import socket
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as ml
from pymavlink.generator.mavcrc import x25crc
from sitl_helpers import HOLD, lockstep_px4

N_PACKETS = 100_000
BATCH = 400


def _frame(msg, sysid=250, compid=1, seq=0) -> bytes:
    mav = ml.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    return msg.pack(mav)


def _reframe(frame: bytearray) -> bytes:
    """Recompute the CRC of a (possibly mutated) MAVLink 2 frame so it passes framing."""
    plen = frame[1]
    msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16)
    cls = ml.mavlink_map.get(msgid)
    body = bytes(frame[: 10 + plen])
    if cls is None or len(body) < 10 + plen:
        return bytes(frame)
    crc = x25crc(body[1:])
    crc.accumulate(bytes((cls.crc_extra,)))
    return body + struct.pack("<H", crc.crc)


def _templates(rng: np.random.Generator) -> list[bytes]:
    nan, inf = math.nan, math.inf
    t = [
        ml.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
        ml.MAVLink_set_attitude_target_message(0, 1, 1, 7, [nan, 0, 0, 0], 0, 0, 0, 0.5),
        ml.MAVLink_set_attitude_target_message(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 7.0),
        ml.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], inf, 0, 0, 0.5),
        ml.MAVLink_set_attitude_target_message(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, -1.0),
        ml.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0b110111111000, nan, 0, -5, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        ml.MAVLink_set_position_target_local_ned_message(
            0, 1, 1, 1, 0b110111000111, 0, 0, 0, 1e9, 0, 0, 0, 0, 0, 0, 0
        ),
        ml.MAVLink_command_long_message(1, 1, 400, 0, nan, 0, 0, 0, 0, 0, 0),
        ml.MAVLink_command_long_message(1, 1, 176, 0, nan, 6, 0, 0, 0, 0, 0),
        ml.MAVLink_command_long_message(1, 1, 511, 0, nan, inf, 0, 0, 0, 0, 0),
        ml.MAVLink_command_long_message(1, 1, 512, 0, -5, 0, 0, 0, 0, 0, 0),
        ml.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", nan, 9),
        ml.MAVLink_param_set_message(1, 1, b"NOT_A_PARAM", 1.0, 9),
        # State-changing commands addressed to someone else: must be dropped.
        ml.MAVLink_command_long_message(2, 1, 400, 0, 0, 21196, 0, 0, 0, 0, 0),
        ml.MAVLink_command_long_message(1, 2, 21, 0, 0, 0, 0, 0, 0, 0, 0),
        ml.MAVLink_command_long_message(3, 0, 176, 0, 1, 4, 6, 0, 0, 0, 0),
        ml.MAVLink_param_set_message(2, 1, b"COM_OF_LOSS_T", 9.0, 9),
        ml.MAVLink_set_attitude_target_message(0, 7, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.9),
        ml.MAVLink_ping_message(1, 2, 0, 0),
        ml.MAVLink_timesync_message(0, 1),
        ml.MAVLink_param_request_list_message(9, 9),
    ]
    return [_frame(m, sysid=int(rng.integers(1, 255))) for m in t]


# Templates whose fields may be rewritten with a valid CRC: setpoints, ping, timesync.
# Commands and PARAM_SET are excluded: a rewritten byte can turn a wrong-target or NaN one
# into a valid, addressed ARM / DO_SET_MODE / PARAM_SET, which must (correctly) be obeyed.
_MUTABLE = [1, 2, 3, 4, 5, 6, 12, 18, 19, 20]


def _packets(rng: np.random.Generator, n: int):
    templates = _templates(rng)
    rand_payload_ids = [82, 84, 76, 75, 23, 20, 0, 4, 111, 256, 43]
    for _ in range(n):
        kind = rng.integers(0, 9)
        base = bytearray(templates[rng.integers(len(templates))])
        if kind == 0:  # pure noise
            yield rng.bytes(int(rng.integers(0, 300)))
        elif kind == 1:  # bit flips
            for _ in range(int(rng.integers(1, 6))):
                i = int(rng.integers(len(base)))
                base[i] ^= 1 << int(rng.integers(8))
            yield bytes(base)
        elif kind == 2:  # truncation
            yield bytes(base[: int(rng.integers(0, len(base)))])
        elif kind == 3:  # random payload, valid CRC: reaches the decoder
            msgid = rand_payload_ids[int(rng.integers(len(rand_payload_ids)))]
            plen = int(rng.integers(1, 80))
            hdr = struct.pack(
                "<BBBBBBBHB",
                0xFD,
                plen,
                0,
                0,
                0,
                int(rng.integers(256)),
                1,
                msgid & 0xFFFF,
                msgid >> 16,
            )
            yield _reframe(bytearray(hdr + rng.bytes(plen) + b"\0\0"))
        elif kind == 4:  # mutated field bytes, CRC recomputed (NaN/inf patterns included)
            base = bytearray(templates[_MUTABLE[int(rng.integers(len(_MUTABLE)))]])
            i = int(rng.integers(10, max(11, len(base) - 2)))
            pattern = rng.choice([b"\x00\x00\xc0\x7f", b"\x00\x00\x80\x7f", rng.bytes(4)])
            base[i : i + 4] = pattern
            base[1] = max(0, min(255, len(base) - 12))
            yield _reframe(base)
        elif kind == 5:  # wrong length byte / incompat flags / unknown id
            j = int(rng.integers(3))
            if j == 0:
                base[1] = int(rng.integers(256))
            elif j == 1:
                base[2] = int(rng.integers(2, 256))
            else:
                base[7], base[8], base[9] = 0x39, 0x30, int(rng.integers(1, 255))
            yield bytes(base)
        elif kind == 6:  # several frames glued with junk between them
            yield bytes(base) + rng.bytes(int(rng.integers(0, 20))) + bytes(base)
        elif kind == 7:  # MAVLink 1 framing of a random id
            plen = int(rng.integers(0, 60))
            yield bytes([0xFE, plen, 0, 200, 1, int(rng.integers(256))]) + rng.bytes(plen + 2)
        else:  # the templates verbatim (NaN fields, wrong targets)
            yield bytes(base)


@pytest.mark.slow
def test_fuzz_100k_packets_bridge_still_flies_and_answers():
    bridge, c = lockstep_px4()
    try:
        ap = bridge.autopilot
        c.run(5.0)
        c.command(400, 1)
        c.command(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        c.run(8.0, step=0.1)
        assert ap.armed and c.heartbeats(c.drain() or [m for _, m in c.log])[-1]
        params_before = dict(ap.params.values)
        pos_before = bridge.core.quad.pos_ned.copy()

        fuzz = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        target = ("127.0.0.1", bridge.ports["onboard"])
        rng = np.random.default_rng(20240613)
        sent = 0
        batch = 0
        for pkt in _packets(rng, N_PACKETS):
            fuzz.sendto(pkt, target)
            sent += 1
            batch += 1
            if batch == BATCH:
                batch = 0
                bridge.advance(0.02)
                c.drain()
        bridge.advance(0.1)
        c.drain()
        fuzz.close()
        drops = bridge.drop_counters()
        print("\nfuzz packets sent:", sent)
        print("drop counters:", dict(sorted(drops.items())))
        print("invalid reasons:", dict(bridge.endpoint.invalid_reasons.most_common(8)))
        print("rx ok (valid, addressed):", bridge.endpoint.stats["rx_ok"])

        assert sent >= 100_000
        assert drops.get("handler_error", 0) == 0
        for reason in ("bad_prefix", "bad_crc", "truncated", "wrong_target", "invalid_field"):
            assert drops.get(reason, 0) > 100, reason
        # State unchanged: still armed, still HOLD, parameters as before, still hovering.
        assert ap.armed and ap.nav_mode.name == "HOLD"
        assert ap.params.values == params_before
        assert np.linalg.norm(bridge.core.quad.pos_ned - pos_before) < 0.5

        # Still answers and flies.
        c.m.mav.ping_send(42, 99, 0, 0)
        msgs = c.run(0.2)
        assert any(m.get_type() == "PING" and m.seq == 99 for m in msgs)
        hb = c.heartbeats(c.run(1.1))[-1]
        assert hb.custom_mode == HOLD and hb.base_mode & 128
        c.command(21)
        msgs = c.run(10.0, step=0.05)
        assert [a.result for a in c.acks(msgs, 21)] == [0]
        assert not ap.armed
    finally:
        c.close()
        bridge.stop()
