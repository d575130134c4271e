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
"""

from __future__ import annotations

import re
from dataclasses import dataclass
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

    def to_pymavlink(self) -> str:
        """The string `pymavlink.mavutil.mavlink_connection` accepts (serial: ``dev,baud``)."""
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        prefix = {"udpin": "udpin", "udpout": "udpout", "tcpout": "tcp", "tcpin": "tcpin"}
        return f"{prefix[self.kind]}:{self.host}:{self.port}"

    def to_mavsdk(self) -> str:
        """The string MAVSDK's ``add_any_connection`` accepts."""
        if self.kind == "serial":
            return f"serial://{self.device}:{self.baud}"
        return f"{self.kind}://{self.host}:{self.port}"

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


def _host_port(text: str, rest: str, *, default_host: str) -> tuple[str, int]:
    host, sep, port = rest.rpartition(":")
    if not sep:
        raise _bad(text, "missing ':port'")
    return (host or default_host), _port(text, port)


_MAVSDK = re.compile(r"^(udpin|udpout|udp|tcpin|tcpout|tcp|serial|serial_flowcontrol)://(.*)$")
_PYMAV = re.compile(r"^(udpin|udpout|udp|tcpin|tcp):(.*)$")


def parse_client_connection(text: str, *, baud: int | None = None) -> ConnectionSpec:
    """Parse a connection string in either grammar (see the module table).

    ``baud`` applies to a bare serial device path. Raises `ConfigError` listing the accepted
    forms for anything else.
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
            return ConnectionSpec("serial", device=dev, baud=int(b))
        # legacy udp:// listens; an empty host means every interface (MAVSDK's behaviour)
        kind = {"udp": "udpin", "tcp": "tcpout"}.get(scheme, scheme)
        listen = kind in ("udpin", "tcpin")
        host, port = _host_port(text, rest, default_host=_LISTEN_ANY if listen else "")
        if not host:
            raise _bad(text, f"{scheme}:// needs a host to send to")
        return ConnectionSpec(kind, host=host, port=port)  # type: ignore[arg-type]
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
        return ConnectionSpec(kind, host=host, port=port)  # type: ignore[arg-type]
    if s.startswith("/dev/") or re.match(r"^COM\d+", s, re.IGNORECASE):
        dev, sep, b = s.partition(",")
        if sep:
            if not b.isdigit():
                raise _bad(text, f"baud {b!r} is not a number")
            return ConnectionSpec("serial", device=dev, baud=int(b))
        return ConnectionSpec("serial", device=dev, baud=baud or _DEFAULT_BAUD)
    raise _bad(text, "not a recognised connection string")
