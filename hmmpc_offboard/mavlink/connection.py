"""Connection strings: parse both the MAVSDK and the pymavlink grammar, emit either.

Owns `ConnectionSpec`, the one neutral description of a MAVLink transport, and the two
grammars (``docs/protocol.md#connection-strings``):

============================ ============================== ===========================
meaning                      pymavlink                      MAVSDK
============================ ============================== ===========================
listen on UDP                ``udpin:0.0.0.0:14540``         ``udpin://0.0.0.0:14540``
                             (``udp:`` too)                  (legacy ``udp://:14540``)
send to UDP                  ``udpout:127.0.0.1:14580``      ``udpout://127.0.0.1:14580``
connect to TCP               ``tcp:127.0.0.1:5760``          ``tcpout://127.0.0.1:5760``
                                                             (legacy ``tcp://``)
listen on TCP                ``tcpin:0.0.0.0:5760``          ``tcpin://0.0.0.0:5760``
serial                       ``/dev/ttyACM0,57600``          ``serial:///dev/ttyACM0:57600``
                             (or the path + ``baud=``)
============================ ============================== ===========================

pymavlink rejects every MAVSDK form (and MAVSDK the pymavlink ones), so users may type
either and the backend in use gets its own. MAVSDK's serial form requires the baud rate.

Refused here, before anything opens, because the transports would fail later and less
clearly: IPv6 (pymavlink's ``mavudp`` / ``mavtcp`` / ``mavtcpin`` and MAVSDK's UDP / TCP
connections open ``AF_INET`` sockets only), a host name that does not resolve to an IPv4
address (pymavlink's ``udpout`` swallows the resolver's error on every send, so the flight
would only say "no HEARTBEAT"), and a ``--baud`` on a link that is not serial or that
contradicts the baud rate in the string.
"""

from __future__ import annotations

import ipaddress
import re
import socket
from dataclasses import dataclass, field
from typing import Literal

from hmmpc_offboard.errors import ConfigError

__all__ = ["ACCEPTED_FORMS", "ConnectionSpec", "parse_client_connection"]

Kind = Literal["udpin", "udpout", "tcpout", "tcpin", "serial"]

ACCEPTED_FORMS = (
    "udpin://0.0.0.0:14540",
    "udpout://127.0.0.1:14580",
    "tcpout://127.0.0.1:5760",
    "tcpin://0.0.0.0:5760",
    "serial:///dev/ttyACM0:57600",
    "udp://:14540 (legacy MAVSDK: listen)",
    "udpin:0.0.0.0:14540",
    "udpout:127.0.0.1:14580",
    "tcp:127.0.0.1:5760",
    "tcpin:0.0.0.0:5760",
    "/dev/ttyACM0,57600 (or /dev/ttyACM0 with --baud)",
)

_DEFAULT_BAUD = 57600
_LISTEN_ANY = "0.0.0.0"


def _bad(text: str, why: str) -> ConfigError:
    forms = "\n  ".join(ACCEPTED_FORMS)
    return ConfigError(f"connection {text!r}: {why}; accepted forms:\n  {forms}")


@dataclass(frozen=True)
class ConnectionSpec:
    """A MAVLink transport, independent of the library that opens it.

    ``kind``: udpin (listen; learn the peer from its first packet), udpout (send to
    host:port), tcpout (connect), tcpin (accept), serial (``device`` at ``baud``).
    """

    kind: Kind
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = _DEFAULT_BAUD
    # ``host`` resolved to IPv4 once, at parse: the emitted strings carry it, so neither
    # library resolves again (pymavlink's udpout would hide a failure). Not part of equality:
    # a spec is what the user asked for.
    address: str = field(default="", compare=False)

    @property
    def _ip(self) -> str:
        return self.address or self.host

    def to_pymavlink(self) -> str:
        """The string `pymavlink.mavutil.mavlink_connection` accepts (serial: ``dev,baud``)."""
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        prefix = {"udpin": "udpin", "udpout": "udpout", "tcpout": "tcp", "tcpin": "tcpin"}
        return f"{prefix[self.kind]}:{self._ip}:{self.port}"

    def to_mavsdk(self) -> str:
        """The string MAVSDK's ``add_any_connection`` accepts."""
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.kind}://{self._ip}:{self.port}"

    @property
    def listens(self) -> bool:
        """True when the autopilot must speak first (we learn the peer from it)."""
        return self.kind in ("udpin", "tcpin")

    def __str__(self) -> str:
        return self.to_mavsdk()


