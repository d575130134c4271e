"""Endpoint pieces without sockets: connection strings, framing counters, clocks, keys."""

from __future__ import annotations

import os
import threading

import pytest

os.environ["MAVLINK20"] = "1"
from collections import Counter

from pymavlink.dialects.v20 import common as ml

from hmmpc_common.errors import ConfigError
from sim_bridge.clock import LockstepClock, ScaledClock
from sim_bridge.link import (
    Framer,
    encode_set_attitude_target,
    load_signing_key,
    parse_bridge_connection,
)


@pytest.mark.parametrize(
    "text, kind, host, port",
    [
        ("udpin:0.0.0.0:14540", "udpin", "0.0.0.0", 14540),
        ("udpout:127.0.0.1:14580", "udpout", "127.0.0.1", 14580),
        ("tcp:127.0.0.1:5760", "tcpout", "127.0.0.1", 5760),
        ("tcpin:0.0.0.0:5760", "tcpin", "0.0.0.0", 5760),
        ("udpin://0.0.0.0:14540", "udpin", "0.0.0.0", 14540),
        ("udpout://10.0.0.2:14580", "udpout", "10.0.0.2", 14580),
        ("tcpin://:5760", "tcpin", "127.0.0.1", 5760),
        ("tcpout://127.0.0.1:5760", "tcpout", "127.0.0.1", 5760),
        ("udp://:14540", "udpin", "127.0.0.1", 14540),
    ],
)
def test_connection_strings_both_grammars(text, kind, host, port):
    spec = parse_bridge_connection(text)
    assert (spec.kind, spec.host, spec.port) == (kind, host, port)
    # Round trip through both grammars.
    assert parse_bridge_connection(spec.as_pymavlink()) == spec
    assert parse_bridge_connection(spec.as_mavsdk()) == spec


def test_serial_connection_strings():
    assert parse_bridge_connection("serial:///dev/ttyACM0:57600").device == "/dev/ttyACM0"
    spec = parse_bridge_connection("/dev/ttyUSB0,921600")
    assert (spec.kind, spec.device, spec.baud) == ("serial", "/dev/ttyUSB0", 921600)
    assert parse_bridge_connection(spec.as_mavsdk()) == spec


@pytest.mark.parametrize("bad", ["udpin:host", "foo://x:1", "udpin:1.2.3.4:99999", "nonsense"])
def test_bad_connection_strings_raise_config_error(bad):
    with pytest.raises(ConfigError):
        parse_bridge_connection(bad)


def _framer() -> tuple[Framer, Counter]:
    drops: Counter = Counter()
    return Framer({m: c.crc_extra for m, c in ml.mavlink_map.items()}, drops), drops


def test_framer_counts_garbage_crc_truncation_and_finds_frames():
    f, drops = _framer()
    mav = ml.MAVLink(None, srcSystem=255, srcComponent=190)
    good = ml.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav)
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    frames = f.feed(b"junk" + good + bytes(bad) + good[:7], datagram=True)
    assert frames == [good]
    assert drops["bad_prefix"] >= 1 and drops["bad_crc"] == 1 and drops["truncated"] == 1


def test_framer_stream_mode_reassembles_split_frames():
    f, drops = _framer()
    mav = ml.MAVLink(None, srcSystem=255, srcComponent=190)
    good = ml.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(mav)
    assert f.feed(good[:5], datagram=False) == []
    assert f.feed(good[5:] + good, datagram=False) == [good, good]
    assert not drops


def test_thrust_body_extension_round_trip():
    mav = ml.MAVLink(None, srcSystem=255, srcComponent=190)
    frame = encode_set_attitude_target(
        mav, 5, 1, 1, 7 | 32, (1, 0, 0, 0), (0, 0, 0), 0.0, (0.0, 0.0, -0.6)
    )
    f, drops = _framer()
    assert f.feed(frame, datagram=True) == [frame] and not drops
    msg = ml.MAVLink(None).decode(bytearray(frame))
    assert msg.type_mask == 39
    import struct

    assert struct.unpack("<fff", frame[10 + 39 : 10 + 51]) == pytest.approx((0.0, 0.0, -0.6))


def test_scaled_clock_paces_at_speed_with_injected_wall():
    now = [100.0]
    slept: list[float] = []

    def sleep(d: float) -> None:
        slept.append(d)
        now[0] += d

    clk = ScaledClock(10.0, wall=lambda: now[0], sleep=sleep)
    clk.start()
    stop = threading.Event()
    clk.advance(0.004)
    assert clk.pace(stop)
    assert sum(slept) == pytest.approx(0.0004)
    # Far behind: re-anchor instead of bursting.
    now[0] += 5.0
    clk.advance(0.004)
    assert clk.pace(stop) and clk.overruns == 1


def test_lockstep_clock_runs_exactly_the_granted_time():
    clk = LockstepClock()
    stop = threading.Event()
    steps = []

    def loop() -> None:
        while clk.pace(stop):
            steps.append(clk.t_s)
            clk.advance(0.004)

    th = threading.Thread(target=loop)
    th.start()
    clk.grant(0.02)
    assert clk.wait_consumed(5.0)
    assert len(steps) == 5 and clk.t_s == pytest.approx(0.02)
    stop.set()
    clk.release()
    th.join(2)


def test_signing_key_file_forms(tmp_path):
    hexkey = tmp_path / "hex"
    hexkey.write_text("ab" * 32 + "\n")
    assert load_signing_key(str(hexkey)) == bytes([0xAB]) * 32
    raw = tmp_path / "raw"
    raw.write_bytes(bytes(range(32)))
    assert load_signing_key(str(raw)) == bytes(range(32))
    phrase = tmp_path / "phrase"
    phrase.write_text("correct horse battery staple\n")
    with pytest.raises(ConfigError, match="64 hex digits or exactly 32 raw bytes"):
        load_signing_key(str(phrase))  # a passphrase goes on the command line
    assert len(load_signing_key("correct horse battery staple")) == 32
    with pytest.raises(ConfigError):
        load_signing_key(str(tmp_path / "missing"))
