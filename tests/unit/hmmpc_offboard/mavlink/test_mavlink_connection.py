"""ConnectionSpec: every connection-string row of docs/protocol.md, both grammars, both ways."""

from __future__ import annotations

import pytest

from hmmpc_offboard.errors import ConfigError
from hmmpc_offboard.mavlink.connection import (
    ACCEPTED_FORMS,
    ConnectionSpec,
    parse_client_connection,
)

# (typed by the user, kind, host, port, device, baud, pymavlink form, MAVSDK form)
ROWS = [
    # pymavlink grammar
    ("udpin:0.0.0.0:14540", "udpin", "0.0.0.0", 14540, "", "udpin:0.0.0.0:14540",
     "udpin://0.0.0.0:14540"),
    ("udpout:127.0.0.1:14580", "udpout", "127.0.0.1", 14580, "", "udpout:127.0.0.1:14580",
     "udpout://127.0.0.1:14580"),
    ("tcp:127.0.0.1:5760", "tcpout", "127.0.0.1", 5760, "", "tcp:127.0.0.1:5760",
     "tcpout://127.0.0.1:5760"),
    ("tcpin:0.0.0.0:5760", "tcpin", "0.0.0.0", 5760, "", "tcpin:0.0.0.0:5760",
     "tcpin://0.0.0.0:5760"),
    ("udp:0.0.0.0:14550", "udpin", "0.0.0.0", 14550, "", "udpin:0.0.0.0:14550",
     "udpin://0.0.0.0:14550"),  # pymavlink's udp: listens
    ("/dev/ttyUSB0,57600", "serial", "", 0, "/dev/ttyUSB0", "/dev/ttyUSB0,57600",
     "serial:///dev/ttyUSB0:57600"),
    # MAVSDK grammar
    ("udpin://0.0.0.0:14540", "udpin", "0.0.0.0", 14540, "", "udpin:0.0.0.0:14540",
     "udpin://0.0.0.0:14540"),
    ("udpout://192.168.1.10:14580", "udpout", "192.168.1.10", 14580, "",
     "udpout:192.168.1.10:14580", "udpout://192.168.1.10:14580"),
    ("tcpin://0.0.0.0:5760", "tcpin", "0.0.0.0", 5760, "", "tcpin:0.0.0.0:5760",
     "tcpin://0.0.0.0:5760"),
    ("tcpout://127.0.0.1:5760", "tcpout", "127.0.0.1", 5760, "", "tcp:127.0.0.1:5760",
     "tcpout://127.0.0.1:5760"),
    ("serial:///dev/ttyACM0:57600", "serial", "", 0, "/dev/ttyACM0", "/dev/ttyACM0,57600",
     "serial:///dev/ttyACM0:57600"),
    ("udp://:14540", "udpin", "0.0.0.0", 14540, "", "udpin:0.0.0.0:14540",
     "udpin://0.0.0.0:14540"),  # legacy: listen on every interface
    ("udp://127.0.0.1:14540", "udpin", "127.0.0.1", 14540, "", "udpin:127.0.0.1:14540",
     "udpin://127.0.0.1:14540"),
    ("tcp://127.0.0.1:5760", "tcpout", "127.0.0.1", 5760, "", "tcp:127.0.0.1:5760",
     "tcpout://127.0.0.1:5760"),  # legacy MAVSDK tcp:// connects
]  # fmt: skip


@pytest.mark.parametrize(("text", "kind", "host", "port", "dev", "pym", "sdk"), ROWS)
def test_every_row_parses_and_emits_both_grammars(text, kind, host, port, dev, pym, sdk):
    spec = parse_client_connection(text)
    assert (spec.kind, spec.host, spec.port, spec.device) == (kind, host, port, dev)
    assert spec.to_pymavlink() == pym
    assert spec.to_mavsdk() == sdk
    # Both emitted forms parse back to the same spec (round trip through either backend).
    assert parse_client_connection(pym) == spec
    assert parse_client_connection(sdk) == spec


def test_bare_serial_path_takes_the_baud_argument():
    spec = parse_client_connection("/dev/ttyACM0", baud=921600)
    assert spec == ConnectionSpec("serial", device="/dev/ttyACM0", baud=921600)
    assert spec.to_mavsdk() == "serial:///dev/ttyACM0:921600"


def test_listening_kinds_wait_for_the_autopilot_to_speak_first():
    assert parse_client_connection("udpin://0.0.0.0:14540").listens
    assert parse_client_connection("tcpin:0.0.0.0:5760").listens
    assert not parse_client_connection("udpout:127.0.0.1:14580").listens


@pytest.mark.parametrize(
    ("text", "why"),
    [
        ("serial:///dev/ttyACM0", "baud mandatory"),
        ("udpin://0.0.0.0", "missing ':port'"),
        ("udpin://0.0.0.0:99999", "out of range"),
        ("udpout://:14580", "needs a host"),
        ("http://example.com:80", "unknown scheme"),
        ("bluetooth", "not a recognised"),
        ("udpin:0.0.0.0:abc", "not a number"),
        ("", "empty"),
    ],
)
def test_unknown_forms_are_rejected_with_the_accepted_forms_listed(text, why):
    with pytest.raises(ConfigError) as exc:
        parse_client_connection(text)
    msg = str(exc.value)
    assert why in msg
    for form in ACCEPTED_FORMS:
        assert form in msg