def _port(text: str, raw: str) -> int:
    if not raw.isdigit():
        raise _bad(text, f"port {raw!r} is not a number")
    port = int(raw)
    if not 1 <= port <= 65535:
        raise _bad(text, f"port {port} out of range 1..65535")
    return port


def _ipv6(text: str, host: str) -> ConfigError:
    addr = ipaddress.IPv6Address(host)
    if addr.is_loopback:
        instead = "use 127.0.0.1 for loopback"
    elif addr.is_unspecified:
        instead = "use 0.0.0.0 to listen on every interface"
    else:
        instead = "use an IPv4 address"
    return ConfigError(
        f"connection {text!r}: IPv6 address {host!r} is not supported (pymavlink's and "
        f"MAVSDK's UDP / TCP transports are IPv4-only); {instead}"
    )


def _is_ipv6(host: str) -> bool:
    try:
        ipaddress.IPv6Address(host)
    except ValueError:
        return False
    return True


def _host_port(text: str, rest: str, *, default_host: str) -> tuple[str, int]:
    # An IPv6 literal is refused before the port is split off: its colons would otherwise
    # read as a host and a port (``::1:14540`` -> host ``::1``), or as a bad port.
    if rest.startswith("["):
        inner = rest[1:].partition("]")[0]
        if _is_ipv6(inner):
            raise _ipv6(text, inner)
        raise _bad(text, f"{rest!r} is not a host:port (brackets are for IPv6, unsupported)")
    host, sep, port = rest.rpartition(":")
    if not sep:
        raise _bad(text, "missing ':port'")
    if ":" in host:
        for candidate in (host, rest):
            if _is_ipv6(candidate):
                raise _ipv6(text, candidate)
        raise _bad(text, f"host {host!r} is not a host name or IPv4 address")
    return (host or default_host), _port(text, port)


# getaddrinfo's "the name exists, but has no address of the family asked for" (glibc); on
# those, one more look-up tells an IPv6-only name (``localhost`` on some hosts) apart.
_NO_IPV4 = {getattr(socket, n) for n in ("EAI_ADDRFAMILY", "EAI_NODATA") if hasattr(socket, n)}


def _resolve(text: str, host: str, port: int) -> str:
    """``host`` as the first IPv4 address it resolves to; `ConfigError` naming the host and
    the resolver's error otherwise."""
    try:
        infos = socket.getaddrinfo(host, port, socket.AF_INET, socket.SOCK_DGRAM)
    except socket.gaierror as exc:
        if exc.errno in _NO_IPV4:
            try:
                v6 = socket.getaddrinfo(host, port, socket.AF_INET6, socket.SOCK_DGRAM)
            except OSError:
                v6 = []
            if v6:
                raise ConfigError(
                    f"connection {text!r}: host {host!r} resolves to IPv6 only "
                    f"({v6[0][4][0]}), which is not supported (pymavlink's and MAVSDK's UDP / "
                    f"TCP transports are IPv4-only); use 127.0.0.1 for loopback or an IPv4 "
                    f"address"
                ) from None
        raise ConfigError(
            f"connection {text!r}: cannot resolve host {host!r} to an IPv4 address: "
            f"{exc.strerror or exc}"
        ) from None
    except UnicodeError:  # the IDNA codec refuses an empty or over-long label ("a..b")
        raise ConfigError(
            f"connection {text!r}: cannot resolve host {host!r}: not a valid host name (an "
            f"empty or over-long label)"
        ) from None
    return str(infos[0][4][0])


