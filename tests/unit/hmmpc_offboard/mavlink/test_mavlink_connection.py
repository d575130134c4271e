"""ConnectionSpec: every connection-string row of docs/protocol.md, both grammars, both ways;
what is refused at parse (IPv6, unresolvable hosts, --baud where it does not apply)."""

from __future__ import annotations

import socket
import time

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


# -- issue 23 rule 7: IPv6, DNS and flags that do not apply, all refused at parse --------------


@pytest.mark.parametrize(
    ("text", "instead"),
    [
        ("udpin://[::1]:14540", "127.0.0.1"),
        ("udpin:[::1]:14540", "127.0.0.1"),  # pymavlink grammar
        ("udpout://[::1]:14580", "127.0.0.1"),
        ("udpin://::1:14540", "127.0.0.1"),  # unbracketed: its colons are not a port
        ("tcpin://[::]:5760", "0.0.0.0"),
        ("tcpout://[fe80::1%eth0]:5760", "IPv4 address"),
    ],
)
def test_ipv6_literals_are_refused_at_parse_naming_the_ipv4_form(text, instead):
    # Before: accepted (host "[::1]"), then pymavlink's "UDP ports must be specified as
    # host:port" (or a gaierror) once the link opened; both transports are AF_INET only.
    with pytest.raises(ConfigError) as exc:
        parse_client_connection(text)
    msg = str(exc.value)
    assert "IPv6" in msg and "not supported" in msg and instead in msg, msg


def test_a_name_that_resolves_to_ipv6_only_is_refused_as_ipv6(monkeypatch):
    # What `localhost` is on a host whose /etc/hosts maps it to ::1 only.
    real = socket.getaddrinfo

    def v6_only(host, port, family=0, *args, **kwargs):
        if host != "localhost":
            return real(host, port, family, *args, **kwargs)
        if family == socket.AF_INET:
            raise socket.gaierror(
                socket.EAI_ADDRFAMILY, "Address family for hostname not supported"
            )
        return [(socket.AF_INET6, socket.SOCK_DGRAM, 17, "", ("::1", port, 0, 0))]

    monkeypatch.setattr(socket, "getaddrinfo", v6_only)
    with pytest.raises(
        ConfigError, match=r"'localhost' resolves to IPv6 only \(::1\).*127\.0\.0\.1"
    ):
        parse_client_connection("udpout://localhost:14580")


@pytest.mark.parametrize(
    "text", ["udpout://nosuchhost.invalid:14580", "tcp:nosuchhost.invalid:5760"]
)
def test_an_unresolvable_host_is_named_with_the_resolvers_error(text):
    # Before: accepted; pymavlink's udpout swallowed the gaierror on every send, and the
    # flight said only "no HEARTBEAT". `.invalid` never resolves (RFC 6761), with no network.
    with pytest.raises(socket.gaierror) as dns:
        socket.getaddrinfo("nosuchhost.invalid", 1, socket.AF_INET)
    t0 = time.monotonic()
    with pytest.raises(ConfigError) as exc:
        parse_client_connection(text)
    assert time.monotonic() - t0 < 5.0
    msg = str(exc.value)
    assert "cannot resolve host 'nosuchhost.invalid'" in msg, msg
    assert str(dns.value.strerror) in msg, msg


def test_a_host_name_is_resolved_once_and_both_backends_get_the_ipv4_address():
    # Before: "udpout:localhost:14580" went to pymavlink as typed, to be resolved (or not,
    # silently) at its first send.
    spec = parse_client_connection("udpout://localhost:14580")
    assert spec.host == "localhost" and spec.address == "127.0.0.1"
    assert spec.to_pymavlink() == "udpout:127.0.0.1:14580"
    assert spec.to_mavsdk() == "udpout://127.0.0.1:14580"
    assert parse_client_connection(spec.to_pymavlink()) == ConnectionSpec(
        "udpout", host="127.0.0.1", port=14580
    )


@pytest.mark.parametrize(
    ("text", "link"),
    [
        ("udpin://0.0.0.0:14540", "UDP (listen)"),
        ("udpout:127.0.0.1:14580", "UDP (send)"),
        ("tcp:127.0.0.1:5760", "TCP (connect)"),
        ("tcpin://0.0.0.0:5760", "TCP (listen)"),
    ],
)
def test_baud_on_a_network_link_is_refused_naming_the_flag_and_the_link(text, link):
    # Before: silently ignored.
    with pytest.raises(ConfigError) as exc:
        parse_client_connection(text, baud=57600)
    msg = str(exc.value)
    assert msg.startswith("--baud 57600:") and link in msg and "serial links only" in msg, msg


@pytest.mark.parametrize("text", ["/dev/ttyUSB0,57600", "serial:///dev/ttyUSB0:57600"])
def test_a_serial_string_with_its_own_baud_refuses_a_different_baud(text):
    # Before: the string's 57600 won and --baud 921600 was dropped without a word.
    with pytest.raises(ConfigError, match=r"--baud 921600 contradicts the baud rate 57600"):
        parse_client_connection(text, baud=921600)
    # The same rate twice is no conflict.
    assert parse_client_connection(text, baud=57600).baud == 57600


@pytest.mark.parametrize("text", ["udpin://0.0.0.0:0", "udpout:127.0.0.1:65536"])
def test_ports_outside_1_to_65535_are_refused_with_the_range(text):
    with pytest.raises(ConfigError, match=r"port \d+ out of range 1\.\.65535"):
        parse_client_connection(text)


# -- the same refusals through `hmmpc fly`: exit 2, one line, no link opened -------------------


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (["--connect", "udpin://0.0.0.0:14540", "--baud", "57600"], "--baud 57600: a baud rate"),
        (["--connect", "/dev/ttyUSB0,57600", "--baud", "921600"], "--baud 921600 contradicts"),
        (["--connect", "udpin://[::1]:14540"], "IPv6 address '::1' is not supported"),
        (["--connect", "udpout://nosuchhost.invalid:14580"], "cannot resolve host"),
        (
            ["--connect", "udpin://0.0.0.0:14540", "--backend", "mavsdk", "--no-gps"],
            "--no-gps: ArduCopter's GUIDED_NOGPS is for --backend pymavlink",
        ),
    ],
)
def test_hmmpc_fly_refuses_with_one_line_and_exit_2_before_opening_a_link(
    monkeypatch, capsys, argv, needle
):
    from hmmpc_offboard import cli
    from hmmpc_offboard.mavlink import link
    from hmmpc_offboard.runtime import mavsdk_flight

    def never(*_a, **_k):
        raise AssertionError("a link was opened")

    monkeypatch.setattr(link, "open_link", never)
    monkeypatch.setattr(mavsdk_flight, "prepare_mavsdk", never)
    t0 = time.monotonic()
    rc = cli.main(["fly", *argv, "--connect-timeout-s", "0.1"])
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert rc == 2 and len(lines) == 1 and "Traceback" not in cap.err, cap.err
    assert lines[0].startswith("hmmpc fly: ") and needle in lines[0], lines[0]
    assert time.monotonic() - t0 < 10.0