_LINK_NAMES = {
    "udpin": "UDP (listen)",
    "udpout": "UDP (send)",
    "tcpout": "TCP (connect)",
    "tcpin": "TCP (listen)",
}


def _network(text: str, kind: Kind, host: str, port: int, baud: int | None) -> ConnectionSpec:
    if baud is not None:
        raise ConfigError(
            f"--baud {baud}: a baud rate applies to serial links only, and {text!r} is a "
            f"{_LINK_NAMES[kind]} link; drop --baud"
        )
    address = _resolve(text, host, port)
    return ConnectionSpec(kind, host=host, port=port, address=address)


def _serial(text: str, device: str, own: int | None, baud: int | None) -> ConnectionSpec:
    if own is not None and baud is not None and own != baud:
        raise ConfigError(
            f"--baud {baud} contradicts the baud rate {own} in {text!r}; give the rate once "
            f"(in the connection string or as --baud)"
        )
    rate = own if own is not None else baud if baud is not None else _DEFAULT_BAUD
    return ConnectionSpec("serial", device=device, baud=rate)


_MAVSDK = re.compile(r"^(udpin|udpout|udp|tcpin|tcpout|tcp|serial|serial_flowcontrol)://(.*)$")
_PYMAV = re.compile(r"^(udpin|udpout|udp|tcpin|tcp):(.*)$")


def parse_client_connection(text: str, *, baud: int | None = None) -> ConnectionSpec:
    """Parse a connection string in either grammar (see the module table).

    ``baud`` is ``hmmpc fly --baud``: it applies to a serial link only (a network link with it
    is refused, and so is a serial string whose own baud rate differs). A host name is
    resolved here, to IPv4 (``socket.getaddrinfo``). Raises `ConfigError`: for an unknown
    form it lists the accepted forms; for IPv6, an unresolvable host or a misplaced
    ``--baud`` it says which and what to type instead.
    """
    s = text.strip()
    if not s:
        raise _bad(text, "empty")
    m = _MAVSDK.match(s)
    if m:
        scheme, rest = m.groups()
        if scheme in ("serial", "serial_flowcontrol"):
            dev, sep, b = rest.rpartition(":")
            if not sep or not dev or not b.isdigit():
                raise _bad(text, "MAVSDK serial needs 'serial:///dev/NAME:BAUD' (baud mandatory)")
            return _serial(text, dev, int(b), baud)
        # legacy udp:// listens; an empty host means every interface (MAVSDK's behaviour)
        kind = {"udp": "udpin", "tcp": "tcpout"}.get(scheme, scheme)
        listen = kind in ("udpin", "tcpin")
        host, port = _host_port(text, rest, default_host=_LISTEN_ANY if listen else "")
        if not host:
            raise _bad(text, f"{scheme}:// needs a host to send to")
        return _network(text, kind, host, port, baud)  # type: ignore[arg-type]
    if "://" in s:
        raise _bad(text, f"unknown scheme {s.split('://', 1)[0]!r}")
    m = _PYMAV.match(s)
    if m:
        scheme, rest = m.groups()
        kind = {"udp": "udpin", "tcp": "tcpout"}.get(scheme, scheme)
        listen = kind in ("udpin", "tcpin")
        host, port = _host_port(text, rest, default_host=_LISTEN_ANY if listen else "")
        if not host:
            raise _bad(text, f"{scheme}: needs a host to send to")
        return _network(text, kind, host, port, baud)  # type: ignore[arg-type]
    if s.startswith("/dev/") or re.match(r"^COM\d+", s, re.IGNORECASE):
        dev, sep, b = s.partition(",")
        if sep:
            if not b.isdigit():
                raise _bad(text, f"baud {b!r} is not a number")
            return _serial(text, dev, int(b), baud)
        return _serial(text, dev, None, baud)
    raise _bad(text, "not a recognised connection string")
